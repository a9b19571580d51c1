//! The thin I/O layer over the mcap crate's sans-io [`LinearReader`].
//!
//! The reader hands over whole chunks; this layer decompresses each one (zstd, lz4 or none) into
//! a buffer of its own — the next few on rayon's pool while the current one is walked — and walks
//! its records in place, in file order. A message reaches the visitor as a slice
//! of that buffer which the visitor may keep without a copy ([`MessageBytes::to_shared`]).

use std::collections::{HashMap, VecDeque};
use std::io::Read;
use std::path::Path;
use std::sync::{Arc, Mutex};

use mcap::records::{ChunkHeader, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::{Channel, MessageBytes, MessageVisitor, claimed_size};
use crate::error::{DemoError, Result, io_err};

/// One field of an MCAP record, as the specification lays them out.
#[derive(Clone, Copy)]
enum Field {
    /// Fixed-size integers, this many bytes.
    Fixed(usize),
    /// `uint32` length, then UTF-8 bytes.
    Str,
    /// `uint32` length, then bytes.
    Bytes32,
    /// `uint64` length, then bytes.
    Bytes64,
    /// `uint32` byte length, then `string` → `string` entries.
    StrMap,
    /// `uint32` byte length, then fixed-size entries (maps of integers, arrays of pairs).
    Fixed32,
}

/// Checks every length inside a record against the bytes left before the mcap crate parses it: its
/// reader reserves a string's claimed length up front (a 30-byte channel record claiming a 4 GiB
/// topic made it ask for that much; found by `fuzz/` target `mcap`).
fn check_record_lengths(opcode: u8, body: &[u8]) -> std::result::Result<(), String> {
    use Field::*;
    let fields: &[Field] = match opcode {
        0x01 => &[Str, Str],
        0x03 => &[Fixed(2), Str, Str, Bytes32],
        0x04 => &[Fixed(4), Str, Str, StrMap],
        0x06 => &[Fixed(28), Str, Bytes64],
        0x07 => &[Fixed(2), Fixed32],
        0x08 => &[Fixed(32), Fixed32, Fixed(8), Str, Fixed(16)],
        0x09 => &[Fixed(16), Str, Str, Bytes64, Fixed(4)],
        0x0A => &[Fixed(40), Str, Str],
        0x0B => &[Fixed(42), Fixed32],
        0x0C => &[Str, StrMap],
        0x0D => &[Fixed(16), Str],
        _ => return Ok(()),
    };
    let mut rest = body;
    let take = |rest: &mut &[u8], n: u64, what: &str| -> std::result::Result<(), String> {
        if n > rest.len() as u64 {
            return Err(format!("record 0x{opcode:02x}: {what} of {n} bytes, {} left in the record", rest.len()));
        }
        *rest = &rest[n as usize..];
        Ok(())
    };
    let len32 = |rest: &mut &[u8]| -> std::result::Result<u64, String> {
        let b = rest.get(..4).ok_or_else(|| format!("record 0x{opcode:02x} ends inside a length"))?;
        let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64;
        *rest = &rest[4..];
        Ok(n)
    };
    for &field in fields {
        match field {
            Fixed(n) => take(&mut rest, n as u64, "a fixed field")?,
            Str | Bytes32 | Fixed32 => {
                let n = len32(&mut rest)?;
                take(&mut rest, n, "a string or array")?;
            }
            Bytes64 => {
                let b = rest.get(..8).ok_or_else(|| format!("record 0x{opcode:02x} ends inside a length"))?;
                let n = u64::from_le_bytes(b.try_into().expect("8 bytes"));
                rest = &rest[8..];
                take(&mut rest, n, "a byte field")?;
            }
            StrMap => {
                let n = len32(&mut rest)?;
                let whole = rest;
                take(&mut rest, n, "a map")?;
                let mut map = &whole[..n as usize];
                while !map.is_empty() {
                    let k = len32(&mut map)?;
                    take(&mut map, k, "a map key")?;
                    let v = len32(&mut map)?;
                    take(&mut map, v, "a map value")?;
                }
            }
        }
    }
    Ok(())
}

/// [`mcap::parse_record`] after [`check_record_lengths`].
fn parse_record<'a>(path: &Path, opcode: u8, body: &'a [u8]) -> Result<Record<'a>> {
    check_record_lengths(opcode, body).map_err(|reason| DemoError::Container {
        path: path.to_path_buf(),
        reason: format!("corrupt MCAP: {reason}"),
    })?;
    mcap::parse_record(opcode, body).map_err(|e| container_err(path, e))
}

fn container_err(path: &Path, e: mcap::McapError) -> DemoError {
    DemoError::Container {
        path: path.to_path_buf(),
        reason: match e {
            mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc => format!("truncated MCAP ({e})"),
            e => format!("corrupt MCAP: {e}"),
        },
    }
}

/// The records of a chunk: `opcode u8, length u64 LE, body`, one after another.
fn chunk_records(buf: &[u8]) -> std::result::Result<Vec<(u8, &[u8])>, String> {
    let mut out = Vec::new();
    let mut rest = buf;
    while !rest.is_empty() {
        if rest.len() < 9 {
            return Err(format!("{} bytes left in a chunk, a record header needs 9", rest.len()));
        }
        let op = rest[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&rest[1..9]);
        let len = usize::try_from(u64::from_le_bytes(len)).unwrap_or(usize::MAX);
        if rest.len() - 9 < len {
            return Err(format!("a record of {len} bytes with {} left in its chunk", rest.len() - 9));
        }
        out.push((op, &rest[9..9 + len]));
        rest = &rest[9 + len..];
    }
    Ok(out)
}

/// Decompresses a chunk's records into a buffer of exactly `uncompressed_size` bytes. The header's
/// size is believed only as far as `data` could make it ([`claimed_size`]): zstd decompresses in one
/// call into a buffer of that size when `data` can hold it, and streams into a growing one otherwise.
fn decompress(
    header: &ChunkHeader,
    data: &[u8],
    zstd: &mut Option<zstd::bulk::Decompressor<'static>>,
) -> std::result::Result<Vec<u8>, String> {
    let size = usize::try_from(header.uncompressed_size).map_err(|_| "chunk too large".to_string())?;
    match header.compression.as_str() {
        "" if data.len() == size => Ok(data.to_vec()),
        "" => Err(format!("chunk of {} bytes, header says {size}", data.len())),
        "zstd" if size <= data.len().saturating_mul(claimed_size::ZSTD_MAX_RATIO) => {
            let mut out = Vec::new();
            // A size the memory cannot hold is an error, not an abort.
            out.try_reserve_exact(size).map_err(|e| format!("zstd chunk of {size} bytes: {e}"))?;
            let d = match zstd {
                Some(d) => d,
                None => zstd.insert(zstd::bulk::Decompressor::new().map_err(|e| format!("zstd: {e}"))?),
            };
            d.decompress_to_buffer(data, &mut out).map_err(|e| format!("zstd chunk: {e}"))?;
            claimed_size::check_len(&out, size, "zstd")?;
            Ok(out)
        }
        "zstd" => {
            let d = zstd::stream::read::Decoder::with_buffer(data).map_err(|e| format!("zstd: {e}"))?;
            claimed_size::read_claimed(d, size, data.len(), "zstd")
        }
        "lz4" => {
            let d = lz4::Decoder::new(data).map_err(|e| format!("lz4 chunk: {e}"))?;
            claimed_size::read_claimed(d, size, data.len(), "lz4")
        }
        other => Err(format!("chunk compression {other:?} is not supported (zstd, lz4, none)")),
    }
}

/// Schemas and channels seen so far, and the visitor.
struct Walker<'p, 'v, 'w> {
    path: &'p Path,
    visit: &'v mut MessageVisitor<'w>,
    /// Schema id → (name, encoding). The summary section repeats schemas and channels (same
    /// ids, same contents); the first definition wins.
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, Arc<Channel>>,
}

impl Walker<'_, '_, '_> {
    fn record(&mut self, record: Record<'_>, chunk: Option<&Arc<Vec<u8>>>) -> Result<()> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.entry(header.id).or_insert((header.name, header.encoding));
            }
            Record::Channel(c) => {
                if self.channels.contains_key(&c.id) {
                    return Ok(());
                }
                let (msg_type, schema_encoding) = match c.schema_id {
                    0 => (String::new(), String::new()),
                    id => self.schemas.get(&id).cloned().ok_or_else(|| DemoError::Container {
                        path: self.path.to_path_buf(),
                        reason: format!("corrupt MCAP: channel {} names unknown schema {id}", c.topic),
                    })?,
                };
                let ch = Channel { topic: c.topic, msg_type, message_encoding: c.message_encoding, schema_encoding };
                self.channels.insert(c.id, Arc::new(ch));
            }
            Record::Message { header, data } => {
                let ch = self.channels.get(&header.channel_id).ok_or_else(|| DemoError::Container {
                    path: self.path.to_path_buf(),
                    reason: format!(
                        "corrupt MCAP: message {} on unknown channel {}",
                        header.sequence, header.channel_id
                    ),
                })?;
                let t = i64::try_from(header.log_time).unwrap_or(i64::MAX);
                let bytes = match chunk {
                    Some(buf) => MessageBytes::within(buf, &data),
                    None => MessageBytes::borrowed(&data),
                };
                (self.visit)(ch, t, bytes)?;
            }
            _ => {}
        }
        Ok(())
    }
}

/// A chunk's records' bytes, or why they could not be had; `None` until decompressed.
type ChunkSlot = Arc<Mutex<Option<std::result::Result<Vec<u8>, String>>>>;

/// A chunk being decompressed on rayon's pool.
struct PendingChunk {
    header: ChunkHeader,
    done: ChunkSlot,
}

/// Chunks decompressed ahead of the one being walked: the next ones' zstd runs on the pool while
/// this thread parses and hands out messages, in file order.
const CHUNKS_AHEAD: usize = 2;

thread_local! {
    /// One zstd context per thread, for all the chunks it decompresses.
    static ZSTD: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> = const { std::cell::RefCell::new(None) };
}

pub(super) fn read(path: &Path, visit: &mut MessageVisitor<'_>) -> Result<()> {
    let mut file = std::fs::File::open(path).map_err(io_err(path))?;
    // No record is longer than the file: a corrupt length is an error, not a huge allocation.
    let file_len = file.metadata().map_err(io_err(path))?.len();
    let options = LinearReaderOptions::default()
        .with_emit_chunks(true)
        .with_record_length_limit(usize::try_from(file_len).unwrap_or(usize::MAX));
    let mut reader = LinearReader::new_with_options(options);
    let mut w = Walker { path, visit, schemas: HashMap::new(), channels: HashMap::new() };
    let mut ahead: VecDeque<PendingChunk> = VecDeque::new();
    rayon::in_place_scope(|scope| {
        let result = (|| -> Result<()> {
            while let Some(event) = reader.next_event() {
                let event = match event {
                    Ok(e) => e,
                    Err(e) => {
                        // What came before the damage is visited first, as a sequential reader would.
                        while let Some(c) = ahead.pop_front() {
                            w.chunk(c)?;
                        }
                        return Err(container_err(path, e));
                    }
                };
                match event {
                    LinearReadEvent::ReadRequest(need) => {
                        // In pieces of at least 256 KiB: the reader asks for just the next record,
                        // which for the small ones (message indexes, headers) would be a system call each.
                        let buf = reader.insert(need.max(256 << 10));
                        let n = loop {
                            match file.read(buf) {
                                Ok(n) => break n,
                                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                                Err(e) => return Err(io_err(path)(e)),
                            }
                        };
                        reader.notify_read(n);
                    }
                    LinearReadEvent::Record { data, opcode } => {
                        match parse_record(path, opcode, data)? {
                            Record::Chunk { header, data } => {
                                let done: ChunkSlot = Arc::new(Mutex::new(None));
                                let (slot, h, bytes) = (Arc::clone(&done), header.clone(), data.into_owned());
                                if h.compression.is_empty() {
                                    // Uncompressed: the copy out of the reader is the chunk's buffer.
                                    let size = usize::try_from(h.uncompressed_size).unwrap_or(usize::MAX);
                                    *lock(&slot) = Some(if bytes.len() == size {
                                        Ok(bytes)
                                    } else {
                                        Err(format!("chunk of {} bytes, header says {size}", bytes.len()))
                                    });
                                } else {
                                    scope.spawn(move |_| {
                                        let out = ZSTD.with(|z| decompress(&h, &bytes, &mut z.borrow_mut()));
                                        *lock(&slot) = Some(out);
                                    });
                                }
                                ahead.push_back(PendingChunk { header, done });
                                if ahead.len() > CHUNKS_AHEAD
                                    && let Some(c) = ahead.pop_front()
                                {
                                    w.chunk(c)?;
                                }
                            }
                            record => {
                                while let Some(c) = ahead.pop_front() {
                                    w.chunk(c)?;
                                }
                                w.record(record, None)?;
                            }
                        }
                    }
                }
            }
            while let Some(c) = ahead.pop_front() {
                w.chunk(c)?;
            }
            Ok(())
        })();
        // On an error the chunks still being decompressed finish before the scope ends; their
        // results are dropped.
        result
    })
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Walker<'_, '_, '_> {
    /// Waits for `c` to be decompressed (running queued pool work meanwhile) and walks it.
    fn chunk(&mut self, c: PendingChunk) -> Result<()> {
        let out = loop {
            if let Some(out) = lock(&c.done).take() {
                break out;
            }
            if rayon::yield_now() != Some(rayon::Yield::Executed) {
                std::thread::sleep(std::time::Duration::from_micros(20));
            }
        };
        let corrupt = |e: String| DemoError::Container {
            path: self.path.to_path_buf(),
            reason: format!(
                "corrupt MCAP chunk (messages {}..{} ns): {e}",
                c.header.message_start_time, c.header.message_end_time
            ),
        };
        let buf = Arc::new(out.map_err(corrupt)?);
        for (op, body) in chunk_records(&buf).map_err(corrupt)? {
            let record = parse_record(self.path, op, body)?;
            self.record(record, Some(&buf))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn record_lengths_beyond_the_record_are_refused_before_the_crate_reserves_them() {
        // A channel record: id, schema id, then a topic claiming 4 GiB in a 30-byte body.
        let mut body = vec![1, 0, 0, 0];
        body.extend(u32::MAX.to_le_bytes());
        body.extend(b"/topic and more bytes");
        let e = check_record_lengths(0x04, &body).expect_err("a lying topic length");
        assert!(e.contains("record 0x04: a string or array of 4294967295 bytes"), "{e}");
        // A metadata map whose second key lies, inside an honest map length.
        let mut body = Vec::new();
        body.extend(4u32.to_le_bytes());
        body.extend(b"name");
        let mut map = Vec::new();
        for (k, v) in [("a", "1"), ("bb", "22")] {
            map.extend((k.len() as u32).to_le_bytes());
            map.extend(k.as_bytes());
            map.extend((v.len() as u32).to_le_bytes());
            map.extend(v.as_bytes());
        }
        map.extend(1000u32.to_le_bytes());
        body.extend((map.len() as u32).to_le_bytes());
        body.extend(&map);
        assert!(check_record_lengths(0x0C, &body).expect_err("a lying key").contains("a map key of 1000 bytes"));
        // Honest records pass, trailing bytes (later spec fields) allowed; unknown opcodes are not ours to judge.
        let mut body = vec![1, 0, 0, 0];
        for s in ["/t", "cdr"] {
            body.extend((s.len() as u32).to_le_bytes());
            body.extend(s.as_bytes());
        }
        body.extend(0u32.to_le_bytes());
        body.extend([9, 9]);
        check_record_lengths(0x04, &body).expect("an honest channel");
        check_record_lengths(0x80, &[0xff; 3]).expect("an unknown opcode");
    }

    use std::collections::BTreeMap;

    use super::*;

    /// An MCAP with `n` messages of 1000 bytes each on one channel.
    fn mcap_bytes(chunked: bool, compression: Option<mcap::Compression>) -> Vec<u8> {
        mcap_bytes_sized(chunked, compression, None)
    }

    fn mcap_bytes_sized(chunked: bool, compression: Option<mcap::Compression>, chunk_size: Option<u64>) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .use_chunks(chunked)
            .compression(compression)
            .chunk_size(chunk_size)
            .create(&mut out)
            .unwrap();
        let s = w.add_schema("std_msgs/msg/Float64", "ros2msg", b"float64 data").unwrap();
        let c = w.add_channel(s, "/x", "cdr", &BTreeMap::new()).unwrap();
        for i in 0..5u32 {
            let header =
                mcap::records::MessageHeader { channel_id: c, sequence: i, log_time: u64::from(i), publish_time: 0 };
            w.write_to_known_channel(&header, &vec![i as u8; 1000]).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        out.into_inner()
    }

    /// (topic, log time, bytes, whether they were kept as a range of a larger buffer).
    type Read = (String, i64, Vec<u8>, bool);

    fn read_all(bytes: &[u8]) -> Result<Vec<Read>> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        std::fs::write(&path, bytes).unwrap();
        let mut got = Vec::new();
        read(&path, &mut |ch, t, b| {
            let shared = b.to_shared();
            got.push((ch.topic.clone(), t, shared.to_vec(), shared.buf.len() > b.as_slice().len()));
            Ok(())
        })?;
        Ok(got)
    }

    #[test]
    fn chunked_and_unchunked_files_give_the_same_messages() {
        let plain = read_all(&mcap_bytes(false, None)).unwrap();
        assert_eq!(plain.len(), 5);
        assert_eq!(plain[3], ("/x".to_string(), 3, vec![3u8; 1000], false));
        for c in [None, Some(mcap::Compression::Zstd), Some(mcap::Compression::Lz4)] {
            let got = read_all(&mcap_bytes(true, c)).unwrap();
            let strip = |v: &[Read]| v.iter().map(|m| (m.1, m.2.clone())).collect::<Vec<_>>();
            assert_eq!(strip(&got), strip(&plain), "{c:?}");
            // Kept as ranges of the chunk, not copies.
            assert!(got.iter().all(|m| m.3), "{c:?}");
        }
    }

    #[test]
    fn many_chunks_decompressed_ahead_keep_the_file_order() {
        let plain = read_all(&mcap_bytes(false, None)).unwrap();
        for c in [None, Some(mcap::Compression::Zstd), Some(mcap::Compression::Lz4)] {
            // About one message per chunk: five chunks, more than are decompressed ahead.
            let got = read_all(&mcap_bytes_sized(true, c, Some(900))).unwrap();
            assert_eq!(
                got.iter().map(|m| (m.1, m.2.clone())).collect::<Vec<_>>(),
                plain.iter().map(|m| (m.1, m.2.clone())).collect::<Vec<_>>(),
                "{c:?}"
            );
        }
    }

    #[test]
    fn a_damaged_chunk_is_an_error() {
        let good = mcap_bytes(true, Some(mcap::Compression::Zstd));
        // Damage the middle of the file (inside the compressed chunk).
        let mut bad = good.clone();
        let mid = bad.len() / 3;
        for b in &mut bad[mid..mid + 16] {
            *b ^= 0x5a;
        }
        match read_all(&bad) {
            Err(DemoError::Container { reason, .. }) => {
                assert!(reason.contains("corrupt") || reason.contains("MCAP"), "{reason}")
            }
            other => panic!("{other:?}"),
        }
        assert!(chunk_records(&[6, 1, 0]).is_err());
        assert!(chunk_records(&[6, 9, 0, 0, 0, 0, 0, 0, 0, 1]).is_err());
    }

    /// `bytes` with the `uncompressed_size` of every chunk set to `size`.
    fn with_chunk_size(bytes: &[u8], size: u64) -> Vec<u8> {
        let mut out = bytes.to_vec();
        let mut at = mcap::MAGIC.len();
        while at + 9 <= out.len() {
            let len = u64::from_le_bytes(out[at + 1..at + 9].try_into().unwrap()) as usize;
            if out[at] == 0x06 {
                // Chunk: message_start_time, message_end_time, then uncompressed_size.
                out[at + 9 + 16..at + 9 + 24].copy_from_slice(&size.to_le_bytes());
            }
            at += 9 + len;
        }
        out
    }

    #[test]
    fn lying_chunk_sizes_are_errors_not_allocations() {
        for c in [mcap::Compression::Zstd, mcap::Compression::Lz4] {
            let good = mcap_bytes(true, Some(c));
            for lie in [u64::from(u32::MAX), 1 << 40, u64::MAX] {
                match read_all(&with_chunk_size(&good, lie)) {
                    Err(DemoError::Container { reason, .. }) => {
                        assert!(reason.contains(&format!("header says {lie}")), "{c:?} {lie}: {reason}")
                    }
                    other => panic!("{c:?} {lie}: {other:?}"),
                }
            }
            // Shorter than the records: an error too, whichever codec says it.
            assert!(read_all(&with_chunk_size(&good, 10)).is_err(), "{c:?}");
        }
        let header = |compression: &str, uncompressed_size| ChunkHeader {
            message_start_time: 0,
            message_end_time: 0,
            uncompressed_size,
            uncompressed_crc: 0,
            compression: compression.into(),
            compressed_size: 0,
        };
        let raw = vec![5u8; 1000];
        let zst = zstd::bulk::compress(&raw, 3).unwrap();
        let mut z = None;
        assert_eq!(decompress(&header("zstd", 1000), &zst, &mut z).unwrap(), raw);
        let e = decompress(&header("zstd", u64::from(u32::MAX)), &zst, &mut z).unwrap_err();
        assert_eq!(e, "zstd chunk decompressed to 1000 bytes, header says 4294967295");
        let e = decompress(&header("", u64::from(u32::MAX)), &raw, &mut z).unwrap_err();
        assert_eq!(e, "chunk of 1000 bytes, header says 4294967295");
    }
}
