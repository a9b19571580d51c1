//! The MAT v5 reader over arbitrary bytes: never panics (nor allocates what the bytes do not hold);
//! whatever parses survives an encode/parse round trip (plain and compressed) unchanged; the study
//! layout's decoder never panics either.
#![no_main]

use libfuzzer_sys::fuzz_target;
use surgforge_guidance::{decode_study, mat, mat_write};

fuzz_target!(|data: &[u8]| {
    let _ = decode_study(data);
    if let Ok(file) = mat::parse(data) {
        for compress in [false, true] {
            let again = mat::parse(&mat_write::encode(&file, compress)).expect("what we encode parses");
            // Compared as text: NaN payloads parse to NaN, which `==` never equals.
            assert_eq!(format!("{:?}", again.variables), format!("{:?}", file.variables));
        }
    }
});
