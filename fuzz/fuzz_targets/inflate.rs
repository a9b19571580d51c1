//! The hand-written parallel gzip inflate against flate2 (the oracle): whatever one accepts as a
//! whole single-member gzip file, the other accepts with the same bytes; one and two threads agree.
#![no_main]

use std::io::Read;

use libfuzzer_sys::fuzz_target;
use surgforge_ct::nifti::parallel_inflate::inflate_gzip_bytes;

/// flate2's reading of `data` as exactly one gzip member (nothing after it), capped at 64 MiB out.
fn oracle(data: &[u8]) -> Option<Vec<u8>> {
    let mut rest = data;
    let mut out = Vec::new();
    let mut decoder = flate2::bufread::GzDecoder::new(&mut rest);
    decoder.by_ref().take(64 << 20).read_to_end(&mut out).ok()?;
    if decoder.read(&mut [0u8; 1]).ok()? != 0 {
        return None;
    }
    drop(decoder);
    rest.is_empty().then_some(out)
}

fuzz_target!(|data: &[u8]| {
    let ours = inflate_gzip_bytes(data, 1);
    let two = inflate_gzip_bytes(data, 2);
    assert_eq!(ours.as_ref().ok(), two.as_ref().ok(), "one and two threads disagree");
    match (ours, oracle(data)) {
        (Ok(a), Some(b)) => assert!(a == b, "inflated bytes differ from flate2's ({} vs {} bytes)", a.len(), b.len()),
        (Ok(a), None) => panic!("we accepted {} bytes that flate2 refuses", a.len()),
        (Err(e), Some(b)) if b.len() < 64 << 20 => panic!("flate2 inflates {} bytes that we refuse: {e}", b.len()),
        _ => {}
    }
});
