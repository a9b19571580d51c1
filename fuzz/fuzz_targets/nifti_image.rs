//! A whole single-file image held in memory (header, extensions, data) and its conversion to HU.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = surgforge_ct::nifti::parse(data) {
        let _ = img.to_hu();
        let _ = img.to_labels();
    }
});
