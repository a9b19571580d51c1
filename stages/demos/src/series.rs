//! A recording before synchronisation: one time series per role, each with its source topic.

use std::path::PathBuf;

use crate::messages::Pose;
use crate::pixels::{DepthImage, RgbImage};
use surgforge_contract::CameraIntrinsics;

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
///
/// The camera tracks hold the frames' pixels (`C`, `D`), or, while the pixels are still being
/// decoded off the reading thread, their index among the frames of the track (`usize`).
#[derive(Debug, Clone, PartialEq)]
pub struct Recording<C = RgbImage, D = DepthImage> {
    /// The bag, folder or file the recording came from.
    pub source: PathBuf,
    pub color: Track<C>,
    pub depth: Option<Track<D>>,
    pub camera_info: Option<CameraIntrinsics>,
    pub cauter: Track<Pose>,
    pub grasper: Track<Pose>,
    /// Grasper opening angle, radians.
    pub jaw: Option<Track<f64>>,
    pub cutting: Option<Track<bool>>,
    /// The camera pose, in the scene frame like the tools.
    pub camera_pose: Option<Track<Pose>>,
    /// Instrument buttons, `(name, samples)` in name order.
    pub buttons: Vec<(String, Track<bool>)>,
    /// No image role is mapped: `color` is empty and the frames are on the clock of
    /// `camera_pose` if mapped, else of `cauter`.
    pub kinematic_only: bool,
}

fn indexed<T>(track: Track<T>) -> (Track<usize>, Vec<T>) {
    let mut values = Vec::with_capacity(track.samples.len());
    let samples = track
        .samples
        .into_iter()
        .enumerate()
        .map(|(i, (t, v))| {
            values.push(v);
            (t, i)
        })
        .collect();
    (Track { topic: track.topic, samples }, values)
}

impl<C, D> Recording<C, D> {
    /// The same recording with each camera frame replaced by its index in its track, and the
    /// frames themselves, in that order.
    pub fn into_indexed(self) -> (Recording<usize, usize>, Vec<C>, Vec<D>) {
        let (color, colors) = indexed(self.color);
        let (depth, depths) = match self.depth.map(indexed) {
            Some((t, v)) => (Some(t), v),
            None => (None, Vec::new()),
        };
        let rec = Recording {
            source: self.source,
            color,
            depth,
            camera_info: self.camera_info,
            cauter: self.cauter,
            grasper: self.grasper,
            jaw: self.jaw,
            cutting: self.cutting,
            camera_pose: self.camera_pose,
            buttons: self.buttons,
            kinematic_only: self.kinematic_only,
        };
        (rec, colors, depths)
    }
}
