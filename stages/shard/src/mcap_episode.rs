//! One episode as an MCAP file for Foxglove and Rerun: Foxglove's well-known protobuf schemas
//! (from the official `foxglove` crate: its prost types and exact FileDescriptorSets), the tool
//! state on a JSON-schema channel, zstd chunks, message indexes and a summary.
//!
//! Topics (log time = camera clock, ns):
//!
//! ```text
//! /camera/color        foxglove.CompressedImage   PNG, frame "camera"
//! /camera/depth        foxglove.CompressedImage   16-bit PNG, millimetres, frame "camera"
//! /camera/calibration  foxglove.CameraCalibration (when the recording has camera info)
//! /tf                  foxglove.FrameTransform    scene → camera (when known), scene → cauter, scene → grasper
//! /scene               foxglove.SceneUpdate       organ meshes, once, frame "scene" (when given)
//! /tool/state          JSON                       the 16 named state and action values (mm, rad)
//! ```
//!
//! Geometry in the viewer is in metres (Foxglove's unit): transforms and meshes are the scene
//! frame's millimetres / 1000. The JSON tool state keeps the dataset's units.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::Arc;

use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, Color, CompressedImage, FrameTransform, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
    Timestamp, TriangleListPrimitive, Vector3,
};
use mcap::records::{MessageHeader, Metadata};
use mcap::write::NoSeek;
use mcap::{Compression, WriteOptions};
use surgforge_demos::STATE_NAMES;

use crate::input::{EpisodeInput, LoadedImages};
use crate::params::ShardParams;

fn ts(ns: i64) -> Timestamp {
    let ns = ns.max(0) as u64;
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn unit_quat(q: [f64; 4]) -> Quaternion {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n.is_finite() && n > 1e-9 {
        Quaternion { x: q[0] / n, y: q[1] / n, z: q[2] / n, w: q[3] / n }
    } else {
        Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

fn transform(t_ns: i64, child: &str, translation_mm: [f64; 3], rotation_xyzw: [f64; 4]) -> FrameTransform {
    FrameTransform {
        timestamp: Some(ts(t_ns)),
        parent_frame_id: "scene".into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: translation_mm[0] / 1000.0,
            y: translation_mm[1] / 1000.0,
            z: translation_mm[2] / 1000.0,
        }),
        rotation: Some(unit_quat(rotation_xyzw)),
    }
}

/// The JSON Schema of `/tool/state` messages.
fn tool_state_schema() -> String {
    let props: serde_json::Map<String, serde_json::Value> =
        STATE_NAMES.iter().map(|n| (n.to_string(), serde_json::json!({"type": "number"}))).collect();
    serde_json::json!({
        "title": "surgforge.ToolState",
        "type": "object",
        "properties": {
            "frame_index": {"type": "integer"},
            "timestamp_ns": {"type": "integer"},
            "state": {"type": "object", "properties": props.clone()},
            "action": {"type": "object", "properties": props},
        },
        "required": ["frame_index", "timestamp_ns", "state", "action"],
    })
    .to_string()
}

fn named(v: &[f32; 16]) -> serde_json::Value {
    serde_json::Value::Object(
        STATE_NAMES.iter().zip(v).map(|(n, x)| (n.to_string(), serde_json::json!(f64::from(*x)))).collect(),
    )
}

/// Frame `i` of an episode's PNGs as `Bytes`, sharing the loaded buffer (no copy of the image).
struct Png(Arc<Vec<Vec<u8>>>, usize);

impl AsRef<[u8]> for Png {
    fn as_ref(&self) -> &[u8] {
        &self.0[self.1]
    }
}

struct Out<W: Write> {
    w: mcap::Writer<NoSeek<W>>,
    seq: BTreeMap<u16, u32>,
    /// The message being encoded, reused (it stays in cache; one allocation per episode).
    msg: Vec<u8>,
}

impl<W: Write> Out<W> {
    fn channel<T: Encode>(&mut self, topic: &str) -> Result<u16, String> {
        let schema = T::get_schema().ok_or("message type without a schema")?;
        let sid = self.w.add_schema(&schema.name, &schema.encoding, &schema.data).map_err(|e| e.to_string())?;
        self.w.add_channel(sid, topic, &T::get_message_encoding(), &BTreeMap::new()).map_err(|e| e.to_string())
    }

    fn put(&mut self, channel_id: u16, t_ns: i64, data: &[u8]) -> Result<(), String> {
        let seq = self.seq.entry(channel_id).or_insert(0);
        *seq += 1;
        let t = t_ns.max(0) as u64;
        let header = MessageHeader { channel_id, sequence: *seq, log_time: t, publish_time: t };
        self.w.write_to_known_channel(&header, data).map_err(|e| e.to_string())
    }

    /// Encodes `msg` into the reused buffer and writes it.
    fn put_encoded<T: Encode>(&mut self, channel_id: u16, t_ns: i64, msg: &T) -> Result<(), String> {
        let mut buf = std::mem::take(&mut self.msg);
        buf.clear();
        let r = msg.encode(&mut buf).map_err(|e| e.to_string()).and_then(|()| self.put(channel_id, t_ns, &buf));
        self.msg = buf;
        r
    }

    fn put_json(&mut self, channel_id: u16, t_ns: i64, value: &serde_json::Value) -> Result<(), String> {
        let mut buf = std::mem::take(&mut self.msg);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, value)
            .map_err(|e| e.to_string())
            .and_then(|()| self.put(channel_id, t_ns, &buf));
        self.msg = buf;
        r
    }
}

/// Writes the MCAP bytes of one episode to `out` (front to back, no seeking: each chunk is
/// assembled in memory, then written), and returns it.
pub(crate) fn write_episode_mcap<W: Write>(
    ep: &EpisodeInput,
    images: &LoadedImages,
    split: &str,
    params: &ShardParams,
    out: W,
) -> Result<W, String> {
    let opts = WriteOptions::new()
        .profile("")
        .library(format!("surgforge-shard {}", crate::VERSION))
        .compression(Some(Compression::Zstd))
        .compression_level(params.mcap_zstd_level)
        // Single-threaded zstd: the same bytes on every machine (the crate's default is one worker
        // per physical CPU, and zstd's multithreaded frames differ from single-threaded ones);
        // episodes are compressed in parallel instead.
        .compression_threads(0)
        .chunk_size(Some(params.mcap_chunk_bytes))
        // Same bytes as the seeking writer (which writes a placeholder chunk header and goes
        // back), but a plain stream: the file is hashed while it is written.
        .disable_seeking(true);
    let w = opts.create(NoSeek::new(out)).map_err(|e| e.to_string())?;
    let mut out = Out { w, seq: BTreeMap::new(), msg: Vec::new() };

    let color = out.channel::<CompressedImage>("/camera/color")?;
    let depth = if images.depth.is_some() { Some(out.channel::<CompressedImage>("/camera/depth")?) } else { None };
    let calib =
        if ep.camera_info.is_some() { Some(out.channel::<CameraCalibration>("/camera/calibration")?) } else { None };
    let tf = out.channel::<FrameTransform>("/tf")?;
    let scene_meshes = ep.scene.as_ref().filter(|s| !s.meshes.is_empty());
    let scene = if scene_meshes.is_some() { Some(out.channel::<SceneUpdate>("/scene")?) } else { None };
    let tool_sid = out
        .w
        .add_schema("surgforge.ToolState", "jsonschema", tool_state_schema().as_bytes())
        .map_err(|e| e.to_string())?;
    let tool = out.w.add_channel(tool_sid, "/tool/state", "json", &BTreeMap::new()).map_err(|e| e.to_string())?;

    let meta: BTreeMap<String, String> = [
        ("patient_id", ep.patient_id.as_str()),
        ("scene_id", ep.scene_id.as_str()),
        ("episode_id", ep.episode_id.as_str()),
        ("split", split),
        ("frames", &ep.frames().to_string()),
        ("depth_unit", "mm"),
        ("viewer_geometry_unit", "m"),
        ("tool_state_position_unit", "mm"),
        ("shard_version", &crate::VERSION.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    out.w.write_metadata(&Metadata { name: "surgforge.episode".into(), metadata: meta }).map_err(|e| e.to_string())?;

    let t0 = ep.timestamps_ns[0];
    if let (Some(ch), Some(g)) = (scene, scene_meshes) {
        let entities = g
            .meshes
            .iter()
            .map(|m| SceneEntity {
                timestamp: Some(ts(t0)),
                frame_id: "scene".into(),
                id: m.name.clone(),
                frame_locked: true,
                triangles: vec![TriangleListPrimitive {
                    pose: Some(Pose {
                        position: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
                        orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
                    }),
                    points: m
                        .positions_mm
                        .iter()
                        .map(|p| Point3 {
                            x: f64::from(p[0]) / 1000.0,
                            y: f64::from(p[1]) / 1000.0,
                            z: f64::from(p[2]) / 1000.0,
                        })
                        .collect(),
                    color: Some(Color {
                        r: f64::from(m.rgba[0]),
                        g: f64::from(m.rgba[1]),
                        b: f64::from(m.rgba[2]),
                        a: f64::from(m.rgba[3]),
                    }),
                    colors: vec![],
                    indices: m.triangles.iter().flatten().copied().collect(),
                }],
                ..Default::default()
            })
            .collect();
        out.put_encoded(ch, t0, &SceneUpdate { deletions: vec![], entities })?;
    }

    for f in 0..ep.frames() {
        let t = ep.timestamps_ns[f];
        let img = |all: &Arc<Vec<Vec<u8>>>| CompressedImage {
            timestamp: Some(ts(t)),
            frame_id: "camera".into(),
            data: bytes::Bytes::from_owner(Png(all.clone(), f)),
            format: "png".into(),
        };
        out.put_encoded(color, t, &img(&images.color))?;
        if let (Some(ch), Some(d)) = (depth, &images.depth)
            && !d[f].is_empty()
        {
            out.put_encoded(ch, t, &img(d))?;
        }
        if let (Some(ch), Some(ci)) = (calib, &ep.camera_info) {
            let msg = CameraCalibration {
                timestamp: Some(ts(t)),
                frame_id: "camera".into(),
                width: ci.width,
                height: ci.height,
                distortion_model: ci.distortion_model.clone(),
                d: ci.d.clone(),
                k: ci.k.to_vec(),
                r: ci.r.to_vec(),
                p: ci.p.to_vec(),
            };
            out.put_encoded(ch, t, &msg)?;
        }
        // The recorded camera (an endoscope that moves), else the scene's fixed camera.
        if let Some(p) = ep.camera_poses.as_ref().map(|p| p[f]) {
            out.put_encoded(tf, t, &transform(t, "camera", [p[0], p[1], p[2]], [p[3], p[4], p[5], p[6]]))?;
        } else if let Some(cam) = ep.scene.as_ref().and_then(|s| s.camera_pose) {
            out.put_encoded(tf, t, &transform(t, "camera", cam.translation, cam.rotation))?;
        }
        let s = ep.states[f].map(f64::from);
        out.put_encoded(tf, t, &transform(t, "cauter", [s[0], s[1], s[2]], [s[3], s[4], s[5], s[6]]))?;
        out.put_encoded(tf, t, &transform(t, "grasper", [s[7], s[8], s[9]], [s[10], s[11], s[12], s[13]]))?;
        let json = serde_json::json!({
            "frame_index": f,
            "timestamp_ns": t,
            "state": named(&ep.states[f]),
            "action": named(&ep.actions[f]),
        });
        out.put_json(tool, t, &json)?;
    }
    out.w.finish().map_err(|e| e.to_string())?;
    Ok(out.w.into_inner().into_inner())
}

/// Per-topic message counts of an MCAP's summary (for verify), or why it cannot be read.
pub(crate) fn summary_counts(bytes: &[u8]) -> Result<BTreeMap<String, u64>, String> {
    let summary = mcap::Summary::read(bytes).map_err(|e| e.to_string())?.ok_or("no summary section")?;
    let stats = summary.stats.as_ref().ok_or("no statistics record")?;
    let mut out = BTreeMap::new();
    for (id, n) in &stats.channel_message_counts {
        let topic = summary.channels.get(id).map(|c| c.topic.clone()).unwrap_or_else(|| format!("#{id}"));
        out.insert(topic, *n);
    }
    if summary.chunk_indexes.is_empty() && stats.message_count > 0 {
        return Err("no chunk indexes".into());
    }
    // Reading every message checks chunk CRCs and decompression.
    let mut n = 0u64;
    for m in mcap::MessageStream::new(bytes).map_err(|e| e.to_string())? {
        m.map_err(|e| e.to_string())?;
        n += 1;
    }
    if n != stats.message_count {
        return Err(format!("{n} messages, the statistics record says {}", stats.message_count));
    }
    Ok(out)
}
