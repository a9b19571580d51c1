//! A recording before synchronisation: one time series per role, each with its source topic.

use std::path::PathBuf;

use crate::messages::{CameraInfo, Pose};
use crate::pixels::{DepthImage, RgbImage};

/// Samples of one topic (or column), `(time ns, value)`, in the order they were read.
#[derive(Debug, Clone, PartialEq)]
pub struct Track<T> {
    /// The topic (or file/column) the samples came from; findings and reports name it.
    pub topic: String,
    pub samples: Vec<(i64, T)>,
}

impl<T> Track<T> {
    pub fn new(topic: impl Into<String>) -> Self {
        Self { topic: topic.into(), samples: Vec::new() }
    }

    pub fn times(&self) -> Vec<i64> {
        self.samples.iter().map(|(t, _)| *t).collect()
    }
}

/// Every stream an episode is built from. Tool poses are in the scene frame, millimetres, once
/// [`crate::ingest`] has applied the mapping's unit and transform.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The bag, folder or file the recording came from.
    pub source: PathBuf,
    pub color: Track<RgbImage>,
    pub depth: Option<Track<DepthImage>>,
    pub camera_info: Option<CameraInfo>,
    pub cauter: Track<Pose>,
    pub grasper: Track<Pose>,
    /// Grasper opening angle, radians.
    pub jaw: Option<Track<f64>>,
    pub cutting: Option<Track<bool>>,
}
