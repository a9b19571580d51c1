//! Writing ROS 2 bags as MCAP (profile `ros2`, CDR messages, `ros2msg` schemas): for the
//! scripted expert, benchmarks and tests.

use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::error::{DemoError, Result, io_err};
use crate::messages::{MsgKind, RosMessage, encode};
use crate::wire::WireFormat;

/// MCAP chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ChunkCompression {
    None,
    Zstd,
    Lz4,
}

/// A ROS 2 MCAP bag being written; call [`Ros2BagWriter::finish`] to close it.
pub struct Ros2BagWriter {
    path: PathBuf,
    w: mcap::Writer<BufWriter<std::fs::File>>,
    schemas: HashMap<MsgKind, u16>,
    channels: HashMap<String, (u16, MsgKind)>,
    sequence: u32,
}

impl Ros2BagWriter {
    pub fn create(path: &Path, compression: ChunkCompression) -> Result<Self> {
        let file = std::fs::File::create(path).map_err(io_err(path))?;
        let compression = match compression {
            ChunkCompression::None => None,
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let w = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("surgforge-demos/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(Self { path: path.to_path_buf(), w, schemas: HashMap::new(), channels: HashMap::new(), sequence: 0 })
    }

    /// Writes `msg` on `topic` (the topic's type is fixed by its first message) at `log_time_ns`.
    pub fn write(&mut self, topic: &str, msg: &RosMessage, log_time_ns: i64) -> Result<()> {
        let kind = msg.kind();
        let channel_id = match self.channels.get(topic) {
            Some(&(id, k)) if k == kind => id,
            Some(&(_, k)) => {
                return Err(DemoError::WrongType {
                    path: self.path.clone(),
                    topic: topic.into(),
                    role: k.ros2_name(),
                    found: kind.ros2_name().into(),
                });
            }
            None => {
                let schema_id = match self.schemas.get(&kind) {
                    Some(&s) => s,
                    None => {
                        let s = self
                            .w
                            .add_schema(kind.ros2_name(), "ros2msg", kind.ros2msg_definition().as_bytes())
                            .map_err(|e| mcap_err(&self.path, e))?;
                        self.schemas.insert(kind, s);
                        s
                    }
                };
                let id = self
                    .w
                    .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
                    .map_err(|e| mcap_err(&self.path, e))?;
                self.channels.insert(topic.to_string(), (id, kind));
                id
            }
        };
        let t = u64::try_from(log_time_ns).unwrap_or(0);
        self.sequence += 1;
        self.w
            .write_to_known_channel(
                &mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: t, publish_time: t },
                &encode(msg, WireFormat::Cdr),
            )
            .map_err(|e| mcap_err(&self.path, e))
    }

    pub fn finish(mut self) -> Result<()> {
        self.w.finish().map_err(|e| mcap_err(&self.path, e))?;
        Ok(())
    }
}

fn mcap_err(path: &Path, e: mcap::McapError) -> DemoError {
    DemoError::Container { path: path.to_path_buf(), reason: format!("writing MCAP: {e}") }
}
