//! Errors of the demos stage. Each names what it can: the file, the topic, the field.

use std::path::PathBuf;

/// An error decoding one serialized message (CDR or ROS 1). Pure: it knows bytes, not files.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The buffer ended before `field` could be read.
    #[error("truncated message: {field} needs {needed} bytes at offset {offset}, {available} left")]
    Truncated { field: &'static str, offset: usize, needed: usize, available: usize },
    /// The CDR encapsulation header names a representation other than plain CDR (LE or BE).
    #[error("unsupported CDR encapsulation {0:#06x} (expected 0x0000 CDR_BE or 0x0001 CDR_LE)")]
    Encapsulation(u16),
    /// A field holds a value that cannot be right (a string that is not UTF-8, an unknown encoding).
    #[error("invalid {field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// A message type this crate does not decode.
    #[error("unsupported message type {0}")]
    UnsupportedType(String),
}

/// Any error of the demos stage.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The container (MCAP, ROS 1 bag, folder) is malformed or truncated.
    #[error("{path}: {reason}")]
    Container { path: PathBuf, reason: String },
    /// A channel whose message or schema encoding we do not read.
    #[error("{path}: topic {topic}: {what} encoding is {found:?}, expected {expected:?}")]
    WrongEncoding { path: PathBuf, topic: String, what: &'static str, found: String, expected: &'static str },
    /// One message failed to decode.
    #[error("{path}: topic {topic} ({msg_type}) at {time_ns} ns: {source}")]
    Decode {
        path: PathBuf,
        topic: String,
        msg_type: String,
        time_ns: i64,
        #[source]
        source: Box<DecodeError>,
    },
    /// A topic the mapping requires is not in the recording.
    #[error("{path}: missing topic {topic} (mapped as {role}); topics present: {present}")]
    MissingTopic { path: PathBuf, topic: String, role: &'static str, present: String },
    /// The mapping's recorded scene transform (`scene_tf`) is not in the recording.
    #[error("{path}: no transform {parent} ← {child} on {topics} (mapped as scene_tf); {seen}")]
    MissingTransform { path: PathBuf, parent: String, child: String, topics: String, seen: String },
    /// A topic exists but has a type that cannot serve its role.
    #[error("{path}: topic {topic} has type {found}, which cannot serve as {role}")]
    WrongType { path: PathBuf, topic: String, role: &'static str, found: String },
    /// Validation rejected the episode (policy `reject`).
    #[error("{path}: rejected: {finding}")]
    Rejected { path: PathBuf, finding: String },
    /// Nothing left after synchronisation.
    #[error("{path}: no frames left after synchronisation: {reason}")]
    Empty { path: PathBuf, reason: String },
    /// An image could not be decoded or encoded.
    #[error("{path}: image: {reason}")]
    Image { path: PathBuf, reason: String },
}

pub type Result<T, E = DemoError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> DemoError {
    let path = path.into();
    move |source| DemoError::Io { path, source }
}
