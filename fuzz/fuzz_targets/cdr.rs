//! ROS message decoding (CDR and ROS 1 wire rules) over arbitrary bytes: the first byte picks the
//! message type and the format. Never a panic; whatever decodes re-encodes to bytes that decode to
//! the same message.
#![no_main]

use libfuzzer_sys::fuzz_target;
use surgforge_demos::WireFormat;
use surgforge_demos::messages::{MsgKind, decode_kind, encode};

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else { return };
    let kind = MsgKind::ALL[pick as usize % MsgKind::ALL.len()];
    let format = if pick & 0x80 == 0 { WireFormat::Cdr } else { WireFormat::Ros1 };
    if let Ok(msg) = decode_kind(kind, format, bytes) {
        let again = decode_kind(kind, format, &encode(&msg, format)).expect("what we encode decodes");
        // Compared as text: NaN fields never equal themselves.
        assert_eq!(format!("{again:?}"), format!("{msg:?}"));
    }
});
