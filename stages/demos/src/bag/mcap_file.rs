//! The thin I/O layer over the mcap crate's streaming reader (chunks: zstd, lz4 or none).

use std::collections::HashMap;
use std::io::BufReader;
use std::path::Path;
use std::sync::Arc;

use super::{Channel, Visitor};
use crate::error::{DemoError, Result, io_err};

pub(super) fn read(path: &Path, visit: &mut Visitor<'_>) -> Result<()> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let reader = mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file));
    let mut channels: HashMap<u16, Arc<Channel>> = HashMap::new();
    for message in reader {
        let message = message.map_err(|e| DemoError::Container {
            path: path.to_path_buf(),
            reason: match e {
                mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc => {
                    format!("truncated MCAP ({e})")
                }
                e => format!("corrupt MCAP: {e}"),
            },
        })?;
        let ch = channels.entry(message.channel.id).or_insert_with(|| {
            let c = &message.channel;
            Arc::new(Channel {
                topic: c.topic.clone(),
                msg_type: c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                message_encoding: c.message_encoding.clone(),
                schema_encoding: c.schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
            })
        });
        let t = i64::try_from(message.log_time).unwrap_or(i64::MAX);
        visit(ch, t, &message.data)?;
    }
    Ok(())
}
