//! [`NiftiError`]: the one error of reading and writing NIfTI files, naming the file.

use std::path::{Path, PathBuf};

/// A NIfTI file that could not be read or written: the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct NiftiError {
    pub path: PathBuf,
    pub problem: String,
}

impl NiftiError {
    pub(crate) fn new(path: &Path, problem: impl Into<String>) -> Self {
        NiftiError { path: path.to_path_buf(), problem: problem.into() }
    }
}
