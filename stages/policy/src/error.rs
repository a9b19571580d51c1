//! Errors: each names what it is about (a file, a config field, an episode).

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("config: `{field}` {problem}")]
    Config { field: String, problem: String },
    #[error("dataset {path}: {reason}")]
    Dataset { path: PathBuf, reason: String },
    #[error("episode {key}: frame {frame}: {reason}")]
    Frame { key: String, frame: usize, reason: String },
    #[error("model {path}: {reason}")]
    Model { path: PathBuf, reason: String },
}

impl PolicyError {
    pub fn io(path: &Path, e: impl ToString) -> Self {
        PolicyError::Io { path: path.to_path_buf(), reason: e.to_string() }
    }
    pub fn config(field: impl Into<String>, problem: impl Into<String>) -> Self {
        PolicyError::Config { field: field.into(), problem: problem.into() }
    }
}

impl From<surgforge_export::ExportError> for PolicyError {
    fn from(e: surgforge_export::ExportError) -> Self {
        PolicyError::Dataset { path: PathBuf::new(), reason: e.to_string() }
    }
}

pub type Result<T> = std::result::Result<T, PolicyError>;
