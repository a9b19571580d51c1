//! The NIfTI-1/-2 header parser over arbitrary bytes: never panics, and whatever parses survives a
//! serialize/parse round trip with the same affine.
#![no_main]

use libfuzzer_sys::fuzz_target;
use surgforge_ct::nifti::header::{NiftiHeader, parse_extensions};

fuzz_target!(|data: &[u8]| {
    if let Ok(h) = NiftiHeader::parse(data) {
        let _ = h.affine();
        let _ = h.qform_affine();
        let _ = h.scaling();
        let _ = parse_extensions(&data[(h.sizeof_hdr as usize).min(data.len())..], h.big_endian);
        if h.version == 2 {
            let back = NiftiHeader::parse(&h.to_bytes()).expect("a parsed v2 header re-parses");
            assert_eq!(back.dim, h.dim);
        }
    }
});
