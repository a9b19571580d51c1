//! A ROS 1 bag (records, chunks with bz2/lz4, connections, index) over arbitrary bytes: never a
//! panic, nor an allocation a lying length asks for.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod bag;
mod scratch;

fuzz_target!(|data: &[u8]| bag::read("input.bag", data));
