//! Bag containers: ROS 2 MCAP (one file or a rosbag2 directory), rosbag2's sqlite3 storage (`.db3`
//! files or their directory) and ROS 1 `.bag`.
//!
//! [`read_bag`] visits every message in file order with its [`Channel`]; it checks the container,
//! not the encodings, so that `inspect` can describe any bag and ingestion can refuse only the
//! topics it needs (see [`Channel::check_ros`]).

mod claimed_size;
mod mcap_file;
mod mcap_write;
mod ros1;
mod rosbag2;
mod sqlite3;

use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use mcap_write::{ChunkCompression, Ros2BagWriter};
pub use ros1::{Ros1Record, parse_header_fields};
pub use rosbag2::{
    FileInformation, Nanoseconds, NanosecondsSinceEpoch, Rosbag2Metadata, TopicMetadata, TopicWithCount,
    parse_metadata_yaml,
};

use crate::error::{DemoError, Result};
use crate::wire::WireFormat;

/// Called with each message: its channel, log time (ns) and serialized bytes.
pub type Visitor<'a> = dyn FnMut(&Channel, i64, &[u8]) -> Result<()> + 'a;

/// Like [`Visitor`], with bytes that can be kept without a copy ([`MessageBytes::to_shared`]).
pub type MessageVisitor<'a> = dyn FnMut(&Channel, i64, MessageBytes<'_>) -> Result<()> + 'a;

/// A message's serialized bytes, borrowed for the call; where the container holds them in a
/// buffer of its own that it gives away (a decompressed MCAP or ROS 1 chunk), also that buffer.
#[derive(Debug, Clone, Copy)]
pub struct MessageBytes<'a> {
    data: &'a [u8],
    /// The buffer `data` lies in, and where.
    shared: Option<(&'a Arc<Vec<u8>>, usize)>,
}

impl<'a> MessageBytes<'a> {
    /// Bytes that are not in a shareable buffer.
    pub fn borrowed(data: &'a [u8]) -> Self {
        Self { data, shared: None }
    }

    /// `data`, a slice of `buf`, shareable (borrowed only if it is not inside `buf`).
    pub(crate) fn within(buf: &'a Arc<Vec<u8>>, data: &'a [u8]) -> Self {
        let start = (data.as_ptr() as usize).wrapping_sub(buf.as_ptr() as usize);
        if start <= buf.len() && data.len() <= buf.len() - start {
            Self { data, shared: Some((buf, start)) }
        } else {
            Self::borrowed(data)
        }
    }

    pub fn as_slice(&self) -> &'a [u8] {
        self.data
    }

    /// The bytes, owned: the buffer they lie in is shared (no copy) where there is one.
    pub fn to_shared(&self) -> SharedBytes {
        match self.shared {
            Some((buf, start)) => SharedBytes { buf: Arc::clone(buf), start, end: start + self.data.len() },
            None => SharedBytes { buf: Arc::new(self.data.to_vec()), start: 0, end: self.data.len() },
        }
    }
}

/// Owned message bytes, possibly a range of a shared chunk buffer.
#[derive(Debug, Clone)]
pub struct SharedBytes {
    buf: Arc<Vec<u8>>,
    start: usize,
    end: usize,
}

impl std::ops::Deref for SharedBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }
}

/// What kind of recording a bag is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BagProfile {
    /// ROS 2 messages in MCAP (`profile: ros2`).
    Ros2,
    /// ROS 1 bag format 2.0.
    Ros1,
}

/// One topic of a bag as its container declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel {
    pub topic: String,
    /// ROS type name as stored (`geometry_msgs/msg/PoseStamped` or `geometry_msgs/PoseStamped`).
    pub msg_type: String,
    /// MCAP `message_encoding` (`cdr` for ROS 2); `ros1` for ROS 1 bags.
    pub message_encoding: String,
    /// MCAP schema encoding (`ros2msg`); `ros1msg` for ROS 1 bags.
    pub schema_encoding: String,
}

impl Channel {
    /// The wire format of this channel's messages, or an error naming the file, the topic and
    /// the encoding when it is not one this crate decodes.
    pub fn check_ros(&self, path: &Path) -> Result<WireFormat> {
        let wrong = |what, found: &str, expected| DemoError::WrongEncoding {
            path: path.to_path_buf(),
            topic: self.topic.clone(),
            what,
            found: found.to_string(),
            expected,
        };
        match self.message_encoding.as_str() {
            "cdr" => {
                if self.schema_encoding != "ros2msg" && !self.schema_encoding.is_empty() {
                    return Err(wrong("schema", &self.schema_encoding, "ros2msg"));
                }
                Ok(WireFormat::Cdr)
            }
            "ros1" => Ok(WireFormat::Ros1),
            other => Err(wrong("message", other, "cdr")),
        }
    }
}

/// Visits every message of the bag at `path` — an `.mcap` file, a rosbag2 sqlite3 `.db3` file, a
/// rosbag2 directory (with `metadata.yaml`) or a ROS 1 `.bag` — in file order (a `.db3` file's in
/// timestamp order). `visit` gets the channel, the log time
/// (ns) and the serialized bytes; an error it returns stops the walk and is returned.
pub fn read_bag(path: &Path, visit: &mut Visitor<'_>) -> Result<BagProfile> {
    read_bag_messages(path, &mut |ch, t, bytes| visit(ch, t, bytes.as_slice()))
}

/// [`read_bag`] with [`MessageBytes`], which a visitor can keep without copying them.
pub fn read_bag_messages(path: &Path, visit: &mut MessageVisitor<'_>) -> Result<BagProfile> {
    let kind = detect(path)?;
    match kind {
        Detected::Mcap => {
            mcap_file::read(path, visit)?;
            Ok(BagProfile::Ros2)
        }
        Detected::Rosbag2Dir(rosbag2::Storage::Mcap, files) => {
            for f in files {
                mcap_file::read(&f, visit)?;
            }
            Ok(BagProfile::Ros2)
        }
        Detected::Rosbag2Dir(rosbag2::Storage::Sqlite3, files) => {
            for f in files {
                sqlite3::read(&f, visit)?;
            }
            Ok(BagProfile::Ros2)
        }
        Detected::Sqlite3 => {
            sqlite3::read(path, visit)?;
            Ok(BagProfile::Ros2)
        }
        Detected::Ros1 => {
            ros1::read(path, visit)?;
            Ok(BagProfile::Ros1)
        }
    }
}

enum Detected {
    Mcap,
    Rosbag2Dir(rosbag2::Storage, Vec<PathBuf>),
    Sqlite3,
    Ros1,
}

fn detect(path: &Path) -> Result<Detected> {
    let meta = std::fs::metadata(path).map_err(crate::error::io_err(path))?;
    if meta.is_dir() {
        return rosbag2::files(path).map(|(storage, files)| Detected::Rosbag2Dir(storage, files));
    }
    let mut head = [0u8; 16];
    let n = {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(crate::error::io_err(path))?;
        let mut n = 0;
        while n < head.len() {
            match f.read(&mut head[n..]).map_err(crate::error::io_err(path))? {
                0 => break,
                k => n += k,
            }
        }
        n
    };
    if head[..n].starts_with(mcap::MAGIC) {
        Ok(Detected::Mcap)
    } else if head[..n].starts_with(ros1::MAGIC) {
        Ok(Detected::Ros1)
    } else if head[..n].starts_with(sqlite3::MAGIC) {
        Ok(Detected::Sqlite3)
    } else if head[..n].starts_with(b"#ROSBAG V") {
        Err(DemoError::Container { path: path.to_path_buf(), reason: "ROS 1 bag of a version other than 2.0".into() })
    } else {
        Err(DemoError::Container {
            path: path.to_path_buf(),
            reason: format!(
                "not an MCAP file, a rosbag2 sqlite3 file, a ROS 1 bag or a rosbag2 directory (starts with {:02x?})",
                &head[..n]
            ),
        })
    }
}
