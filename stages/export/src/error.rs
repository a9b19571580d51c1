//! [`ExportError`]: what can go wrong exporting a dataset version.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("invalid export parameters: {0}")]
    Params(String),
    /// The dataset version to export is damaged or unreadable.
    #[error("{path}: {reason}")]
    Dataset { path: PathBuf, reason: String },
    /// One episode cannot be exported (names it, with the shard it came from).
    #[error("episode {key} ({file}): {reason}")]
    Episode { key: String, file: String, reason: String },
    #[error("{path}: parquet: {reason}")]
    Parquet { path: PathBuf, reason: String },
    /// The video encoder is missing or failed.
    #[error("video encoding: {0}")]
    Video(String),
    /// A LeRobot dataset folder that cannot be read (import).
    #[error("{path}: {reason}")]
    LeRobot { path: PathBuf, reason: String },
}

pub type Result<T, E = ExportError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io { path: path.to_path_buf(), source }
}
