//! Recording → episodes: read the mapped topics, validate, synchronise, assemble.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::bag::{Channel, read_bag};
use crate::episode::{Episode, Frame, actions_from_states};
use crate::error::{DecodeError, DemoError, Result};
use crate::mapping::{CuttingSource, DemoMapping, JawSource, PoseSource, TimeSource};
use crate::messages::{Pose, RosMessage, decode};
use crate::pixels;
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
        }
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
    r
}

fn scene_pose(m: &DemoMapping, p: &Pose) -> Pose {
    let pos = p.position.map(|v| v * m.position_mm_per_unit);
    let (position, orientation) = m.to_scene.apply(&pos, &p.orientation);
    Pose { position, orientation }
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
    rec: Recording,
}

impl Reader<'_> {
    fn time(&self, stamp: Option<i64>, log: i64) -> i64 {
        match (self.m.time_source, stamp) {
            (TimeSource::Header, Some(s)) if s != 0 => s,
            _ => log,
        }
    }

    fn visit(&mut self, ch: &Channel, log: i64, data: &[u8]) -> Result<()> {
        self.present.entry(ch.topic.clone()).or_insert_with(|| ch.msg_type.clone());
        let Some(roles) = self.roles.get(&ch.topic).cloned() else {
            return Ok(());
        };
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
        let msg = decode(&ch.msg_type, format, data).map_err(derr)?;
        let wrong = |role: Role| DemoError::WrongType {
            path: self.path.to_path_buf(),
            topic: ch.topic.clone(),
            role: role.name(),
            found: ch.msg_type.clone(),
        };
        let t = self.time(msg.stamp_ns(), log);
        for role in roles {
            match role {
                Role::Color => {
                    let img = match &msg {
                        RosMessage::Image(i) => pixels::image_to_rgb(i),
                        RosMessage::CompressedImage(c) => pixels::compressed_to_rgb(c),
                        _ => return Err(wrong(role)),
                    }
                    .map_err(derr)?;
                    self.rec.color.samples.push((t, img));
                }
                Role::Depth => {
                    let k = self.m.depth_mm_per_unit;
                    let img = match &msg {
                        RosMessage::Image(i) => pixels::image_to_depth_mm(i, k),
                        RosMessage::CompressedImage(c) => pixels::compressed_to_depth_mm(c, k),
                        _ => return Err(wrong(role)),
                    }
                    .map_err(derr)?;
                    if let Some(d) = self.rec.depth.as_mut() {
                        d.samples.push((t, img));
                    }
                }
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
                        let s = (self.time(stamp, log), scene_pose(self.m, &p));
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
            }
        }
        Ok(())
    }
}

/// An empty recording with the mapping's topics.
pub fn empty_recording(source: &Path, m: &DemoMapping) -> Recording {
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

/// Reads the mapped topics of a bag (MCAP file, rosbag2 directory, ROS 1 bag). Missing required
/// topics are an error; missing optional ones (camera info, jaw, cutting) become findings.
pub fn read_bag_recording(path: &Path, m: &DemoMapping) -> Result<(Recording, Vec<Finding>)> {
    let mut r = Reader {
        path,
        m,
        roles: roles_by_topic(m),
        formats: HashMap::new(),
        present: HashMap::new(),
        rec: empty_recording(path, m),
    };
    read_bag(path, &mut |ch, t, data| r.visit(ch, t, data))?;
    let rec = r.rec;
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
    let mut present: Vec<String> = r.present.keys().cloned().collect();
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
    Ok((rec, findings))
}

/// The name of a recording: the file stem, or the directory name.
pub fn recording_id(path: &Path) -> String {
    let name = if path.is_dir() { path.file_name() } else { path.file_stem() };
    name.map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "episode".into())
}

/// Validates and synchronises `rec` into episodes (more than one after a split at a gap).
pub fn episodes_from_recording(
    mut rec: Recording,
    mut findings: Vec<Finding>,
    id: &str,
    params: &DemoParams,
) -> Result<Vec<Episode>> {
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
    let mut colors: Vec<Option<_>> = rec.color.samples.into_iter().map(|(_, c)| Some(c)).collect();
    let depths = rec.depth.map(|d| d.samples);
    let mut episodes = Vec::new();
    for seg in 0..n_segments {
        let mut frames = Vec::new();
        let mut states = Vec::new();
        for f in synced.iter().filter(|f| f.segment == seg) {
            let Some(color) = colors[f.color_index].take() else {
                continue;
            };
            let depth = match (&depths, f.depth_index) {
                (Some(d), Some(k)) => Some(d[k].1.clone()),
                _ => None,
            };
            frames.push(Frame { timestamp_ns: f.timestamp_ns, color, depth });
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
        episodes.push(Episode {
            id: if n_segments == 1 { id.to_string() } else { format!("{id}-{}", seg + 1) },
            actions: actions_from_states(&states),
            states,
            frames,
            camera_info: rec.camera_info.clone(),
            report,
        });
    }
    Ok(episodes)
}

/// Ingests one recording: a bag (`.mcap`, rosbag2 directory, ROS 1 `.bag`), a recording folder
/// (with `tools.csv`) or a JIGSAWS trial folder (preset `jigsaws`).
pub fn ingest_path(path: &Path, params: &DemoParams) -> Result<Vec<Episode>> {
    let m = params.resolved_mapping().map_err(|reason| DemoError::Container { path: path.to_path_buf(), reason })?;
    let id = recording_id(path);
    let (rec, findings) = if params.mapping.is_none() && params.preset == "jigsaws" {
        (crate::jigsaws::read_jigsaws_trial(path, &m)?, Vec::new())
    } else if path.is_dir() && path.join(crate::folder::TOOLS_CSV).exists() {
        (crate::folder::read_recording_folder(path, &m)?, Vec::new())
    } else {
        read_bag_recording(path, &m)?
    };
    episodes_from_recording(rec, findings, &id, params)
}

/// For callers that hold several recordings: each one's result, in order; one failing does not
/// stop the others.
pub fn ingest_all(paths: &[PathBuf], params: &DemoParams) -> Vec<(PathBuf, Result<Vec<Episode>>)> {
    paths.iter().map(|p| (p.clone(), ingest_path(p, params))).collect()
}
