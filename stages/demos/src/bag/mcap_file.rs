//! The thin I/O layer over the mcap crate's sans-io [`LinearReader`] (chunks: zstd, lz4 or none).
//!
//! Messages are handed to the visitor as slices of the reader's (decompressed) buffer, so a
//! message's bytes are not copied on their way to the decoder; the visitor copies what it keeps.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader};

use super::{Channel, Visitor};
use crate::error::{DemoError, Result, io_err};

fn container_err(path: &Path, e: mcap::McapError) -> DemoError {
    DemoError::Container {
        path: path.to_path_buf(),
        reason: match e {
            mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc => format!("truncated MCAP ({e})"),
            e => format!("corrupt MCAP: {e}"),
        },
    }
}

pub(super) fn read(path: &Path, visit: &mut Visitor<'_>) -> Result<()> {
    let mut file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut reader = LinearReader::new();
    // Schema id → (name, encoding); channel id → channel. The summary section repeats both
    // (same ids, same contents); the first definition wins.
    let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
    let mut channels: HashMap<u16, Arc<Channel>> = HashMap::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| container_err(path, e))? {
            LinearReadEvent::ReadRequest(need) => {
                // Read in large pieces: the reader asks for what the next record needs, which is
                // small for headers.
                let buf = reader.insert(need.max(1 << 20));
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
                match mcap::parse_record(opcode, data).map_err(|e| container_err(path, e))? {
                    Record::Schema { header, .. } => {
                        schemas.entry(header.id).or_insert((header.name, header.encoding));
                    }
                    Record::Channel(c) => {
                        if channels.contains_key(&c.id) {
                            continue;
                        }
                        let (msg_type, schema_encoding) = match c.schema_id {
                            0 => (String::new(), String::new()),
                            id => schemas.get(&id).cloned().ok_or_else(|| DemoError::Container {
                                path: path.to_path_buf(),
                                reason: format!("corrupt MCAP: channel {} names unknown schema {id}", c.topic),
                            })?,
                        };
                        let ch =
                            Channel { topic: c.topic, msg_type, message_encoding: c.message_encoding, schema_encoding };
                        channels.insert(c.id, Arc::new(ch));
                    }
                    Record::Message { header, data } => {
                        let ch = channels.get(&header.channel_id).ok_or_else(|| DemoError::Container {
                            path: path.to_path_buf(),
                            reason: format!(
                                "corrupt MCAP: message {} on unknown channel {}",
                                header.sequence, header.channel_id
                            ),
                        })?;
                        let t = i64::try_from(header.log_time).unwrap_or(i64::MAX);
                        visit(ch, t, &data)?;
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(())
}
