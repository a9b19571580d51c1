//! A dataset version's episodes as 9-D guidance tuples: the cauter as the left tool and the grasper
//! as the right one (the reference task: the cauter enters from the left, the grasper from the
//! right), then the camera position from the shards' `observation.camera_pose`; mm, scene frame.

use std::path::Path;

/// One episode of a dataset version that records the camera pose.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetEpisode {
    /// `<patient>/<episode>`.
    pub key: String,
    pub split: String,
    /// Row-major `n × 9`, [`crate::TUPLE_NAMES`].
    pub tuples: Vec<f64>,
}

/// Tuples from 16-value states and camera positions, one per frame.
pub fn state_tuples<'a>(
    states: impl Iterator<Item = &'a [f32; 16]>,
    camera: impl Iterator<Item = [f64; 3]>,
) -> Vec<f64> {
    let mut tuples = Vec::new();
    for (s, c) in states.zip(camera) {
        tuples.extend([0, 1, 2, 7, 8, 9].map(|i| f64::from(s[i])));
        tuples.extend(c);
    }
    tuples
}

/// The episodes of the dataset version in `dir` that record a camera pose at every frame, in
/// dataset.json's order, and the number of episodes in the version. Each shard is checked against
/// dataset.json's sha256 as it is read; an error names the file.
pub fn read_dataset_tuples(dir: &Path) -> Result<(Vec<DatasetEpisode>, usize), String> {
    let episodes = surgforge_export::read_episodes(dir, &[]).map_err(|e| e.to_string())?;
    let total = episodes.len();
    let with_camera = episodes
        .into_iter()
        .filter_map(|e| {
            let camera = e.camera_pose?;
            let tuples = state_tuples(e.state.iter(), camera.iter().map(|c| [c[0], c[1], c[2]]));
            Some(DatasetEpisode { key: e.entry.key, split: e.entry.split, tuples })
        })
        .collect();
    Ok((with_camera, total))
}
