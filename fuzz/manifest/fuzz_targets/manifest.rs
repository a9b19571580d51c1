//! The manifest loader (TOML syntax, keys, values, patient sets, stage tables) over arbitrary bytes:
//! a clear error or a manifest, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("surgforge-fuzz-manifest-{}.toml", std::process::id()));
    std::fs::write(&path, data).expect("the scratch manifest");
    let _ = pipeline::manifest::Manifest::load(&path);
});
