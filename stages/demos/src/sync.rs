//! Synchronisation onto the camera clock: every colour frame's timestamp is a sample time.
//!
//! - depth: the nearest depth frame within `depth_tolerance_ms`, else the frame is dropped;
//! - tool positions: linear interpolation between the samples around `t`; orientations: slerp
//!   along the shorter arc (exact at the samples);
//! - jaw angle: linear interpolation, held at its first/last value outside its range;
//! - cutting and the instrument buttons: held (the last value at or before `t`; `false` before
//!   the first);
//! - the camera pose, if mapped: as the tool poses;
//! - frames outside the time range covered by both tool poses (and the camera pose, if mapped),
//!   or inside a gap, are dropped (counted as `outside_tools`).
//!
//! A kinematic-only recording passes the times of its clock topic as `color_times`.
//!
//! Pure functions over timestamps and samples; images are referred to by index.

use crate::geometry::slerp;
use crate::messages::Pose;
use crate::validate::Finding;

/// Synchronisation parameters (part of the stage parameters).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SyncParams {
    /// Largest |t_colour − t_depth| for a pair, milliseconds.
    pub depth_tolerance_ms: f64,
}

impl Default for SyncParams {
    fn default() -> Self {
        Self { depth_tolerance_ms: 10.0 }
    }
}

/// The tool streams, in the scene frame, millimetres; each sorted by time.
#[derive(Debug, Clone, Copy)]
pub struct ToolTracks<'a> {
    pub cauter: &'a [(i64, Pose)],
    pub grasper: &'a [(i64, Pose)],
    /// Radians.
    pub jaw: Option<&'a [(i64, f64)]>,
    pub cutting: Option<&'a [(i64, bool)]>,
    /// Millimetres, scene frame, like the tools.
    pub camera_pose: Option<&'a [(i64, Pose)]>,
    /// In the mapping's name order.
    pub buttons: &'a [&'a [(i64, bool)]],
}

/// One kept camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncedFrame {
    pub timestamp_ns: i64,
    pub color_index: usize,
    pub depth_index: Option<usize>,
    /// The 16-value state (see [`crate::STATE_NAMES`]), f64 before storage.
    pub state: [f64; 16],
    /// Which piece of the recording, counting the gaps before it.
    pub segment: usize,
    /// The camera pose at the frame's time, if mapped.
    pub camera_pose: Option<Pose>,
    /// The buttons held at the frame's time, in [`ToolTracks::buttons`] order.
    pub buttons: Vec<bool>,
}

/// Frames not kept, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Drops {
    pub no_depth: usize,
    pub outside_tools: usize,
    pub in_gap: usize,
}

/// Statistics of one stream.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TopicStats {
    pub role: String,
    pub topic: String,
    pub count: usize,
    pub first_ns: i64,
    pub last_ns: i64,
    /// (count − 1) / duration.
    pub rate_hz: f64,
    pub largest_gap_ns: i64,
    /// Standard deviation of the intervals between samples, ns.
    pub jitter_ns: f64,
}

/// Per-episode report: the streams, what was dropped and why, validation findings.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct SyncReport {
    pub source: String,
    pub topics: Vec<TopicStats>,
    /// Camera frames considered for this episode.
    pub camera_frames: usize,
    pub frames_kept: usize,
    pub drops: Drops,
    /// Largest |t_colour − t_depth| among kept frames, ns.
    pub max_depth_offset_ns: i64,
    pub findings: Vec<Finding>,
}

impl SyncReport {
    /// Names the recording `to` where it said `from` (its path): in `source` and as the prefix of
    /// the topics and findings that name it (folders and LeRobot datasets use the path as topic).
    pub fn relabel(&mut self, from: &str, to: &str) {
        let swap = |s: &mut String| {
            if let Some(rest) = s.strip_prefix(from) {
                *s = format!("{to}{rest}");
            }
        };
        swap(&mut self.source);
        self.topics.iter_mut().for_each(|t| swap(&mut t.topic));
        for f in &mut self.findings {
            swap(&mut f.topic);
            f.detail = f.detail.replace(from, to);
        }
    }
}

/// Statistics of the sample times `times` (sorted).
pub fn topic_stats(role: &str, topic: &str, times: &[i64]) -> TopicStats {
    let intervals: Vec<f64> = times.windows(2).map(|w| (w[1] - w[0]) as f64).collect();
    let (first, last) = (times.first().copied().unwrap_or(0), times.last().copied().unwrap_or(0));
    let mean = intervals.iter().sum::<f64>() / intervals.len().max(1) as f64;
    let var = intervals.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / intervals.len().max(1) as f64;
    TopicStats {
        role: role.to_string(),
        topic: topic.to_string(),
        count: times.len(),
        first_ns: first,
        last_ns: last,
        rate_hz: if last > first { (times.len() - 1) as f64 / ((last - first) as f64 / 1e9) } else { 0.0 },
        largest_gap_ns: times.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0),
        jitter_ns: var.sqrt(),
    }
}

/// Index of the last sample at or before `t` (None if all are after).
fn at_or_before<T>(s: &[(i64, T)], t: i64) -> Option<usize> {
    s.partition_point(|(ts, _)| *ts <= t).checked_sub(1)
}

/// The pose at `t` by linear interpolation and slerp; `None` outside the samples' time range.
pub fn interpolate_pose(s: &[(i64, Pose)], t: i64) -> Option<Pose> {
    let i = at_or_before(s, t)?;
    let (t0, p0) = &s[i];
    if *t0 == t {
        return Some(*p0);
    }
    let (t1, p1) = s.get(i + 1)?;
    let a = (t - t0) as f64 / (t1 - t0) as f64;
    Some(Pose {
        position: [0, 1, 2].map(|k| p0.position[k] + a * (p1.position[k] - p0.position[k])),
        orientation: slerp(&p0.orientation, &p1.orientation, a),
    })
}

/// A scalar at `t` by linear interpolation, held at the ends; `None` if there are no samples.
pub fn interpolate_scalar(s: &[(i64, f64)], t: i64) -> Option<f64> {
    let Some(i) = at_or_before(s, t) else {
        return s.first().map(|(_, v)| *v);
    };
    let (t0, v0) = s[i];
    match s.get(i + 1) {
        Some(&(t1, v1)) if t0 != t => Some(v0 + (t - t0) as f64 / (t1 - t0) as f64 * (v1 - v0)),
        _ => Some(v0),
    }
}

/// The last value at or before `t`.
pub fn hold<T: Copy>(s: &[(i64, T)], t: i64) -> Option<T> {
    at_or_before(s, t).map(|i| s[i].1)
}

/// The nearest time in sorted `times` to `t`: (index, |offset| ns).
fn nearest(times: &[i64], t: i64) -> Option<(usize, i64)> {
    let j = times.partition_point(|&x| x < t);
    [j.checked_sub(1), (j < times.len()).then_some(j)]
        .into_iter()
        .flatten()
        .map(|k| (k, (times[k] - t).abs()))
        .min_by_key(|&(k, d)| (d, k))
}

/// Puts the tools onto the camera clock. `color_times` and `depth_times` are sorted;
/// `gaps` are sorted open intervals without data (see [`crate::validate`]).
pub fn sync_to_camera_clock(
    color_times: &[i64],
    depth_times: Option<&[i64]>,
    tools: &ToolTracks<'_>,
    gaps: &[(i64, i64)],
    params: &SyncParams,
) -> (Vec<SyncedFrame>, Drops, i64) {
    let tol = (params.depth_tolerance_ms * 1e6).round() as i64;
    let mut drops = Drops::default();
    let mut max_offset = 0;
    let mut frames = Vec::new();
    for (ci, &t) in color_times.iter().enumerate() {
        if gaps.iter().any(|&(a, b)| a < t && t < b) {
            drops.in_gap += 1;
            continue;
        }
        let depth_index = match depth_times {
            None => None,
            Some(d) => match nearest(d, t) {
                Some((k, off)) if off <= tol => {
                    max_offset = max_offset.max(off);
                    Some(k)
                }
                _ => {
                    drops.no_depth += 1;
                    continue;
                }
            },
        };
        let (Some(c), Some(g)) = (interpolate_pose(tools.cauter, t), interpolate_pose(tools.grasper, t)) else {
            drops.outside_tools += 1;
            continue;
        };
        let camera_pose = match tools.camera_pose {
            None => None,
            Some(cam) => match interpolate_pose(cam, t) {
                Some(p) => Some(p),
                None => {
                    drops.outside_tools += 1;
                    continue;
                }
            },
        };
        let buttons = tools.buttons.iter().map(|b| hold(b, t).unwrap_or(false)).collect();
        let cutting = tools.cutting.and_then(|s| hold(s, t)).unwrap_or(false);
        let jaw = tools.jaw.and_then(|s| interpolate_scalar(s, t)).unwrap_or(0.0);
        let mut state = [0.0; 16];
        state[0..3].copy_from_slice(&c.position);
        state[3..7].copy_from_slice(&c.orientation);
        state[7..10].copy_from_slice(&g.position);
        state[10..14].copy_from_slice(&g.orientation);
        state[14] = if cutting { 1.0 } else { 0.0 };
        state[15] = jaw;
        frames.push(SyncedFrame {
            timestamp_ns: t,
            color_index: ci,
            depth_index,
            state,
            segment: gaps.iter().filter(|&&(_, b)| b <= t).count(),
            camera_pose,
            buttons,
        });
    }
    (frames, drops, max_offset)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::quat_angle;

    const MS: i64 = 1_000_000;

    fn about_z(a: f64) -> [f64; 4] {
        [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()]
    }

    /// Tools sampled at 125 Hz (8 ms) from t = 0: position p(t) = p0 + v t, angle ω t about z.
    fn analytic(n: i64) -> Vec<(i64, Pose)> {
        (0..n)
            .map(|i| {
                let t = (i * 8 * MS) as f64 / 1e9;
                (
                    i * 8 * MS,
                    Pose { position: [10.0 + 3.0 * t, -2.0 - 7.5 * t, 0.25 * t], orientation: about_z(0.9 * t) },
                )
            })
            .collect()
    }

    #[test]
    fn linear_motion_and_constant_rate_rotation_are_exact() {
        let tools = analytic(200);
        let cam: Vec<i64> = (0..48).map(|i| 1 + i * 33_333_333).collect();
        let tracks =
            ToolTracks { cauter: &tools, grasper: &tools, jaw: None, cutting: None, camera_pose: None, buttons: &[] };
        let (frames, drops, _) = sync_to_camera_clock(&cam, None, &tracks, &[], &SyncParams::default());
        assert_eq!(drops, Drops::default());
        assert_eq!(frames.len(), 48);
        for f in &frames {
            let t = f.timestamp_ns as f64 / 1e9;
            let expect = [10.0 + 3.0 * t, -2.0 - 7.5 * t, 0.25 * t];
            for (k, e) in expect.iter().enumerate() {
                assert!((f.state[k] - e).abs() < 1e-6, "{} {e}", f.state[k]);
                assert!((f.state[7 + k] - e).abs() < 1e-6);
            }
            let q = [f.state[3], f.state[4], f.state[5], f.state[6]];
            assert!(quat_angle(&q, &about_z(0.9 * t)) < 1e-9);
        }
    }

    #[test]
    fn frames_outside_the_tools_range_are_dropped_and_ends_are_exact() {
        let tools = analytic(10); // 0 ..= 72 ms
        let cam = vec![-5 * MS, 0, 40 * MS, 72 * MS, 73 * MS];
        let tracks = ToolTracks {
            cauter: &tools,
            grasper: &tools[1..],
            jaw: None,
            cutting: None,
            camera_pose: None,
            buttons: &[],
        };
        let (frames, drops, _) = sync_to_camera_clock(&cam, None, &tracks, &[], &SyncParams::default());
        // The grasper starts at 8 ms: 0 and -5 are out, 73 too.
        assert_eq!(frames.iter().map(|f| f.timestamp_ns).collect::<Vec<_>>(), vec![40 * MS, 72 * MS]);
        assert_eq!(drops.outside_tools, 3);
        let last = &frames[1];
        assert_eq!(last.state[0..3], tools[9].1.position);
        assert_eq!(last.state[3..7], tools[9].1.orientation);
    }

    #[test]
    fn depth_pairs_by_nearest_within_tolerance() {
        let tools = analytic(100);
        let cam = vec![100 * MS, 200 * MS, 300 * MS];
        let depth = vec![95 * MS, 104 * MS, 215 * MS, 302 * MS];
        let tracks =
            ToolTracks { cauter: &tools, grasper: &tools, jaw: None, cutting: None, camera_pose: None, buttons: &[] };
        let (frames, drops, off) = sync_to_camera_clock(&cam, Some(&depth), &tracks, &[], &SyncParams::default());
        assert_eq!(frames.iter().map(|f| f.depth_index).collect::<Vec<_>>(), vec![Some(1), Some(3)]);
        assert_eq!(drops.no_depth, 1);
        assert_eq!(off, 4 * MS);
    }

    #[test]
    fn booleans_are_held_and_jaw_interpolated() {
        let tools = analytic(100);
        let cut = vec![(50 * MS, true), (100 * MS, false)];
        let jaw = vec![(0, 0.0), (100 * MS, 1.0)];
        let cam = vec![10 * MS, 50 * MS, 99 * MS, 100 * MS, 150 * MS];
        let tracks = ToolTracks {
            cauter: &tools,
            grasper: &tools,
            jaw: Some(&jaw),
            cutting: Some(&cut),
            camera_pose: None,
            buttons: &[],
        };
        let (frames, _, _) = sync_to_camera_clock(&cam, None, &tracks, &[], &SyncParams::default());
        let cutting: Vec<f64> = frames.iter().map(|f| f.state[14]).collect();
        assert_eq!(cutting, vec![0.0, 1.0, 1.0, 0.0, 0.0]);
        let j: Vec<f64> = frames.iter().map(|f| f.state[15]).collect();
        assert!((j[0] - 0.1).abs() < 1e-12 && (j[2] - 0.99).abs() < 1e-12 && j[4] == 1.0);
    }

    #[test]
    fn gaps_drop_and_segment() {
        let tools = analytic(100);
        let cam: Vec<i64> = (0..8).map(|i| i * 100 * MS).collect();
        let tracks =
            ToolTracks { cauter: &tools, grasper: &tools, jaw: None, cutting: None, camera_pose: None, buttons: &[] };
        let gaps = [(250 * MS, 450 * MS)];
        let (frames, drops, _) = sync_to_camera_clock(&cam, None, &tracks, &gaps, &SyncParams::default());
        assert_eq!(drops.in_gap, 2);
        let seg: Vec<(i64, usize)> = frames.iter().map(|f| (f.timestamp_ns / MS, f.segment)).collect();
        assert_eq!(seg, vec![(0, 0), (100, 0), (200, 0), (500, 1), (600, 1), (700, 1)]);
    }

    #[test]
    fn stats() {
        let s = topic_stats("color", "/c", &[0, 10, 20, 40]);
        assert_eq!((s.count, s.largest_gap_ns), (4, 20));
        assert!((s.rate_hz - 3.0 / 40e-9).abs() < 1e-3);
        assert!(s.jitter_ns > 0.0);
    }
}
