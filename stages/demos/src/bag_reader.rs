//! A bag's mapped topics → a [`Recording`] on the recording's clocks: camera frames decoded (or
//! PNG-encoded) in parallel while the bag is read, the other topics decoded by role, tool poses put
//! into the scene frame (a recorded transform, then the mapping's `to_scene`).

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use crate::bag::{Channel, MessageBytes, read_bag_messages};
use crate::error::{DecodeError, DemoError, Result};
use crate::frames::{Camera, FrameJob, FrameJobs, FrameOutput, FrameStore};
use crate::mapping::{CuttingSource, DemoMapping, JawSource, PoseSource, TimeSource};
use crate::messages::{MsgKind, Pose, RosMessage, decode, decode_image_view};
use crate::scene_tf::{RecordedTransform, SceneTfSource, apply_recorded_transform};
use crate::series::{Recording, Track};
use crate::validate::{Finding, FindingKind};
use crate::wire::WireFormat;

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
    CameraPose,
    /// The mapping's `buttons`, by index in name order.
    Button(usize),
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
            Role::CameraPose => "camera_pose",
            Role::Button(_) => "button",
        }
    }

    fn is_camera(self) -> bool {
        matches!(self, Role::Color | Role::Depth)
    }
}

fn roles_by_topic(m: &DemoMapping) -> HashMap<String, Vec<Role>> {
    let mut r: HashMap<String, Vec<Role>> = HashMap::new();
    let mut add = |t: &str, role| r.entry(t.to_string()).or_default().push(role);
    if let Some(t) = &m.color_topic {
        add(t, Role::Color);
    }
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
    if let Some(c) = &m.camera_pose {
        add(&c.topic, Role::CameraPose);
    }
    for (k, b) in m.buttons.values().enumerate() {
        add(b.topic(), Role::Button(k));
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

/// A flag (cutting, a button) of `msg` for `src`; `None` when the message is of another type.
fn flag_of(msg: &RosMessage, src: Option<&CuttingSource>) -> Option<bool> {
    match (msg, src?) {
        (RosMessage::Bool(b), CuttingSource::Bool { .. }) => Some(*b),
        (RosMessage::Joy(j), CuttingSource::JoyButton { button, .. }) => {
            Some(j.buttons.get(*button).is_some_and(|b| *b != 0))
        }
        _ => None,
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
                            self.rec.camera_info = Some(ci.intrinsics());
                        }
                    }
                    _ => return Err(wrong(role)),
                },
                Role::Cauter | Role::Grasper | Role::CameraPose => {
                    let src = match role {
                        Role::Cauter => &self.m.cauter_pose,
                        Role::Grasper => &self.m.grasper_pose,
                        _ => match &self.m.camera_pose {
                            Some(c) => c,
                            None => continue,
                        },
                    };
                    let poses = poses_of(&msg, src).map_err(|_| wrong(role))?;
                    for (stamp, p) in poses {
                        let s = (self.time(stamp, log), pose_mm(self.m, &p));
                        match role {
                            Role::Cauter => self.rec.cauter.samples.push(s),
                            Role::Grasper => self.rec.grasper.samples.push(s),
                            _ => {
                                if let Some(c) = self.rec.camera_pose.as_mut() {
                                    c.samples.push(s);
                                }
                            }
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
                    let v = flag_of(&msg, self.m.cutting.as_ref()).ok_or_else(|| wrong(role))?;
                    if let Some(c) = self.rec.cutting.as_mut() {
                        c.samples.push((t, v));
                    }
                }
                Role::Button(k) => {
                    let v = flag_of(&msg, self.m.buttons.values().nth(k)).ok_or_else(|| wrong(role))?;
                    if let Some((_, b)) = self.rec.buttons.get_mut(k) {
                        b.samples.push((t, v));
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
        color: Track::new(m.color_topic.as_deref().unwrap_or_default()),
        depth: m.depth_topic.as_ref().map(Track::new),
        camera_info: None,
        cauter: Track::new(&m.cauter_pose.topic),
        grasper: Track::new(&m.grasper_pose.topic),
        jaw: m.grasper_jaw.as_ref().map(|j| Track::new(j.topic())),
        cutting: m.cutting.as_ref().map(|c| Track::new(c.topic())),
        camera_pose: m.camera_pose.as_ref().map(|c| Track::new(&c.topic)),
        buttons: m.buttons.iter().map(|(name, b)| (name.clone(), Track::new(b.topic()))).collect(),
        kinematic_only: m.color_topic.is_none(),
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
        for track in [&mut rec.cauter, &mut rec.grasper].into_iter().chain(rec.camera_pose.as_mut()) {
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
    for track in [&mut rec.cauter, &mut rec.grasper].into_iter().chain(rec.camera_pose.as_mut()) {
        for (_, p) in &mut track.samples {
            let (position, orientation) = m.to_scene.apply(&p.position, &p.orientation);
            *p = Pose { position, orientation };
        }
    }
    Ok(())
}

/// Reads the mapped topics of a bag, the camera frames decoded (or PNG-encoded) in parallel.
pub(crate) fn read_bag_indexed(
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
        ("camera_pose", rec.camera_pose.as_ref().map_or(1, |d| d.samples.len())),
    ];
    let mut findings = Vec::new();
    let mut present: Vec<String> = present.keys().cloned().collect();
    present.sort();
    for (role, topic, required) in m.topics() {
        let n = if role == "button" {
            rec.buttons.iter().filter(|(_, b)| b.topic == topic).map(|(_, b)| b.samples.len()).sum()
        } else {
            counts.iter().find(|(r, _)| *r == role).map_or(0, |c| c.1)
        };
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
                    "button" => "button false",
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
