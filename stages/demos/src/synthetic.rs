//! Synthetic RGB-D demonstrations with analytic tool motion, written as ROS 2 MCAP bags with the
//! default topics; for tests and benchmarks (and a starting point for the scripted expert).

use std::path::Path;

use crate::bag::{ChunkCompression, Ros2BagWriter};
use crate::error::Result;
use crate::mapping::topics;
use crate::messages::{CameraInfo, Header, Image, JointState, Pose, PoseStamped, RosMessage};

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyntheticSpec {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Tool pose, jaw and cutting rate.
    pub tool_hz: f64,
    pub compression: ChunkCompression,
    /// Sensor-like noise on colour (±16) and depth (±8 mm), so that PNG encoding costs what it
    /// costs on camera frames rather than on smooth gradients ([`textured_color_pixels`]).
    pub texture: bool,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        Self {
            frames: 30,
            width: 640,
            height: 480,
            fps: 30.0,
            tool_hz: 125.0,
            compression: ChunkCompression::Zstd,
            texture: false,
        }
    }
}

/// The first camera frame's stamp, ns.
pub const T0_NS: i64 = 1_700_000_000_000_000_000;

/// Cauter pose at `s` seconds after [`T0_NS`]: metres, quaternion (rotation 0.5 rad/s about z).
pub fn cauter_at(s: f64) -> Pose {
    Pose { position: [0.01 + 0.02 * s, -0.005 * s, 0.1], orientation: [0.0, 0.0, (0.25 * s).sin(), (0.25 * s).cos()] }
}

/// Grasper pose at `s` seconds (rotation 0.2 rad/s about x).
pub fn grasper_at(s: f64) -> Pose {
    Pose { position: [0.03, 0.01 * s, 0.1 + 0.001 * s], orientation: [(0.1 * s).sin(), 0.0, 0.0, (0.1 * s).cos()] }
}

/// Jaw opening, radians.
pub fn jaw_at(s: f64) -> f64 {
    0.3 + 0.1 * s
}

/// Cutting: on during odd half-seconds.
pub fn cutting_at(s: f64) -> bool {
    (s * 2.0).floor() as i64 % 2 == 1
}

fn header(t: i64, frame: &str) -> Header {
    Header { seq: 0, stamp_ns: t, frame_id: frame.into() }
}

/// Colour of frame `i`: r = x + i, g = y, b = i (mod 256).
pub fn color_pixels(i: usize, w: u32, h: u32) -> Vec<u8> {
    let mut v = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            v.extend([(x as usize + i) as u8, y as u8, i as u8]);
        }
    }
    v
}

/// Depth of frame `i`, millimetres: 500 + i + x mod 10.
pub fn depth_pixels(i: usize, w: u32, h: u32) -> Vec<u16> {
    (0..h).flat_map(|_| (0..w).map(move |x| (500 + i + (x % 10) as usize) as u16)).collect()
}

/// A deterministic hash of a pixel, for the noise of textured frames.
fn noise(i: usize, x: u32, y: u32) -> u32 {
    let mut v = (i as u32).wrapping_mul(0x9e37_79b9) ^ x.wrapping_mul(0x85eb_ca6b) ^ y.wrapping_mul(0xc2b2_ae35);
    v ^= v >> 15;
    v = v.wrapping_mul(0x2c1b_3c6d);
    v ^ (v >> 12)
}

/// [`color_pixels`] with ±16 of noise per channel (saturating).
pub fn textured_color_pixels(i: usize, w: u32, h: u32) -> Vec<u8> {
    let mut v = color_pixels(i, w, h);
    for y in 0..h {
        for x in 0..w {
            let n = noise(i, x, y);
            for c in 0..3 {
                let k = ((y * w + x) * 3 + c) as usize;
                let d = ((n >> (8 * c)) & 31) as i32 - 16;
                v[k] = (i32::from(v[k]) + d).clamp(0, 255) as u8;
            }
        }
    }
    v
}

/// [`depth_pixels`] plus 0–15 mm of noise.
pub fn textured_depth_pixels(i: usize, w: u32, h: u32) -> Vec<u16> {
    let mut v = depth_pixels(i, w, h);
    for y in 0..h {
        for x in 0..w {
            v[(y * w + x) as usize] += (noise(i, x, y) >> 24) as u16 & 15;
        }
    }
    v
}

pub fn camera_info(w: u32, h: u32) -> CameraInfo {
    let f = f64::from(w);
    CameraInfo {
        header: header(T0_NS, "camera"),
        calibration: surgforge_contract::CameraIntrinsics {
            width: w,
            height: h,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [f, 0.0, f64::from(w) / 2.0, 0.0, f, f64::from(h) / 2.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [f, 0.0, f64::from(w) / 2.0, 0.0, 0.0, f, f64::from(h) / 2.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x: 0,
            binning_y: 0,
            roi: Default::default(),
        },
    }
}

/// Camera frame `i`'s stamp, ns.
pub fn frame_time(spec: &SyntheticSpec, i: usize) -> i64 {
    T0_NS + (i as f64 * 1e9 / spec.fps).round() as i64
}

/// Writes the bag: camera frames from [`T0_NS`]; tools from 20 ms before the first frame to
/// 20 ms after the last, so that every frame is inside the tools' range.
pub fn write_synthetic_bag(path: &Path, spec: &SyntheticSpec) -> Result<()> {
    let mut w = Ros2BagWriter::create(path, spec.compression)?;
    let (cw, ch) = (spec.width, spec.height);
    let t_end = frame_time(spec, spec.frames.saturating_sub(1)) + 20_000_000;
    let tool_dt = (1e9 / spec.tool_hz).round() as i64;
    let mut tool_t = T0_NS - 20_000_000;
    w.write(topics::CAMERA_INFO, &RosMessage::CameraInfo(Box::new(camera_info(cw, ch))), T0_NS)?;
    let mut write_tools_until = |w: &mut Ros2BagWriter, until: i64| -> Result<()> {
        while tool_t <= until.min(t_end) {
            let s = (tool_t - T0_NS) as f64 / 1e9;
            let ps = |pose| RosMessage::PoseStamped(PoseStamped { header: header(tool_t, "world"), pose });
            w.write(topics::CAUTER_POSE, &ps(cauter_at(s)), tool_t)?;
            w.write(topics::GRASPER_POSE, &ps(grasper_at(s)), tool_t)?;
            let js = JointState {
                header: header(tool_t, ""),
                name: vec!["jaw".into()],
                position: vec![jaw_at(s)],
                ..Default::default()
            };
            w.write(topics::GRASPER_JAW, &RosMessage::JointState(js), tool_t)?;
            w.write(topics::CUTTING, &RosMessage::Bool(cutting_at(s)), tool_t)?;
            tool_t += tool_dt;
        }
        Ok(())
    };
    for i in 0..spec.frames {
        let t = frame_time(spec, i);
        write_tools_until(&mut w, t)?;
        let color = Image {
            header: header(t, "camera"),
            height: ch,
            width: cw,
            encoding: "rgb8".into(),
            is_bigendian: false,
            step: cw * 3,
            data: if spec.texture { textured_color_pixels(i, cw, ch) } else { color_pixels(i, cw, ch) },
        };
        w.write(topics::COLOR, &RosMessage::Image(color), t)?;
        let depth = Image {
            header: header(t, "camera"),
            height: ch,
            width: cw,
            encoding: "16UC1".into(),
            is_bigendian: false,
            step: cw * 2,
            data: if spec.texture { textured_depth_pixels(i, cw, ch) } else { depth_pixels(i, cw, ch) }
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        };
        w.write(topics::DEPTH, &RosMessage::Image(depth), t)?;
    }
    write_tools_until(&mut w, t_end)?;
    w.finish()
}
