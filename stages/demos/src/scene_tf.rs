//! A recorded scene transform: the `parent ← child` transform of one frame pair on `/tf` or
//! `/tf_static` (`tf2_msgs/TFMessage`), which takes tool poses from the frame they are recorded in
//! (the child, e.g. a robot base) into the scene frame (the parent).
//!
//! A pair seen on a topic named `…tf_static` is static: it holds at every time (the last one
//! wins). Otherwise the transforms are a time series, put onto each tool sample's time the way
//! tool poses are put onto the camera clock (linear translation, slerp rotation); tool samples
//! outside its time range are dropped (no extrapolation), which is a finding.
//!
//! Pure functions over samples; [`crate::ingest`] collects them while reading the bag.

use crate::geometry::{RigidTransform, quat_norm};
use crate::messages::{Pose, TransformStamped};
use crate::series::Track;
use crate::sync::interpolate_pose;

/// The frame pair to look up, as the mapping's `scene_tf` names it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneTfSource {
    /// The scene frame: `header.frame_id` of the transform.
    pub parent_frame_id: String,
    /// The frame the tool poses are recorded in: `child_frame_id` of the transform.
    pub child_frame_id: String,
    /// `tf2_msgs/TFMessage` topics searched.
    #[serde(default = "default_tf_topics")]
    pub topics: Vec<String>,
}

fn default_tf_topics() -> Vec<String> {
    vec!["/tf".into(), "/tf_static".into()]
}

/// tf2 ignores a leading slash in frame ids.
fn frame(id: &str) -> &str {
    id.strip_prefix('/').unwrap_or(id)
}

impl SceneTfSource {
    /// Whether `t` is the named pair.
    pub fn matches(&self, t: &TransformStamped) -> bool {
        frame(&t.header.frame_id) == frame(&self.parent_frame_id)
            && frame(&t.child_frame_id) == frame(&self.child_frame_id)
    }

    /// Whether transforms on `topic` are static.
    pub fn is_static_topic(topic: &str) -> bool {
        topic.ends_with("tf_static")
    }
}

/// The samples of the named pair, in recording units (translation as the bag stores it).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordedTransform {
    /// Time-varying samples `(ns, transform as a pose)`, in the order read.
    pub dynamic: Vec<(i64, Pose)>,
    /// The last static transform seen.
    pub fixed: Option<Pose>,
}

impl RecordedTransform {
    pub fn is_empty(&self) -> bool {
        self.dynamic.is_empty() && self.fixed.is_none()
    }

    /// Sorts the time series (stable) and normalises every rotation; `Err((time, norm))` names a
    /// rotation that cannot be one (zero, NaN or Inf).
    pub fn prepare(&mut self) -> Result<(), (i64, f64)> {
        self.dynamic.sort_by_key(|(t, _)| *t);
        let fix = |t: i64, p: &mut Pose| {
            let n = quat_norm(&p.orientation);
            if !(n.is_finite() && n > 1e-6 && p.position.iter().all(|v| v.is_finite())) {
                return Err((t, n));
            }
            p.orientation = p.orientation.map(|v| v / n);
            Ok(())
        };
        for (t, p) in &mut self.dynamic {
            fix(*t, p)?;
        }
        if let Some(p) = self.fixed.as_mut() {
            fix(0, p)?;
        }
        Ok(())
    }

    /// The child → parent transform at `t` with its translation × `mm_per_unit`; `None` outside
    /// the time series' range. A time series takes precedence over a static transform.
    pub fn at(&self, t: i64, mm_per_unit: f64) -> Option<RigidTransform> {
        let p = if self.dynamic.is_empty() { self.fixed? } else { interpolate_pose(&self.dynamic, t)? };
        Some(RigidTransform { translation: p.position.map(|v| v * mm_per_unit), rotation: p.orientation })
    }
}

/// Puts each pose of `track` (millimetres, child frame) into the parent frame; samples outside
/// the transform's time range are dropped. Returns how many were dropped and the first one's time.
pub fn apply_recorded_transform(
    track: &mut Track<Pose>,
    tf: &RecordedTransform,
    mm_per_unit: f64,
) -> (usize, Option<i64>) {
    let mut dropped = (0, None);
    track.samples.retain_mut(|(t, pose)| match tf.at(*t, mm_per_unit) {
        Some(x) => {
            let (position, orientation) = x.apply(&pose.position, &pose.orientation);
            *pose = Pose { position, orientation };
            true
        }
        None => {
            dropped.0 += 1;
            dropped.1 = Some(dropped.1.map_or(*t, |f: i64| f.min(*t)));
            false
        }
    });
    dropped
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::quat_angle;
    use crate::messages::Header;

    fn about_z(a: f64) -> [f64; 4] {
        [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()]
    }

    fn pose(p: [f64; 3], q: [f64; 4]) -> Pose {
        Pose { position: p, orientation: q }
    }

    #[test]
    fn matches_the_pair_ignoring_a_leading_slash() {
        let src: SceneTfSource =
            serde_json::from_str(r#"{"parent_frame_id": "scene", "child_frame_id": "/base"}"#).unwrap();
        assert_eq!(src.topics, vec!["/tf", "/tf_static"]);
        let t = |parent: &str, child: &str| TransformStamped {
            header: Header { frame_id: parent.into(), ..Default::default() },
            child_frame_id: child.into(),
            transform: Pose::default(),
        };
        assert!(src.matches(&t("/scene", "base")));
        assert!(!src.matches(&t("base", "scene")));
        assert!(SceneTfSource::is_static_topic("/tf_static") && !SceneTfSource::is_static_topic("/tf"));
        assert!(serde_json::from_str::<SceneTfSource>(r#"{"parent_frame_id": "a", "child": "b"}"#).is_err());
    }

    #[test]
    fn a_static_transform_holds_at_every_time() {
        let mut tf = RecordedTransform { dynamic: vec![], fixed: Some(pose([0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0])) };
        tf.prepare().unwrap();
        let x = tf.at(-5, 1000.0).unwrap();
        assert_eq!(x.translation, [100.0, 0.0, 0.0]);
        assert_eq!(x.rotation, [0.0, 0.0, 0.0, 1.0]);
        let mut track = Track { topic: "/c".into(), samples: vec![(0, pose([1.0, 2.0, 3.0], about_z(0.5)))] };
        assert_eq!(apply_recorded_transform(&mut track, &tf, 1000.0), (0, None));
        assert_eq!(track.samples[0].1.position, [101.0, 2.0, 3.0]);
    }

    #[test]
    fn a_moving_transform_is_interpolated_and_not_extrapolated() {
        // The child frame turns about z at 1 rad/s and moves 10 mm/s along x.
        let ms = 1_000_000;
        let mut tf = RecordedTransform {
            dynamic: (0..=10)
                .rev()
                .map(|i| (i * 100 * ms, pose([0.01 * i as f64 / 10.0, 0.0, 0.0], about_z(0.1 * i as f64))))
                .collect(),
            fixed: Some(pose([5.0; 3], [0.0, 0.0, 0.0, 1.0])),
        };
        tf.prepare().unwrap();
        let mut track = Track {
            topic: "/c".into(),
            samples: vec![
                (-ms, pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])),
                (250 * ms, pose([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])),
                (1001 * ms, pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])),
            ],
        };
        assert_eq!(apply_recorded_transform(&mut track, &tf, 1000.0), (2, Some(-ms)));
        let (t, p) = track.samples[0];
        assert_eq!(t, 250 * ms);
        // At 0.25 s: rotation 0.25 rad about z, translation 2.5 mm along x; the point (1, 0, 0)
        // is rotated, then moved.
        assert!((p.position[0] - (2.5 + 0.25f64.cos())).abs() < 1e-9, "{:?}", p.position);
        assert!((p.position[1] - 0.25f64.sin()).abs() < 1e-9);
        assert!(quat_angle(&p.orientation, &about_z(0.25)) < 1e-9);
    }

    #[test]
    fn a_degenerate_rotation_is_an_error() {
        let mut tf = RecordedTransform { dynamic: vec![(7, pose([0.0; 3], [0.0; 4]))], fixed: None };
        assert_eq!(tf.prepare().unwrap_err().0, 7);
        assert!(RecordedTransform::default().is_empty());
    }
}
