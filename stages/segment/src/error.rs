//! What can go wrong, with the file and the field it concerns.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SegmentError {
    /// A model directory or one of its files is missing, unreadable or malformed.
    #[error("model {}: {problem}", path.display())]
    ModelFile { path: PathBuf, problem: String },
    /// The model's labels are not the ones the caller expects.
    #[error("model labels {model} do not match the expected labels {expected}")]
    LabelMismatch { model: String, expected: String },
    /// The CT holds nothing to segment.
    #[error("the CT is empty or holds only air (no voxel above {threshold_hu} HU)")]
    EmptyVolume { threshold_hu: f32 },
    /// The network found none of a label that must be there (e.g. no kidney).
    #[error("the segmentation holds no {label} (label {value})")]
    NothingFound { label: String, value: u8 },
    /// Bad parameters or a bad training set.
    #[error("invalid {field}: {problem}")]
    Invalid { field: String, problem: String },
    /// Reading or writing a file (checkpoints, training output).
    #[error("{}: {problem}", path.display())]
    Io { path: PathBuf, problem: String },
}

impl SegmentError {
    pub(crate) fn invalid(field: impl Into<String>, problem: impl Into<String>) -> Self {
        SegmentError::Invalid { field: field.into(), problem: problem.into() }
    }
    pub(crate) fn model(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        SegmentError::ModelFile { path: path.into(), problem: problem.into() }
    }
    pub(crate) fn io(path: impl Into<PathBuf>, problem: impl std::fmt::Display) -> Self {
        SegmentError::Io { path: path.into(), problem: problem.to_string() }
    }
}
