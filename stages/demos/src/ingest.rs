//! Recording → episodes: read the mapped topics, validate, synchronise, assemble.

use std::borrow::Cow;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use crate::bag::{Channel, MessageBytes, read_bag_messages};
use crate::episode::{Episode, EpisodeContent, Frame, actions_from_states, write_episode_content};
use crate::error::{DecodeError, DemoError, Result};
use crate::frames::{Camera, FrameJob, FrameJobs, FrameOutput, FramePayload, FrameStore};
use crate::mapping::{CuttingSource, DemoMapping, JawSource, PoseSource, TimeSource};
use crate::messages::{CameraInfo, MsgKind, Pose, RosMessage, decode, decode_image_view};
use crate::pixels::{self, DepthImage, RgbImage};
use crate::scene_tf::{RecordedTransform, SceneTfSource, apply_recorded_transform};
use crate::series::{Recording, Track};
use crate::sync::{SyncParams, SyncReport, ToolTracks, sync_to_camera_clock, topic_stats};
use crate::validate::{Finding, FindingKind, ValidationParams, validate_recording};
use crate::wire::WireFormat;

/// The `demos` stage parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemoParams {
    /// `surgforge` (default topics of the scripted expert), `dvrk` or `jigsaws`.
    pub preset: String,
    /// A full mapping; replaces the preset when given.
    pub mapping: Option<DemoMapping>,
    pub sync: SyncParams,
    pub validation: ValidationParams,
    /// Episodes (pieces after a split) with fewer frames are left out.
    pub min_frames: usize,
}

impl Default for DemoParams {
    fn default() -> Self {
        Self {
            preset: "surgforge".into(),
            mapping: None,
            sync: SyncParams::default(),
            validation: ValidationParams::default(),
            min_frames: 1,
        }
    }
}

impl DemoParams {
    /// The mapping in force: `mapping` if given, else the preset.
    pub fn resolved_mapping(&self) -> std::result::Result<DemoMapping, String> {
        match &self.mapping {
            Some(m) => Ok(m.clone()),
            None => DemoMapping::preset(&self.preset)
                .ok_or_else(|| format!("unknown preset {:?} (surgforge, dvrk, jigsaws)", self.preset)),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Color,
    Depth,
    CameraInfo,
    Cauter,
    Grasper,
    Jaw,
    Cutting,
    SceneTf,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Color => "color",
            Role::Depth => "depth",
            Role::CameraInfo => "camera_info",
            Role::Cauter => "cauter_pose",
            Role::Grasper => "grasper_pose",
            Role::Jaw => "grasper_jaw",
            Role::Cutting => "cutting",
            Role::SceneTf => "scene_tf",
        }
    }

    fn is_camera(self) -> bool {
        matches!(self, Role::Color | Role::Depth)
    }
}

fn roles_by_topic(m: &DemoMapping) -> HashMap<String, Vec<Role>> {
    let mut r: HashMap<String, Vec<Role>> = HashMap::new();
    let mut add = |t: &str, role| r.entry(t.to_string()).or_default().push(role);
    add(&m.color_topic, Role::Color);
    if let Some(t) = &m.depth_topic {
        add(t, Role::Depth);
    }
    if let Some(t) = &m.camera_info_topic {
        add(t, Role::CameraInfo);
    }
    add(&m.cauter_pose.topic, Role::Cauter);
    add(&m.grasper_pose.topic, Role::Grasper);
    if let Some(j) = &m.grasper_jaw {
        add(j.topic(), Role::Jaw);
    }
    if let Some(c) = &m.cutting {
        add(c.topic(), Role::Cutting);
    }
    if let Some(tf) = &m.scene_tf {
        for t in &tf.topics {
            add(t, Role::SceneTf);
        }
    }
    r
}

/// A recorded pose in millimetres, still in the recording's frame.
fn pose_mm(m: &DemoMapping, p: &Pose) -> Pose {
    Pose { position: p.position.map(|v| v * m.position_mm_per_unit), orientation: p.orientation }
}

/// Poses of `msg` for `src`, each with its own header stamp.
fn poses_of(msg: &RosMessage, src: &PoseSource) -> std::result::Result<Vec<(Option<i64>, Pose)>, &'static str> {
    let wanted = |child: &str| src.child_frame_id.as_deref().is_none_or(|c| c == child);
    match msg {
        RosMessage::PoseStamped(p) => Ok(vec![(Some(p.header.stamp_ns), p.pose)]),
        RosMessage::TransformStamped(t) => {
            Ok(if wanted(&t.child_frame_id) { vec![(Some(t.header.stamp_ns), t.transform)] } else { vec![] })
        }
        RosMessage::TfMessage(tf) => {
            if src.child_frame_id.is_none() {
                return Err("a TFMessage pose source needs child_frame_id");
            }
            Ok(tf
                .transforms
                .iter()
                .filter(|t| wanted(&t.child_frame_id))
                .map(|t| (Some(t.header.stamp_ns), t.transform))
                .collect())
        }
        _ => Err("a pose (PoseStamped, TransformStamped or TFMessage)"),
    }
}

struct Reader<'a> {
    path: &'a Path,
    m: &'a DemoMapping,
    roles: HashMap<String, Vec<Role>>,
    formats: HashMap<String, WireFormat>,
    present: HashMap<String, String>,
    rec: Recording<usize, usize>,
    jobs: &'a FrameJobs,
    /// Messages visited so far (file order).
    seq: u64,
    scene_tf: RecordedTransform,
    /// `parent → child` pairs seen on the scene_tf topics, for the error when ours is not.
    tf_pairs: BTreeSet<String>,
}

impl<'a> Reader<'a> {
    fn time(&self, stamp: Option<i64>, log: i64) -> i64 {
        match (self.m.time_source, stamp) {
            (TimeSource::Header, Some(s)) if s != 0 => s,
            _ => log,
        }
    }

    fn visit<'s>(&mut self, ch: &Channel, log: i64, bytes: MessageBytes<'_>, scope: &rayon::Scope<'s>) -> Result<()>
    where
        'a: 's,
    {
        let data = bytes.as_slice();
        self.seq += 1;
        self.present.entry(ch.topic.clone()).or_insert_with(|| ch.msg_type.clone());
        let Some(roles) = self.roles.get(&ch.topic).cloned() else {
            return Ok(());
        };
        if self.jobs.failed() {
            // A frame failed to decode; that (earlier) error is the one reported.
            return Err(DemoError::Container { path: self.path.to_path_buf(), reason: "stopped".into() });
        }
        let format = match self.formats.get(&ch.topic) {
            Some(f) => *f,
            None => {
                let f = ch.check_ros(self.path)?;
                self.formats.insert(ch.topic.clone(), f);
                f
            }
        };
        let derr = |source: DecodeError| DemoError::Decode {
            path: self.path.to_path_buf(),
            topic: ch.topic.clone(),
            msg_type: ch.msg_type.clone(),
            time_ns: log,
            source: Box::new(source),
        };
        let wrong = |role: Role| DemoError::WrongType {
            path: self.path.to_path_buf(),
            topic: ch.topic.clone(),
            role: role.name(),
            found: ch.msg_type.clone(),
        };
        if let Some(&role) = roles.iter().find(|r| r.is_camera()) {
            // Camera frames: read the header here (no copy of the pixels), decode elsewhere.
            let kind = MsgKind::from_type_name(&ch.msg_type)
                .ok_or_else(|| derr(DecodeError::UnsupportedType(ch.msg_type.clone())))?;
            let view = decode_image_view(kind, format, data).map_err(derr)?.ok_or_else(|| wrong(role))?;
            let t = self.time(Some(view.stamp_ns()), log);
            for &role in roles.iter().filter(|r| r.is_camera()) {
                let (camera, index) = match role {
                    Role::Color => {
                        let i = self.rec.color.samples.len();
                        self.rec.color.samples.push((t, i));
                        (Camera::Color, i)
                    }
                    _ => match self.rec.depth.as_mut() {
                        Some(d) => {
                            let i = d.samples.len();
                            d.samples.push((t, i));
                            (Camera::Depth, i)
                        }
                        None => continue,
                    },
                };
                let job = FrameJob {
                    camera,
                    index,
                    seq: self.seq,
                    kind,
                    format,
                    bytes: bytes.to_shared(),
                    depth_mm_per_unit: self.m.depth_mm_per_unit,
                    topic: ch.topic.clone(),
                    msg_type: ch.msg_type.clone(),
                    log_time_ns: log,
                };
                self.jobs.spawn(scope, job);
            }
            if roles.iter().all(|r| r.is_camera()) {
                return Ok(());
            }
        }
        let msg = decode(&ch.msg_type, format, data).map_err(derr)?;
        let t = self.time(msg.stamp_ns(), log);
        for role in roles {
            match role {
                Role::Color | Role::Depth => {}
                Role::CameraInfo => match &msg {
                    RosMessage::CameraInfo(ci) => {
                        if self.rec.camera_info.is_none() {
                            self.rec.camera_info = Some((**ci).clone());
                        }
                    }
                    _ => return Err(wrong(role)),
                },
                Role::Cauter | Role::Grasper => {
                    let src = if role == Role::Cauter { &self.m.cauter_pose } else { &self.m.grasper_pose };
                    let poses = poses_of(&msg, src).map_err(|_| wrong(role))?;
                    for (stamp, p) in poses {
                        let s = (self.time(stamp, log), pose_mm(self.m, &p));
                        if role == Role::Cauter {
                            self.rec.cauter.samples.push(s);
                        } else {
                            self.rec.grasper.samples.push(s);
                        }
                    }
                }
                Role::Jaw => {
                    let v = match (&msg, &self.m.grasper_jaw) {
                        (RosMessage::JointState(js), Some(JawSource::JointState { index, .. })) => {
                            *js.position.get(*index).ok_or_else(|| {
                                derr(DecodeError::Invalid {
                                    field: "position",
                                    reason: format!("no joint {index} (the message has {})", js.position.len()),
                                })
                            })?
                        }
                        (RosMessage::Float64(v), Some(JawSource::Float64 { .. })) => *v,
                        _ => return Err(wrong(role)),
                    };
                    if let Some(j) = self.rec.jaw.as_mut() {
                        j.samples.push((t, v));
                    }
                }
                Role::Cutting => {
                    let v = match (&msg, &self.m.cutting) {
                        (RosMessage::Bool(b), Some(CuttingSource::Bool { .. })) => *b,
                        (RosMessage::Joy(j), Some(CuttingSource::JoyButton { button, .. })) => {
                            j.buttons.get(*button).is_some_and(|b| *b != 0)
                        }
                        _ => return Err(wrong(role)),
                    };
                    if let Some(c) = self.rec.cutting.as_mut() {
                        c.samples.push((t, v));
                    }
                }
                Role::SceneTf => {
                    let transforms = match &msg {
                        RosMessage::TfMessage(tf) => tf.transforms.as_slice(),
                        RosMessage::TransformStamped(ts) => std::slice::from_ref(ts),
                        _ => return Err(wrong(role)),
                    };
                    let (Some(src), fixed) = (&self.m.scene_tf, SceneTfSource::is_static_topic(&ch.topic)) else {
                        continue;
                    };
                    for ts in transforms {
                        if self.tf_pairs.len() < 32 {
                            self.tf_pairs.insert(format!("{} → {}", ts.header.frame_id, ts.child_frame_id));
                        }
                        if !src.matches(ts) {
                            continue;
                        }
                        if fixed {
                            self.scene_tf.fixed = Some(ts.transform);
                        } else {
                            let t = self.time(Some(ts.header.stamp_ns), log);
                            self.scene_tf.dynamic.push((t, ts.transform));
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// An empty recording with the mapping's topics.
pub fn empty_recording<C, D>(source: &Path, m: &DemoMapping) -> Recording<C, D> {
    Recording {
        source: source.to_path_buf(),
        color: Track::new(&m.color_topic),
        depth: m.depth_topic.as_ref().map(Track::new),
        camera_info: None,
        cauter: Track::new(&m.cauter_pose.topic),
        grasper: Track::new(&m.grasper_pose.topic),
        jaw: m.grasper_jaw.as_ref().map(|j| Track::new(j.topic())),
        cutting: m.cutting.as_ref().map(|c| Track::new(c.topic())),
    }
}

/// Puts the tool poses (millimetres, recording frame) into the scene frame: the recorded
/// transform if the mapping names one, then `to_scene`.
fn poses_to_scene<C, D>(
    path: &Path,
    m: &DemoMapping,
    rec: &mut Recording<C, D>,
    mut tf: RecordedTransform,
    findings: &mut Vec<Finding>,
) -> Result<()> {
    if let Some(src) = &m.scene_tf {
        tf.prepare().map_err(|(t, n)| DemoError::Container {
            path: path.to_path_buf(),
            reason: format!(
                "scene_tf {} ← {}: the transform at {t} ns is not a rigid transform (rotation norm {n})",
                src.parent_frame_id, src.child_frame_id
            ),
        })?;
        for track in [&mut rec.cauter, &mut rec.grasper] {
            let (n, first) = apply_recorded_transform(track, &tf, m.position_mm_per_unit);
            if let Some(first) = first {
                findings.push(Finding {
                    kind: FindingKind::OutsideSceneTransform,
                    topic: track.topic.clone(),
                    time_ns: first,
                    count: n,
                    detail: format!(
                        "{n} samples outside the time range of the recorded transform {} ← {}; dropped",
                        src.parent_frame_id, src.child_frame_id
                    ),
                });
            }
        }
    }
    for track in [&mut rec.cauter, &mut rec.grasper] {
        for (_, p) in &mut track.samples {
            let (position, orientation) = m.to_scene.apply(&p.position, &p.orientation);
            *p = Pose { position, orientation };
        }
    }
    Ok(())
}

/// Reads the mapped topics of a bag, the camera frames decoded (or PNG-encoded) in parallel.
fn read_bag_indexed(
    path: &Path,
    m: &DemoMapping,
    output: FrameOutput,
) -> Result<(Recording<usize, usize>, FrameStore, Vec<Finding>)> {
    let jobs = FrameJobs::new(path.to_path_buf(), output);
    let mut r = Reader {
        path,
        m,
        roles: roles_by_topic(m),
        formats: HashMap::new(),
        present: HashMap::new(),
        rec: empty_recording(path, m),
        jobs: &jobs,
        seq: 0,
        scene_tf: RecordedTransform::default(),
        tf_pairs: BTreeSet::new(),
    };
    let read = rayon::scope(|s| read_bag_messages(path, &mut |ch, t, data| r.visit(ch, t, data, s)));
    let Reader { mut rec, present, scene_tf, tf_pairs, .. } = r;
    let n_depth = rec.depth.as_ref().map_or(0, |d| d.samples.len());
    // A frame that failed to decode came before whatever stopped the reader.
    if let Err(e) = read
        && !jobs.has_errors()
    {
        return Err(e);
    }
    let store = jobs.finish(rec.color.samples.len(), n_depth)?;
    let counts = [
        ("color", rec.color.samples.len()),
        ("cauter_pose", rec.cauter.samples.len()),
        ("grasper_pose", rec.grasper.samples.len()),
        ("depth", rec.depth.as_ref().map_or(1, |d| d.samples.len())),
        ("camera_info", usize::from(rec.camera_info.is_some() || m.camera_info_topic.is_none())),
        ("grasper_jaw", rec.jaw.as_ref().map_or(1, |d| d.samples.len())),
        ("cutting", rec.cutting.as_ref().map_or(1, |d| d.samples.len())),
    ];
    let mut findings = Vec::new();
    let mut present: Vec<String> = present.keys().cloned().collect();
    present.sort();
    for (role, topic, required) in m.topics() {
        let n = counts.iter().find(|(r, _)| *r == role).map_or(0, |c| c.1);
        if n > 0 {
            continue;
        }
        if required {
            return Err(DemoError::MissingTopic {
                path: path.to_path_buf(),
                topic: topic.to_string(),
                role,
                present: present.join(", "),
            });
        }
        findings.push(Finding {
            kind: FindingKind::MissingTopic,
            topic: topic.to_string(),
            time_ns: 0,
            count: 1,
            detail: format!(
                "no {role} messages; {}",
                match role {
                    "camera_info" => "no calibration written",
                    "grasper_jaw" => "jaw angle 0",
                    _ => "cutting false",
                }
            ),
        });
    }
    if let Some(src) = &m.scene_tf
        && scene_tf.is_empty()
    {
        let seen: Vec<String> = tf_pairs.into_iter().collect();
        return Err(DemoError::MissingTransform {
            path: path.to_path_buf(),
            parent: src.parent_frame_id.clone(),
            child: src.child_frame_id.clone(),
            topics: src.topics.join(", "),
            seen: if seen.is_empty() {
                format!("no transforms on those topics; topics present: {}", present.join(", "))
            } else {
                format!("pairs seen (parent → child): {}", seen.join(", "))
            },
        });
    }
    poses_to_scene(path, m, &mut rec, scene_tf, &mut findings)?;
    Ok((rec, store, findings))
}

/// Puts pixel frames back into the tracks of an indexed recording.
fn with_pixels(rec: Recording<usize, usize>, mut store: FrameStore) -> Recording {
    let color = |i: usize, s: &mut FrameStore| match s.color.get_mut(i).and_then(Option::take) {
        Some(FramePayload::Rgb(c)) => c,
        _ => RgbImage { width: 0, height: 0, data: Vec::new() },
    };
    let depth = |i: usize, s: &mut FrameStore| match s.depth.get_mut(i).and_then(Option::take) {
        Some(FramePayload::Depth(d)) => d,
        _ => DepthImage { width: 0, height: 0, data: Vec::new() },
    };
    Recording {
        source: rec.source,
        color: Track {
            topic: rec.color.topic,
            samples: rec.color.samples.into_iter().map(|(t, i)| (t, color(i, &mut store))).collect(),
        },
        depth: rec.depth.map(|d| Track {
            topic: d.topic,
            samples: d.samples.into_iter().map(|(t, i)| (t, depth(i, &mut store))).collect(),
        }),
        camera_info: rec.camera_info,
        cauter: rec.cauter,
        grasper: rec.grasper,
        jaw: rec.jaw,
        cutting: rec.cutting,
    }
}

/// Reads the mapped topics of a bag (MCAP file, rosbag2 directory, ROS 1 bag). Missing required
/// topics are an error; missing optional ones (camera info, jaw, cutting) become findings.
/// Camera frames are decoded in parallel with the reading.
pub fn read_bag_recording(path: &Path, m: &DemoMapping) -> Result<(Recording, Vec<Finding>)> {
    let (rec, store, findings) = read_bag_indexed(path, m, FrameOutput::Pixels)?;
    Ok((with_pixels(rec, store), findings))
}

/// The name of a recording: the file stem, or the directory name.
pub fn recording_id(path: &Path) -> String {
    let name = if path.is_dir() { path.file_name() } else { path.file_stem() };
    name.map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "episode".into())
}

/// One episode before its frames are fetched: per frame the time and the indices of its colour
/// and depth frames in their tracks.
struct EpisodePlan {
    id: String,
    frames: Vec<(i64, usize, Option<usize>)>,
    states: Vec<[f32; 16]>,
    camera_info: Option<CameraInfo>,
    report: SyncReport,
}

/// Validates and synchronises `rec` into episode plans (more than one after a split at a gap).
fn plan_episodes(
    mut rec: Recording<usize, usize>,
    mut findings: Vec<Finding>,
    id: &str,
    params: &DemoParams,
) -> Result<Vec<EpisodePlan>> {
    let path = rec.source.clone();
    let v = validate_recording(&mut rec, &params.validation)
        .map_err(|f| DemoError::Rejected { path: path.clone(), finding: f.to_string() })?;
    findings.extend(v.findings);
    let color_times = rec.color.times();
    let depth_times = rec.depth.as_ref().map(|d| d.times());
    let tools = ToolTracks {
        cauter: &rec.cauter.samples,
        grasper: &rec.grasper.samples,
        jaw: rec.jaw.as_ref().map(|j| j.samples.as_slice()),
        cutting: rec.cutting.as_ref().map(|c| c.samples.as_slice()),
    };
    let (synced, drops, max_off) =
        sync_to_camera_clock(&color_times, depth_times.as_deref(), &tools, &v.gaps, &params.sync);
    let mut topics = vec![
        topic_stats("color", &rec.color.topic, &color_times),
        topic_stats("cauter_pose", &rec.cauter.topic, &rec.cauter.times()),
        topic_stats("grasper_pose", &rec.grasper.topic, &rec.grasper.times()),
    ];
    if let (Some(d), Some(t)) = (&rec.depth, &depth_times) {
        topics.push(topic_stats("depth", &d.topic, t));
    }
    if let Some(j) = &rec.jaw {
        topics.push(topic_stats("grasper_jaw", &j.topic, &j.times()));
    }
    if let Some(c) = &rec.cutting {
        topics.push(topic_stats("cutting", &c.topic, &c.times()));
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
    let mut color_used = vec![false; rec.color.samples.len()];
    let mut plans = Vec::new();
    for seg in 0..n_segments {
        let mut frames = Vec::new();
        let mut states = Vec::new();
        for f in synced.iter().filter(|f| f.segment == seg) {
            let c = rec.color.samples[f.color_index].1;
            if std::mem::replace(&mut color_used[c], true) {
                continue;
            }
            let depth = match (&rec.depth, f.depth_index) {
                (Some(d), Some(k)) => Some(d.samples[k].1),
                _ => None,
            };
            frames.push((f.timestamp_ns, c, depth));
            states.push(f.state.map(|v| v as f32));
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
        plans.push(EpisodePlan { id: String::new(), frames, states, camera_info: rec.camera_info.clone(), report });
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
fn episodes_with_pixels(plans: Vec<EpisodePlan>, mut store: FrameStore) -> Vec<Episode> {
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
                    let color = match store.color[c].take() {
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
            }
        })
        .collect()
}

/// Validates and synchronises `rec` into episodes (more than one after a split at a gap).
pub fn episodes_from_recording(
    rec: Recording,
    findings: Vec<Finding>,
    id: &str,
    params: &DemoParams,
) -> Result<Vec<Episode>> {
    let (rec, colors, depths) = rec.into_indexed();
    let plans = plan_episodes(rec, findings, id, params)?;
    Ok(episodes_with_pixels(plans, FrameStore::from_pixels(colors, depths)))
}

/// Reads any kind of recording into an indexed recording and its frames.
fn read_any(
    path: &Path,
    params: &DemoParams,
    output: FrameOutput,
) -> Result<(Recording<usize, usize>, FrameStore, Vec<Finding>)> {
    let m = params.resolved_mapping().map_err(|reason| DemoError::Container { path: path.to_path_buf(), reason })?;
    let pixels = |rec: Recording| {
        let (rec, colors, depths) = rec.into_indexed();
        (rec, FrameStore::from_pixels(colors, depths), Vec::new())
    };
    Ok(if params.mapping.is_none() && params.preset == "jigsaws" {
        pixels(crate::jigsaws::read_jigsaws_trial(path, &m)?)
    } else if path.is_dir() && path.join(crate::folder::TOOLS_CSV).exists() {
        pixels(crate::folder::read_recording_folder(path, &m)?)
    } else {
        read_bag_indexed(path, &m, output)?
    })
}

/// Ingests one recording: a bag (`.mcap`, rosbag2 directory, ROS 1 `.bag`), a recording folder
/// (with `tools.csv`) or a JIGSAWS trial folder (preset `jigsaws`).
pub fn ingest_path(path: &Path, params: &DemoParams) -> Result<Vec<Episode>> {
    let (rec, store, findings) = read_any(path, params, FrameOutput::Pixels)?;
    let plans = plan_episodes(rec, findings, &recording_id(path), params)?;
    Ok(episodes_with_pixels(plans, store))
}

/// What [`ingest_to_dir`] wrote for one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenEpisode {
    pub id: String,
    /// `out_dir/<id>/`.
    pub dir: PathBuf,
    /// Camera clock, one per frame.
    pub timestamps_ns: Vec<i64>,
    pub states: Vec<[f32; 16]>,
    pub report: SyncReport,
}

/// Ingests one recording straight into episode directories (`out_dir/<id>/`, as
/// [`crate::write_episode_dir`] writes them, byte for byte): the PNG encoding of a bag's frames runs
/// while the bag is being read, and no episode's pixels are held in memory at once. Episode ids
/// start with [`recording_id`]; see [`ingest_to_dir_as`].
pub fn ingest_to_dir(path: &Path, params: &DemoParams, out_dir: &Path) -> Result<Vec<WrittenEpisode>> {
    ingest_to_dir_as(path, params, out_dir, &recording_id(path))
}

/// [`ingest_to_dir`] with the recording's id given (the pipeline prefixes the patient: episode ids
/// are `id`, or `id_NN` after a split at a gap). All or nothing: when any episode of the recording
/// fails, the episodes of it already written are removed again before the error is returned.
pub fn ingest_to_dir_as(path: &Path, params: &DemoParams, out_dir: &Path, id: &str) -> Result<Vec<WrittenEpisode>> {
    let mut written = Vec::new();
    let result = write_recording_episodes(path, params, out_dir, id, &mut written);
    if result.is_err() {
        for w in &written {
            let _ = std::fs::remove_dir_all(&w.dir);
        }
    }
    result.map(|()| written)
}

fn write_recording_episodes(
    path: &Path,
    params: &DemoParams,
    out_dir: &Path,
    id: &str,
    written: &mut Vec<WrittenEpisode>,
) -> Result<()> {
    let (rec, store, findings) = read_any(path, params, FrameOutput::Png)?;
    let plans = plan_episodes(rec, findings, id, params)?;
    fn png(p: Option<&FramePayload>) -> Option<std::result::Result<Cow<'_, [u8]>, image::ImageError>> {
        Some(match p? {
            FramePayload::Png(bytes) => Ok(Cow::Borrowed(bytes.as_slice())),
            FramePayload::Rgb(img) => pixels::encode_png_rgb(img).map(Cow::Owned),
            FramePayload::Depth(img) => pixels::encode_png_depth(img).map(Cow::Owned),
        })
    }
    for p in plans {
        let actions = actions_from_states(&p.states);
        let timestamps: Vec<i64> = p.frames.iter().map(|f| f.0).collect();
        let content = EpisodeContent {
            id: &p.id,
            timestamps_ns: &timestamps,
            states: &p.states,
            actions: &actions,
            camera_info: p.camera_info.as_ref(),
            report: &p.report,
            has_depth: p.frames.iter().any(|f| f.2.is_some()),
        };
        let frames = &p.frames;
        let store = &store;
        let color = |i: usize| png(store.color.get(frames[i].1).and_then(Option::as_ref));
        let depth = |i: usize| png(frames[i].2.and_then(|d| store.depth.get(d)).and_then(Option::as_ref));
        let dir = write_episode_content(&content, &color, &depth, out_dir)?;
        written.push(WrittenEpisode { id: p.id, dir, timestamps_ns: timestamps, states: p.states, report: p.report });
    }
    Ok(())
}
