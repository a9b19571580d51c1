//! One file in a folder read as a DICOM series (Part 10 or a bare data set): a clear error or a
//! volume, never a panic, nor an allocation the bytes do not hold.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod scratch;

fuzz_target!(|data: &[u8]| {
    let dir = scratch::file("IM0001", data);
    let _ = surgforge_ct::dicom::read_series(&dir);
});
