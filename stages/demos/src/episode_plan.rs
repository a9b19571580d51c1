//! A recording → episode plans: validated, split at gaps, tools synchronised onto the camera clock;
//! the frames are fetched only when an episode is written (or assembled in memory).

use crate::episode::{ButtonTrack, Episode, Frame, Pose, actions_from_states};
use crate::error::{DemoError, Result};
use crate::frames::{FramePayload, FrameStore};
use crate::params::DemoParams;
use crate::pixels::RgbImage;
use crate::series::Recording;
use crate::sync::{SyncReport, ToolTracks, sync_to_camera_clock, topic_stats};
use crate::validate::{Finding, validate_recording};
use surgforge_contract::{CameraIntrinsics, ToolState};

/// One episode before its frames are fetched: per frame the time and the indices of its colour
/// and depth frames in their tracks (in a kinematic-only episode, the colour index is the
/// frame's index on its clock and there are no pixels to fetch).
pub(crate) struct EpisodePlan {
    pub id: String,
    pub frames: Vec<(i64, usize, Option<usize>)>,
    pub states: Vec<ToolState>,
    pub camera_info: Option<CameraIntrinsics>,
    pub report: SyncReport,
    pub camera_poses: Option<Vec<Pose>>,
    pub buttons: Vec<ButtonTrack>,
    /// Some(topic): kinematic-only, frames on this topic's clock.
    pub frame_clock: Option<String>,
}

/// Validates and synchronises `rec` into episode plans (more than one after a split at a gap).
pub(crate) fn plan_episodes(
    mut rec: Recording<usize, usize>,
    mut findings: Vec<Finding>,
    id: &str,
    params: &DemoParams,
) -> Result<Vec<EpisodePlan>> {
    let path = rec.source.clone();
    let v = validate_recording(&mut rec, &params.validation)
        .map_err(|f| DemoError::Rejected { path: path.clone(), finding: f.to_string() })?;
    findings.extend(v.findings);
    // A kinematic-only recording's frames: the camera pose's sample times if mapped (the camera
    // is what a frame stands for), else the cauter's; each distinct time once.
    let frame_clock = rec.kinematic_only.then(|| rec.camera_pose.as_ref().unwrap_or(&rec.cauter).topic.clone());
    let color_times = if rec.kinematic_only {
        let mut t = rec.camera_pose.as_ref().unwrap_or(&rec.cauter).times();
        t.dedup();
        t
    } else {
        rec.color.times()
    };
    let depth_times = rec.depth.as_ref().map(|d| d.times());
    let buttons: Vec<&[(i64, bool)]> = rec.buttons.iter().map(|(_, b)| b.samples.as_slice()).collect();
    let tools = ToolTracks {
        cauter: &rec.cauter.samples,
        grasper: &rec.grasper.samples,
        jaw: rec.jaw.as_ref().map(|j| j.samples.as_slice()),
        cutting: rec.cutting.as_ref().map(|c| c.samples.as_slice()),
        camera_pose: rec.camera_pose.as_ref().map(|c| c.samples.as_slice()),
        buttons: &buttons,
    };
    let (synced, drops, max_off) =
        sync_to_camera_clock(&color_times, depth_times.as_deref(), &tools, &v.gaps, &params.sync);
    let mut topics = vec![if rec.kinematic_only {
        topic_stats("frame_clock", frame_clock.as_deref().unwrap_or_default(), &color_times)
    } else {
        topic_stats("color", &rec.color.topic, &color_times)
    }];
    topics.extend([
        topic_stats("cauter_pose", &rec.cauter.topic, &rec.cauter.times()),
        topic_stats("grasper_pose", &rec.grasper.topic, &rec.grasper.times()),
    ]);
    if let (Some(d), Some(t)) = (&rec.depth, &depth_times) {
        topics.push(topic_stats("depth", &d.topic, t));
    }
    if let Some(j) = &rec.jaw {
        topics.push(topic_stats("grasper_jaw", &j.topic, &j.times()));
    }
    if let Some(c) = &rec.cutting {
        topics.push(topic_stats("cutting", &c.topic, &c.times()));
    }
    if let Some(c) = &rec.camera_pose {
        topics.push(topic_stats("camera_pose", &c.topic, &c.times()));
    }
    for (name, b) in &rec.buttons {
        topics.push(topic_stats(&format!("button:{name}"), &b.topic, &b.times()));
    }
    if synced.is_empty() {
        return Err(DemoError::Empty {
            path,
            reason: format!(
                "{} camera frames: {} without depth within {} ms, {} outside the tools' time range, {} in gaps",
                color_times.len(),
                drops.no_depth,
                params.sync.depth_tolerance_ms,
                drops.outside_tools,
                drops.in_gap
            ),
        });
    }
    let n_segments = synced.last().map_or(0, |f| f.segment) + 1;
    let mut color_used = vec![false; if rec.kinematic_only { color_times.len() } else { rec.color.samples.len() }];
    let mut plans = Vec::new();
    for seg in 0..n_segments {
        let mut frames = Vec::new();
        let mut states = Vec::new();
        let mut camera_poses = rec.camera_pose.as_ref().map(|_| Vec::new());
        let mut buttons: Vec<ButtonTrack> =
            rec.buttons.iter().map(|(name, _)| ButtonTrack { name: name.clone(), pressed: Vec::new() }).collect();
        for f in synced.iter().filter(|f| f.segment == seg) {
            let c = if rec.kinematic_only { f.color_index } else { rec.color.samples[f.color_index].1 };
            if std::mem::replace(&mut color_used[c], true) {
                continue;
            }
            let depth = match (&rec.depth, f.depth_index) {
                (Some(d), Some(k)) => Some(d.samples[k].1),
                _ => None,
            };
            frames.push((f.timestamp_ns, c, depth));
            states.push(ToolState(f.state.map(|v| v as f32)));
            if let (Some(v), Some(p)) = (camera_poses.as_mut(), f.camera_pose) {
                v.push(p);
            }
            for (b, &v) in buttons.iter_mut().zip(&f.buttons) {
                b.pressed.push(v);
            }
        }
        if frames.is_empty() || frames.len() < params.min_frames {
            continue;
        }
        let report = SyncReport {
            source: path.display().to_string(),
            topics: topics.clone(),
            camera_frames: color_times.len(),
            frames_kept: frames.len(),
            drops,
            max_depth_offset_ns: max_off,
            findings: findings.clone(),
        };
        plans.push(EpisodePlan {
            id: String::new(),
            frames,
            states,
            camera_info: rec.camera_info.clone(),
            report,
            camera_poses,
            buttons,
            frame_clock: frame_clock.clone(),
        });
    }
    // Numbered among the episodes kept (a gap seen on several streams leaves empty segments).
    let n = plans.len();
    for (k, p) in plans.iter_mut().enumerate() {
        p.id = if n == 1 { id.to_string() } else { format!("{id}-{}", k + 1) };
    }
    Ok(plans)
}

/// The episodes of `plans` with their pixels moved (depth frames shared by several colour frames
/// copied) out of `store`.
pub(crate) fn episodes_with_pixels(plans: Vec<EpisodePlan>, mut store: FrameStore) -> Vec<Episode> {
    let mut depth_uses = vec![0usize; store.depth.len()];
    for p in &plans {
        for &(_, _, d) in &p.frames {
            if let Some(d) = d {
                depth_uses[d] += 1;
            }
        }
    }
    plans
        .into_iter()
        .map(|p| {
            let frames = p
                .frames
                .iter()
                .map(|&(timestamp_ns, c, d)| {
                    let color = match store.color.get_mut(c).and_then(Option::take) {
                        Some(FramePayload::Rgb(img)) => img,
                        _ => RgbImage { width: 0, height: 0, data: Vec::new() },
                    };
                    let depth = d.and_then(|d| {
                        depth_uses[d] -= 1;
                        let slot = &mut store.depth[d];
                        let payload = if depth_uses[d] == 0 { slot.take() } else { slot.clone() };
                        match payload {
                            Some(FramePayload::Depth(img)) => Some(img),
                            _ => None,
                        }
                    });
                    Frame { timestamp_ns, color, depth }
                })
                .collect();
            Episode {
                id: p.id,
                actions: actions_from_states(&p.states),
                states: p.states,
                frames,
                camera_info: p.camera_info,
                report: p.report,
                camera_poses: p.camera_poses,
                buttons: p.buttons,
                frame_clock: p.frame_clock,
            }
        })
        .collect()
}
