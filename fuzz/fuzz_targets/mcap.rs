//! An MCAP file through our reader (chunks with zstd/lz4, schemas, channels, messages): never a
//! panic, nor an allocation a lying length asks for.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod bag;
mod scratch;

fuzz_target!(|data: &[u8]| bag::read("input.mcap", data));
