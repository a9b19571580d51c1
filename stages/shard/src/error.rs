//! [`ShardError`]: what can go wrong writing, releasing or reading a dataset.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("invalid shard parameters: {0}")]
    Params(String),
    /// An episode input that cannot be sharded (names the patient and episode).
    #[error("patient {patient}, episode {episode}: {reason}")]
    Input { patient: String, episode: String, reason: String },
    /// An episode directory that cannot be read.
    #[error("{path}: {reason}")]
    EpisodeDir { path: PathBuf, reason: String },
    #[error("{path}: parquet: {reason}")]
    Parquet { path: PathBuf, reason: String },
    #[error("{path}: mcap: {reason}")]
    Mcap { path: PathBuf, reason: String },
    #[error("{path}: {reason}")]
    Json { path: PathBuf, reason: String },
    /// A release of this version exists and its content differs.
    #[error("{path}: a release of this version exists with different content ({reason}); bump the version")]
    ReleaseExists { path: PathBuf, reason: String },
    /// The version was built without some of its manifest's patients.
    #[error(
        "{path}: this version leaves out {} patient(s): {}; release it anyway with --allow-missing",
        patients.len(),
        patients.join(", ")
    )]
    PatientsLeftOut { path: PathBuf, patients: Vec<String> },
}

pub type Result<T, E = ShardError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ShardError + '_ {
    move |source| ShardError::Io { path: path.to_path_buf(), source }
}
