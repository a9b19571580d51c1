//! ROS 1 bag format 2.0: a magic line, then records `header_len, header, data_len, data`, where a
//! header is a list of `field_len, name=value`. Messages live in chunks (compression `none`,
//! `lz4` — the LZ4 frame format of roslz4 — or `bz2`) beside the connections that describe them.
//!
//! Parsing of records is pure ([`parse_header_fields`], [`Ros1Record::parse_all`]); the file layer
//! reads one top-level record at a time, so memory follows the largest chunk, not the bag.

use std::collections::HashMap;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::Arc;

use super::{Channel, MessageBytes, MessageVisitor, claimed_size};
use crate::error::{DemoError, Result, io_err};

pub(super) const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

/// The `name=value` fields of a record header, in order.
pub fn parse_header_fields(mut b: &[u8]) -> std::result::Result<Vec<(&str, &[u8])>, String> {
    let mut out = Vec::new();
    while !b.is_empty() {
        if b.len() < 4 {
            return Err(format!("header field length cut off ({} bytes)", b.len()));
        }
        let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
        let field = b.get(4..4 + n).ok_or_else(|| format!("header field of {n} bytes with {} left", b.len() - 4))?;
        let eq = field.iter().position(|&c| c == b'=').ok_or("header field without '='")?;
        let name = std::str::from_utf8(&field[..eq]).map_err(|_| "header field name not UTF-8")?;
        out.push((name, &field[eq + 1..]));
        b = &b[4 + n..];
    }
    Ok(out)
}

fn field<'a>(fields: &[(&str, &'a [u8])], name: &str) -> Option<&'a [u8]> {
    fields.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
}

fn field_u32(fields: &[(&str, &[u8])], name: &str) -> std::result::Result<u32, String> {
    let v = field(fields, name).ok_or_else(|| format!("record without {name}"))?;
    let a: [u8; 4] = v.try_into().map_err(|_| format!("{name} is not 4 bytes"))?;
    Ok(u32::from_le_bytes(a))
}

fn field_str(fields: &[(&str, &[u8])], name: &str) -> std::result::Result<String, String> {
    let v = field(fields, name).ok_or_else(|| format!("record without {name}"))?;
    String::from_utf8(v.to_vec()).map_err(|_| format!("{name} is not UTF-8"))
}

/// One record inside a chunk (or at top level).
#[derive(Debug, Clone, PartialEq)]
pub enum Ros1Record<'a> {
    Connection { conn: u32, topic: String, msg_type: String },
    Message { conn: u32, time_ns: i64, data: &'a [u8] },
    Other { op: u8 },
}

impl<'a> Ros1Record<'a> {
    fn from_parts(header: &'a [u8], data: &'a [u8]) -> std::result::Result<Self, String> {
        let fields = parse_header_fields(header)?;
        let op = *field(&fields, "op").and_then(|v| v.first()).ok_or("record without op")?;
        Ok(match op {
            OP_CONNECTION => {
                let conn = field_u32(&fields, "conn")?;
                let inner = parse_header_fields(data)?;
                let topic = field_str(&inner, "topic").or_else(|_| field_str(&fields, "topic"))?;
                Ros1Record::Connection { conn, topic, msg_type: field_str(&inner, "type")? }
            }
            OP_MSG_DATA => {
                let conn = field_u32(&fields, "conn")?;
                let t = field(&fields, "time").ok_or("message without time")?;
                let t: [u8; 8] = t.try_into().map_err(|_| "time is not 8 bytes")?;
                let sec = i64::from(u32::from_le_bytes([t[0], t[1], t[2], t[3]]));
                let nsec = i64::from(u32::from_le_bytes([t[4], t[5], t[6], t[7]]));
                Ros1Record::Message { conn, time_ns: sec * 1_000_000_000 + nsec, data }
            }
            op => Ros1Record::Other { op },
        })
    }

    /// Parses every record of a decompressed chunk.
    pub fn parse_all(mut b: &'a [u8]) -> std::result::Result<Vec<Self>, String> {
        let mut out = Vec::new();
        while !b.is_empty() {
            let (header, rest) = split_len(b, "record header")?;
            let (data, rest) = split_len(rest, "record data")?;
            out.push(Self::from_parts(header, data)?);
            b = rest;
        }
        Ok(out)
    }
}

fn split_len<'a>(b: &'a [u8], what: &str) -> std::result::Result<(&'a [u8], &'a [u8]), String> {
    if b.len() < 4 {
        return Err(format!("{what} length cut off"));
    }
    let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
    if b.len() - 4 < n {
        return Err(format!("{what} of {n} bytes with {} left", b.len() - 4));
    }
    Ok((&b[4..4 + n], &b[4 + n..]))
}

/// Reads up to `n` bytes; fewer only at end of file.
fn read_up_to(r: &mut impl Read, buf: &mut Vec<u8>, n: usize) -> std::io::Result<usize> {
    buf.clear();
    r.take(n as u64).read_to_end(buf)
}

/// A chunk's records; `size`, the header's word for their length, is believed only as far as
/// `data` could make it ([`claimed_size`]).
fn decompress(compression: &str, data: &[u8], size: usize) -> std::result::Result<Vec<u8>, String> {
    match compression {
        "none" => Ok(data.to_vec()),
        "lz4" => {
            let d = lz4::Decoder::new(data).map_err(|e| format!("lz4 chunk: {e}"))?;
            claimed_size::read_claimed(d, size, data.len(), "lz4")
        }
        "bz2" => claimed_size::read_claimed(bzip2::read::BzDecoder::new(data), size, data.len(), "bz2"),
        other => Err(format!("chunk compression {other:?} is not supported")),
    }
}

pub(super) fn read(path: &Path, visit: &mut MessageVisitor<'_>) -> Result<()> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut r = BufReader::with_capacity(1 << 20, file);
    let mut offset = 0u64;
    let err = |offset: u64, reason: String| DemoError::Container {
        path: path.to_path_buf(),
        reason: format!("ROS 1 bag at byte {offset}: {reason}"),
    };
    let mut magic = Vec::new();
    if read_up_to(&mut r, &mut magic, MAGIC.len()).map_err(io_err(path))? != MAGIC.len() || magic != MAGIC {
        return Err(err(0, "not a ROS 1 bag 2.0 (bad magic)".into()));
    }
    offset += MAGIC.len() as u64;

    let mut connections: HashMap<u32, Channel> = HashMap::new();
    // `chunk`: the decompressed chunk the record lies in, so that messages can be kept uncopied.
    let mut handle = |rec: Ros1Record<'_>,
                      chunk: Option<&Arc<Vec<u8>>>,
                      connections: &mut HashMap<u32, Channel>,
                      at: u64|
     -> Result<()> {
        match rec {
            Ros1Record::Connection { conn, topic, msg_type } => {
                connections.entry(conn).or_insert(Channel {
                    topic,
                    msg_type,
                    message_encoding: "ros1".into(),
                    schema_encoding: "ros1msg".into(),
                });
            }
            Ros1Record::Message { conn, time_ns, data } => {
                let ch =
                    connections.get(&conn).ok_or_else(|| err(at, format!("message on unknown connection {conn}")))?;
                let bytes = match chunk {
                    Some(buf) => MessageBytes::within(buf, data),
                    None => MessageBytes::borrowed(data),
                };
                visit(ch, time_ns, bytes)?;
            }
            Ros1Record::Other { .. } => {}
        }
        Ok(())
    };

    let (mut len_buf, mut header, mut data) = (Vec::new(), Vec::new(), Vec::new());
    loop {
        let at = offset;
        let got = read_up_to(&mut r, &mut len_buf, 4).map_err(io_err(path))?;
        if got == 0 {
            return Ok(());
        }
        let read_len = |b: &[u8]| -> std::result::Result<usize, String> {
            let a: [u8; 4] = b.try_into().map_err(|_| "length cut off (truncated bag)".to_string())?;
            Ok(u32::from_le_bytes(a) as usize)
        };
        let hlen = read_len(&len_buf).map_err(|e| err(at, e))?;
        if read_up_to(&mut r, &mut header, hlen).map_err(io_err(path))? != hlen {
            return Err(err(at, format!("record header of {hlen} bytes cut off (truncated bag)")));
        }
        read_up_to(&mut r, &mut len_buf, 4).map_err(io_err(path))?;
        let dlen = read_len(&len_buf).map_err(|e| err(at, e))?;
        if read_up_to(&mut r, &mut data, dlen).map_err(io_err(path))? != dlen {
            return Err(err(at, format!("record data of {dlen} bytes cut off (truncated bag)")));
        }
        offset += 8 + hlen as u64 + dlen as u64;

        let fields = parse_header_fields(&header).map_err(|e| err(at, e))?;
        let op = field(&fields, "op").and_then(|v| v.first().copied());
        match op {
            Some(OP_CHUNK) => {
                let compression = field_str(&fields, "compression").map_err(|e| err(at, e))?;
                let size = field_u32(&fields, "size").map_err(|e| err(at, e))? as usize;
                let raw = Arc::new(decompress(&compression, &data, size).map_err(|e| err(at, e))?);
                let records = Ros1Record::parse_all(&raw).map_err(|e| err(at, format!("in chunk: {e}")))?;
                for rec in records {
                    handle(rec, Some(&raw), &mut connections, at)?;
                }
            }
            Some(OP_CONNECTION | OP_MSG_DATA) => {
                let rec = Ros1Record::from_parts(&header, &data).map_err(|e| err(at, e))?;
                handle(rec, None, &mut connections, at)?;
            }
            Some(OP_BAG_HEADER | OP_INDEX_DATA | OP_CHUNK_INFO) => {}
            Some(other) => return Err(err(at, format!("unknown record op {other:#04x}"))),
            None => return Err(err(at, "record without op".into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hfield(name: &str, value: &[u8]) -> Vec<u8> {
        let mut f = name.as_bytes().to_vec();
        f.push(b'=');
        f.extend(value);
        let mut out = (f.len() as u32).to_le_bytes().to_vec();
        out.extend(f);
        out
    }

    fn record(header: &[u8], data: &[u8]) -> Vec<u8> {
        let mut out = (header.len() as u32).to_le_bytes().to_vec();
        out.extend(header);
        out.extend((data.len() as u32).to_le_bytes());
        out.extend(data);
        out
    }

    #[test]
    fn parses_chunk_records() {
        let conn_data = [hfield("topic", b"/a"), hfield("type", b"std_msgs/Bool")].concat();
        let conn = record(
            &[hfield("op", &[7]), hfield("conn", &1u32.to_le_bytes()), hfield("topic", b"/a")].concat(),
            &conn_data,
        );
        let mut t = 2u32.to_le_bytes().to_vec();
        t.extend(5u32.to_le_bytes());
        let msg = record(&[hfield("op", &[2]), hfield("conn", &1u32.to_le_bytes()), hfield("time", &t)].concat(), &[1]);
        let both = [conn, msg.clone()].concat();
        let recs = Ros1Record::parse_all(&both).unwrap();
        assert_eq!(
            recs,
            vec![
                Ros1Record::Connection { conn: 1, topic: "/a".into(), msg_type: "std_msgs/Bool".into() },
                Ros1Record::Message { conn: 1, time_ns: 2_000_000_005, data: &[1] }
            ]
        );
        for cut in 1..msg.len() {
            assert!(Ros1Record::parse_all(&msg[..cut]).is_err());
        }
    }

    #[test]
    fn decompresses_lz4_frames_and_bz2() {
        let raw: Vec<u8> = (0..1000u32).flat_map(|v| (v % 7).to_le_bytes()).collect();
        let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
        std::io::Write::write_all(&mut enc, &raw).unwrap();
        let (lz, res) = enc.finish();
        res.unwrap();
        assert_eq!(decompress("lz4", &lz, raw.len()).unwrap(), raw);
        let mut bz = bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::fast());
        std::io::Write::write_all(&mut bz, &raw).unwrap();
        let bz = bz.finish().unwrap();
        assert_eq!(decompress("bz2", &bz, raw.len()).unwrap(), raw);
        assert!(decompress("lz4", &lz[..lz.len() / 2], raw.len()).is_err());
        assert!(decompress("zip", &raw, raw.len()).is_err());
    }

    #[test]
    fn lying_lengths_are_errors_not_allocations() {
        let raw = vec![3u8; 1000];
        let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
        std::io::Write::write_all(&mut enc, &raw).unwrap();
        let (lz, res) = enc.finish();
        res.unwrap();
        let mut bz = bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::fast());
        std::io::Write::write_all(&mut bz, &raw).unwrap();
        let bz = bz.finish().unwrap();
        for (codec, data) in [("lz4", &lz), ("bz2", &bz)] {
            let e = decompress(codec, data, u32::MAX as usize).unwrap_err();
            assert_eq!(e, format!("{codec} chunk decompressed to 1000 bytes, header says 4294967295"));
            let e = decompress(codec, data, 10).unwrap_err();
            assert_eq!(e, format!("{codec} chunk decompresses past the 10 bytes its header says"));
        }
        let lie = u32::MAX.to_le_bytes();
        assert_eq!(
            parse_header_fields(&[&lie[..], b"op=\x05"].concat()).unwrap_err(),
            "header field of 4294967295 bytes with 4 left"
        );
        assert_eq!(
            Ros1Record::parse_all(&[&lie[..], &[0; 120]].concat()).unwrap_err(),
            "record header of 4294967295 bytes with 120 left"
        );

        // Whole bags: a chunk that claims 4 GiB of records, a record header and a record's data
        // that claim 4 GiB each.
        let chunk_header =
            [hfield("op", &[OP_CHUNK]), hfield("compression", b"lz4"), hfield("size", &u32::MAX.to_le_bytes())]
                .concat();
        let bags = [
            ([MAGIC, &record(&chunk_header, &lz)].concat(), "header says 4294967295"),
            ([MAGIC, &lie[..], &[0; 120]].concat(), "record header of 4294967295 bytes cut off"),
            (
                [MAGIC, &8u32.to_le_bytes(), &hfield("op", &[OP_CHUNK_INFO]), &lie[..], &[0; 120]].concat(),
                "record data of 4294967295 bytes cut off",
            ),
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lying.bag");
        for (bag, want) in bags {
            std::fs::write(&path, &bag).unwrap();
            match read(&path, &mut |_, _, _| Ok(())) {
                Err(DemoError::Container { reason, .. }) => assert!(reason.contains(want), "{reason}"),
                other => panic!("{other:?}"),
            }
        }
    }
}
