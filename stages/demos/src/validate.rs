//! Validation of a [`Recording`] before synchronisation. Every finding names its topic and the
//! time of its first occurrence; policies say whether to repair (reorder, renormalise, drop,
//! split) or to reject the episode.

use crate::geometry::quat_norm;
use crate::messages::Pose;
use crate::series::{Recording, Track};

/// What to do about timestamps that go backwards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BackwardsPolicy {
    /// Sort the samples by time (stable) and keep going.
    #[default]
    Reorder,
    Reject,
}

/// What to do about a bad sample (NaN/Inf, or a quaternion outside the tolerance).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SamplePolicy {
    /// Drop the sample; interpolation bridges it.
    Drop,
    /// Reject the episode.
    Reject,
}

/// What to do about a gap longer than `max_gap_ms` in the camera or a tool pose stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum GapPolicy {
    /// Split the episode: frames inside the gap are dropped, each side becomes an episode.
    #[default]
    Split,
    Reject,
}

/// Validation parameters (part of the stage parameters).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ValidationParams {
    pub backwards: BackwardsPolicy,
    /// Largest accepted | |q| − 1 |; within it quaternions are renormalised.
    pub quaternion_tolerance: f64,
    /// Quaternions outside the tolerance: `reject` (default) or `drop`.
    pub bad_quaternion: SamplePolicy,
    /// NaN or Inf in a pose or the jaw angle: `drop` (default) or `reject`.
    pub non_finite: SamplePolicy,
    /// Milliseconds; a longer interval between samples of colour, depth or a tool pose is a gap.
    pub max_gap_ms: f64,
    pub on_gap: GapPolicy,
}

impl Default for ValidationParams {
    fn default() -> Self {
        Self {
            backwards: BackwardsPolicy::Reorder,
            quaternion_tolerance: 0.01,
            bad_quaternion: SamplePolicy::Reject,
            non_finite: SamplePolicy::Drop,
            max_gap_ms: 250.0,
            on_gap: GapPolicy::Split,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FindingKind {
    Backwards,
    QuaternionRenormalised,
    QuaternionOffUnit,
    NonFinite,
    Gap,
    MissingTopic,
    /// Tool samples outside the time range of the recorded scene transform (dropped).
    OutsideSceneTransform,
}

/// One kind of problem on one topic: where it first happened and how often.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Finding {
    pub kind: FindingKind,
    pub topic: String,
    /// First occurrence, ns.
    pub time_ns: i64,
    pub count: usize,
    /// What was found and what was done.
    pub detail: String,
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?} on {} at {} ns ({}×): {}", self.kind, self.topic, self.time_ns, self.count, self.detail)
    }
}

/// The result of [`validate_recording`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Validated {
    pub findings: Vec<Finding>,
    /// Open intervals `(last sample before, first sample after)` with no data, sorted.
    pub gaps: Vec<(i64, i64)>,
}

struct Collector {
    findings: Vec<Finding>,
}

impl Collector {
    fn add(&mut self, kind: FindingKind, topic: &str, t: i64, detail: String) -> &Finding {
        let i = match self.findings.iter().position(|f| f.kind == kind && f.topic == topic) {
            Some(i) => {
                let f = &mut self.findings[i];
                f.count += 1;
                f.time_ns = f.time_ns.min(t);
                i
            }
            None => {
                self.findings.push(Finding { kind, topic: topic.to_string(), time_ns: t, count: 1, detail });
                self.findings.len() - 1
            }
        };
        &self.findings[i]
    }
}

fn check_order<T>(track: &mut Track<T>, p: &ValidationParams, c: &mut Collector) -> Result<(), Finding> {
    let backs: Vec<i64> = track.samples.windows(2).filter(|w| w[1].0 < w[0].0).map(|w| w[1].0).collect();
    let Some(&first) = backs.first() else {
        return Ok(());
    };
    let action = match p.backwards {
        BackwardsPolicy::Reorder => "reordered by time",
        BackwardsPolicy::Reject => "episode rejected",
    };
    let f = Finding {
        kind: FindingKind::Backwards,
        topic: track.topic.clone(),
        time_ns: first,
        count: backs.len(),
        detail: format!("{} timestamps go backwards; {action}", backs.len()),
    };
    if p.backwards == BackwardsPolicy::Reject {
        return Err(f);
    }
    c.findings.push(f);
    track.samples.sort_by_key(|(t, _)| *t);
    Ok(())
}

fn reject_or_drop(policy: SamplePolicy, f: &Finding) -> Result<bool, Finding> {
    match policy {
        SamplePolicy::Drop => Ok(false),
        SamplePolicy::Reject => Err(f.clone()),
    }
}

fn check_poses(track: &mut Track<Pose>, p: &ValidationParams, c: &mut Collector) -> Result<(), Finding> {
    let mut kept = Vec::with_capacity(track.samples.len());
    for (t, mut pose) in std::mem::take(&mut track.samples) {
        let finite = pose.position.iter().chain(&pose.orientation).all(|v| v.is_finite());
        if !finite {
            let policy = p.non_finite;
            let f = c.add(FindingKind::NonFinite, &track.topic, t, format!("NaN or Inf in a pose; {}", action(policy)));
            if !reject_or_drop(policy, f)? {
                continue;
            }
        }
        let n = quat_norm(&pose.orientation);
        if (n - 1.0).abs() > p.quaternion_tolerance {
            let policy = p.bad_quaternion;
            let f = c.add(
                FindingKind::QuaternionOffUnit,
                &track.topic,
                t,
                format!("quaternion norm {n} outside 1 ± {}; {}", p.quaternion_tolerance, action(policy)),
            );
            if !reject_or_drop(policy, f)? {
                continue;
            }
        } else if (n - 1.0).abs() > 1e-9 {
            c.add(FindingKind::QuaternionRenormalised, &track.topic, t, format!("quaternion norm {n} renormalised"));
        }
        pose.orientation = pose.orientation.map(|v| v / n);
        kept.push((t, pose));
    }
    track.samples = kept;
    Ok(())
}

fn action(p: SamplePolicy) -> &'static str {
    match p {
        SamplePolicy::Drop => "sample dropped",
        SamplePolicy::Reject => "episode rejected",
    }
}

fn find_gaps<T>(
    track: &Track<T>,
    p: &ValidationParams,
    c: &mut Collector,
    gaps: &mut Vec<(i64, i64)>,
) -> Result<(), Finding> {
    let max = (p.max_gap_ms * 1e6) as i64;
    for w in track.samples.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        if b - a > max {
            let detail = format!(
                "{:.1} ms without samples (limit {} ms); {}",
                (b - a) as f64 / 1e6,
                p.max_gap_ms,
                match p.on_gap {
                    GapPolicy::Split => "episode split",
                    GapPolicy::Reject => "episode rejected",
                }
            );
            let f = c.add(FindingKind::Gap, &track.topic, a, detail);
            if p.on_gap == GapPolicy::Reject {
                return Err(f.clone());
            }
            gaps.push((a, b));
        }
    }
    Ok(())
}

/// Checks and repairs `rec` in place. `Err` is the finding that rejected the episode.
pub fn validate_recording<C, D>(rec: &mut Recording<C, D>, p: &ValidationParams) -> Result<Validated, Finding> {
    let mut c = Collector { findings: Vec::new() };
    let mut gaps = Vec::new();
    check_order(&mut rec.color, p, &mut c)?;
    if let Some(d) = rec.depth.as_mut() {
        check_order(d, p, &mut c)?;
    }
    for t in [&mut rec.cauter, &mut rec.grasper].into_iter().chain(rec.camera_pose.as_mut()) {
        check_order(t, p, &mut c)?;
        check_poses(t, p, &mut c)?;
    }
    if let Some(j) = rec.jaw.as_mut() {
        check_order(j, p, &mut c)?;
        let topic = j.topic.clone();
        let mut kept = Vec::with_capacity(j.samples.len());
        for (t, v) in std::mem::take(&mut j.samples) {
            if v.is_finite() {
                kept.push((t, v));
                continue;
            }
            let f = c.add(FindingKind::NonFinite, &topic, t, format!("NaN or Inf jaw angle; {}", action(p.non_finite)));
            reject_or_drop(p.non_finite, f)?;
        }
        j.samples = kept;
    }
    for b in rec.cutting.as_mut().into_iter().chain(rec.buttons.iter_mut().map(|(_, b)| b)) {
        check_order(b, p, &mut c)?;
    }
    find_gaps(&rec.color, p, &mut c, &mut gaps)?;
    if let Some(d) = rec.depth.as_ref() {
        find_gaps(d, p, &mut c, &mut gaps)?;
    }
    find_gaps(&rec.cauter, p, &mut c, &mut gaps)?;
    find_gaps(&rec.grasper, p, &mut c, &mut gaps)?;
    if let Some(cam) = rec.camera_pose.as_ref() {
        find_gaps(cam, p, &mut c, &mut gaps)?;
    }
    gaps.sort_unstable();
    Ok(Validated { findings: c.findings, gaps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pixels::RgbImage;

    fn pose(q: [f64; 4]) -> Pose {
        Pose { position: [0.0; 3], orientation: q }
    }

    fn rec() -> Recording {
        let img = RgbImage { width: 1, height: 1, data: vec![0; 3] };
        let id = [0.0, 0.0, 0.0, 1.0];
        let mut cauter = Track::new("/c");
        let mut grasper = Track::new("/g");
        for i in 0..10 {
            cauter.samples.push((i * 10_000_000, pose(id)));
            grasper.samples.push((i * 10_000_000, pose(id)));
        }
        Recording {
            source: "x".into(),
            color: Track { topic: "/img".into(), samples: (0..3).map(|i| (i * 30_000_000, img.clone())).collect() },
            depth: None,
            camera_info: None,
            cauter,
            grasper,
            jaw: None,
            cutting: None,
            camera_pose: None,
            buttons: Vec::new(),
            kinematic_only: false,
        }
    }

    #[test]
    fn clean_recording_has_no_findings() {
        let mut r = rec();
        let v = validate_recording(&mut r, &ValidationParams::default()).unwrap();
        assert!(v.findings.is_empty() && v.gaps.is_empty());
    }

    #[test]
    fn backwards_is_reordered_or_rejected() {
        let mut r = rec();
        r.cauter.samples.swap(3, 4);
        let v = validate_recording(&mut r.clone(), &ValidationParams::default()).unwrap();
        assert_eq!(v.findings[0].kind, FindingKind::Backwards);
        assert_eq!(v.findings[0].topic, "/c");
        assert_eq!(v.findings[0].time_ns, 30_000_000);
        let mut fixed = r.clone();
        validate_recording(&mut fixed, &ValidationParams::default()).unwrap();
        assert!(fixed.cauter.samples.windows(2).all(|w| w[0].0 <= w[1].0));
        let p = ValidationParams { backwards: BackwardsPolicy::Reject, ..Default::default() };
        let e = validate_recording(&mut r, &p).unwrap_err();
        assert_eq!((e.kind, e.topic.as_str()), (FindingKind::Backwards, "/c"));
    }

    #[test]
    fn quaternions_are_renormalised_within_tolerance_else_rejected() {
        let mut r = rec();
        r.grasper.samples[2].1 = pose([0.0, 0.0, 0.0, 1.005]);
        let v = validate_recording(&mut r, &ValidationParams::default()).unwrap();
        assert_eq!(v.findings[0].kind, FindingKind::QuaternionRenormalised);
        assert_eq!(r.grasper.samples[2].1.orientation, [0.0, 0.0, 0.0, 1.0]);

        let mut r = rec();
        r.grasper.samples[5].1 = pose([0.0, 0.0, 0.0, 0.5]);
        let e = validate_recording(&mut r.clone(), &ValidationParams::default()).unwrap_err();
        assert_eq!((e.kind, e.time_ns), (FindingKind::QuaternionOffUnit, 50_000_000));
        let p = ValidationParams { bad_quaternion: SamplePolicy::Drop, ..Default::default() };
        validate_recording(&mut r, &p).unwrap();
        assert_eq!(r.grasper.samples.len(), 9);
    }

    #[test]
    fn non_finite_samples_are_dropped() {
        let mut r = rec();
        r.cauter.samples[1].1.position[0] = f64::NAN;
        r.cauter.samples[2].1.orientation[3] = f64::INFINITY;
        let v = validate_recording(&mut r, &ValidationParams::default()).unwrap();
        assert_eq!(v.findings.len(), 1);
        assert_eq!((v.findings[0].kind, v.findings[0].count), (FindingKind::NonFinite, 2));
        assert_eq!(r.cauter.samples.len(), 8);
    }

    #[test]
    fn gaps_split_or_reject() {
        let mut r = rec();
        r.cauter.samples.retain(|(t, _)| *t < 20_000_000 || *t > 60_000_000);
        let p = ValidationParams { max_gap_ms: 35.0, ..Default::default() };
        let v = validate_recording(&mut r.clone(), &p).unwrap();
        assert_eq!(v.gaps, vec![(10_000_000, 70_000_000)]);
        assert_eq!(v.findings[0].kind, FindingKind::Gap);
        let p = ValidationParams { on_gap: GapPolicy::Reject, ..p };
        assert_eq!(validate_recording(&mut r, &p).unwrap_err().kind, FindingKind::Gap);
    }
}
