//! `pipeline guidance synth --format ros2`: a synthetic guided demonstration as a rosbag2 directory
//! (one MCAP file, CDR, `metadata.yaml`), the way a UR3-held endoscope and two instruments record at
//! 125 Hz. With `frames`, the endoscope's RGB-D view of the two instrument tips is recorded as well
//! (a pinhole camera at the camera pose; each tip a shaded sphere), so the recording can go into a
//! dataset (whose shards need camera frames).
//!
//! | topic | type | rate |
//! |---|---|---|
//! | /tools/left/pose, /tools/right/pose | geometry_msgs/msg/PoseStamped (metres, frame `task`) | 125 Hz |
//! | /tools/left/button, /tools/right/button | std_msgs/msg/Bool | 125 Hz |
//! | /camera/pose | geometry_msgs/msg/PoseStamped: the optical frame (z forward, looking at the tools' midpoint) | 125 Hz |
//! | /camera/color/image_raw, /camera/depth/image_raw, /camera/color/camera_info | Image rgb8, Image 16UC1 (mm), CameraInfo | `camera_hz`, with `frames` only |
//!
//! Positions are the tuples' (mm, task frame) in metres; stamps start at [`T0_NS`]; at equal times
//! the tools come first, then the camera pose, then the frame. The same tuples give the same bytes.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_demos::bag::{ChunkCompression, Ros2BagWriter, Rosbag2Metadata};
use surgforge_demos::messages::{CameraInfo, Header, Image, Pose, PoseStamped, RosMessage};
use surgforge_guidance::synthetic::RATE_HZ;

/// The first message's stamp (ns).
pub const T0_NS: i64 = 1_700_000_000_000_000_000;
pub const LEFT_POSE: &str = "/tools/left/pose";
pub const RIGHT_POSE: &str = "/tools/right/pose";
pub const LEFT_BUTTON: &str = "/tools/left/button";
pub const RIGHT_BUTTON: &str = "/tools/right/button";
pub const CAMERA_POSE: &str = "/camera/pose";
pub const COLOR: &str = "/camera/color/image_raw";
pub const DEPTH: &str = "/camera/depth/image_raw";
pub const CAMERA_INFO: &str = "/camera/color/camera_info";
const TASK_FRAME: &str = "task";
const OPTICAL_FRAME: &str = "endoscope_optical_frame";
/// Radius of the spheres drawn at the instrument tips (mm).
const TIP_RADIUS_MM: f64 = 6.0;
/// Vertical field of view of the rendered endoscope (degrees).
const FOV_Y_DEG: f64 = 60.0;

/// The topics in metadata.yaml's order, with their types.
const TOPICS: [(&str, &str); 8] = [
    (LEFT_POSE, "geometry_msgs/msg/PoseStamped"),
    (RIGHT_POSE, "geometry_msgs/msg/PoseStamped"),
    (LEFT_BUTTON, "std_msgs/msg/Bool"),
    (RIGHT_BUTTON, "std_msgs/msg/Bool"),
    (CAMERA_POSE, "geometry_msgs/msg/PoseStamped"),
    (COLOR, "sensor_msgs/msg/Image"),
    (DEPTH, "sensor_msgs/msg/Image"),
    (CAMERA_INFO, "sensor_msgs/msg/CameraInfo"),
];

/// The endoscope's frames to record with the kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    pub width: u32,
    pub height: u32,
    /// Frame rate; a frame every `round(125 / camera_hz)` samples.
    pub camera_hz: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn normalised(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|v| v / n) } else { [0.0, 0.0, 1.0] }
}

/// The camera's optical frame at `camera` looking at `target` (z forward, x right, y down; the
/// image's up is the task frame's +y, or +x when looking along y): columns x, y, z.
fn look_at(camera: [f64; 3], target: [f64; 3]) -> [[f64; 3]; 3] {
    let z = normalised(sub(target, camera));
    let up = if dot(z, [0.0, 1.0, 0.0]).abs() > 0.99 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let x = normalised(cross(z, up));
    let y = cross(z, x);
    // Row-major with the axes as columns.
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

fn header(stamp_ns: i64, frame: &str) -> Header {
    Header { seq: 0, stamp_ns, frame_id: frame.into() }
}

fn pose_msg(t: i64, position_mm: [f64; 3], orientation: [f64; 4]) -> RosMessage {
    RosMessage::PoseStamped(PoseStamped {
        header: header(t, TASK_FRAME),
        pose: Pose { position: position_mm.map(|v| v / 1000.0), orientation },
    })
}

/// The intrinsics of the rendered endoscope.
fn intrinsics(f: &Frames) -> surgforge_contract::CameraIntrinsics {
    let fy = 0.5 * f.height as f64 / (0.5 * FOV_Y_DEG.to_radians()).tan();
    surgforge_contract::CameraIntrinsics::pinhole(
        f.width,
        f.height,
        fy,
        fy,
        0.5 * f.width as f64 - 0.5,
        0.5 * f.height as f64 - 0.5,
    )
}

/// The endoscope's view: each tip a sphere (left red, right green) shaded by its normal's facing,
/// on a dark background without depth (0); depth in mm along the optical axis.
fn render(f: &Frames, camera: [f64; 3], rot: &[[f64; 3]; 3], tips: [[f64; 3]; 2]) -> (Vec<u8>, Vec<u8>) {
    let k = intrinsics(f);
    let (w, h) = (f.width as usize, f.height as usize);
    let mut rgb = vec![24u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let mut zbuf = vec![f64::INFINITY; w * h];
    let colours = [[220.0, 60.0, 50.0], [60.0, 200.0, 80.0]];
    for (tip, colour) in tips.iter().zip(colours) {
        // Tip centre in the camera frame: Rᵀ (p − c).
        let d = sub(*tip, camera);
        let c = [0, 1, 2].map(|j| rot[0][j] * d[0] + rot[1][j] * d[1] + rot[2][j] * d[2]);
        if c[2] <= TIP_RADIUS_MM {
            continue;
        }
        let (u0, v0) = (k.fx() * c[0] / c[2] + k.cx(), k.fy() * c[1] / c[2] + k.cy());
        let r_px = k.fx() * TIP_RADIUS_MM / c[2] + 1.0;
        let (x0, x1) = ((u0 - r_px).floor().max(0.0) as usize, ((u0 + r_px).ceil().max(0.0) as usize).min(w));
        let (y0, y1) = ((v0 - r_px).floor().max(0.0) as usize, ((v0 + r_px).ceil().max(0.0) as usize).min(h));
        for y in y0..y1 {
            for x in x0..x1 {
                // The pixel's ray, unit length; its nearest hit with the sphere.
                let ray = normalised([(x as f64 - k.cx()) / k.fx(), (y as f64 - k.cy()) / k.fy(), 1.0]);
                let b = dot(ray, c);
                let disc = b * b - (dot(c, c) - TIP_RADIUS_MM * TIP_RADIUS_MM);
                if disc < 0.0 {
                    continue;
                }
                let t = b - disc.sqrt();
                let p = ray.map(|v| v * t);
                let i = y * w + x;
                if p[2] >= zbuf[i] {
                    continue;
                }
                zbuf[i] = p[2];
                let n = normalised(sub(p, c));
                let shade = 0.25 + 0.75 * (-dot(n, ray)).max(0.0);
                for ch in 0..3 {
                    rgb[i * 3 + ch] = (colour[ch] * shade).round().clamp(0.0, 255.0) as u8;
                }
                depth[i] = p[2].round().clamp(1.0, 65535.0) as u16;
            }
        }
    }
    (rgb, depth.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// Writes `tuples` (`n × 9`: left, right, camera; mm) and the buttons as the rosbag2 directory
/// `dir` (created) holding `<name>_0.mcap`; returns the messages per topic.
pub fn write_guided_bag(
    dir: &Path,
    name: &str,
    tuples: &[f64],
    buttons: [&[u8]; 2],
    frames: Option<Frames>,
) -> anyhow::Result<BTreeMap<&'static str, usize>> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let file_name = format!("{name}_0.mcap");
    let path = dir.join(&file_name);
    let mut w = Ros2BagWriter::create(&path, ChunkCompression::Zstd)?;
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut put = |w: &mut Ros2BagWriter, topic: &'static str, msg: RosMessage, t: i64| -> anyhow::Result<()> {
        w.write(topic, &msg, t)?;
        *counts.entry(topic).or_default() += 1;
        Ok(())
    };
    let step_ns = (1e9 / RATE_HZ).round() as i64;
    let every = frames.map(|f| ((RATE_HZ / f.camera_hz).round() as usize).max(1));
    let identity = [0.0, 0.0, 0.0, 1.0];
    let n = tuples.len() / 9;
    for (i, row) in tuples.chunks_exact(9).enumerate() {
        let t = T0_NS + i as i64 * step_ns;
        let left = [row[0], row[1], row[2]];
        let right = [row[3], row[4], row[5]];
        let camera = [row[6], row[7], row[8]];
        put(&mut w, LEFT_POSE, pose_msg(t, left, identity), t)?;
        put(&mut w, RIGHT_POSE, pose_msg(t, right, identity), t)?;
        put(&mut w, LEFT_BUTTON, RosMessage::Bool(buttons[0].get(i).is_some_and(|&b| b != 0)), t)?;
        put(&mut w, RIGHT_BUTTON, RosMessage::Bool(buttons[1].get(i).is_some_and(|&b| b != 0)), t)?;
        let mid = [0, 1, 2].map(|a| 0.5 * (left[a] + right[a]));
        let rot = look_at(camera, mid);
        let q = surgforge_scene::geometry::quaternion_xyzw(&rot);
        put(&mut w, CAMERA_POSE, pose_msg(t, camera, q), t)?;
        if let (Some(f), Some(every)) = (frames, every)
            && i % every == 0
        {
            let (rgb, depth) = render(&f, camera, &rot, [left, right]);
            let image = |encoding: &str, step: u32, data: Vec<u8>| {
                RosMessage::Image(Image {
                    header: header(t, OPTICAL_FRAME),
                    height: f.height,
                    width: f.width,
                    encoding: encoding.into(),
                    is_bigendian: false,
                    step,
                    data,
                })
            };
            put(&mut w, COLOR, image("rgb8", f.width * 3, rgb), t)?;
            put(&mut w, DEPTH, image("16UC1", f.width * 2, depth), t)?;
            let info = CameraInfo { header: header(t, OPTICAL_FRAME), calibration: intrinsics(&f) };
            put(&mut w, CAMERA_INFO, RosMessage::CameraInfo(Box::new(info)), t)?;
        }
    }
    w.finish()?;
    let topics: Vec<(&str, &str, u64)> =
        TOPICS.iter().filter(|(t, _)| counts.contains_key(t)).map(|(t, ty)| (*t, *ty, counts[t] as u64)).collect();
    let end = T0_NS + n.saturating_sub(1) as i64 * step_ns;
    let yaml = Rosbag2Metadata::single_mcap(&file_name, &topics, T0_NS, end).to_yaml();
    crate::store::write_atomic(&dir.join("metadata.yaml"), yaml.as_bytes())
        .with_context(|| format!("writing {}", dir.join("metadata.yaml").display()))?;
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target_and_is_a_rotation() {
        let r = look_at([10.0, 20.0, 100.0], [0.0, 0.0, 0.0]);
        let col = |j: usize| [r[0][j], r[1][j], r[2][j]];
        let z = col(2);
        let want = normalised([-10.0, -20.0, -100.0]);
        assert!((0..3).all(|a| (z[a] - want[a]).abs() < 1e-12));
        assert!((dot(cross(col(0), col(1)), z) - 1.0).abs() < 1e-12);
        assert!(dot(col(0), col(1)).abs() < 1e-12);
    }

    #[test]
    fn the_render_shows_both_tips_at_their_depth() {
        let f = Frames { width: 64, height: 48, camera_hz: 25.0 };
        let camera = [0.0, 0.0, 100.0];
        let tips = [[-20.0, 0.0, 0.0], [20.0, 0.0, 0.0]];
        let rot = look_at(camera, [0.0, 0.0, 0.0]);
        let (rgb, depth) = render(&f, camera, &rot, tips);
        let depth: Vec<u16> = depth.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        let hit: Vec<usize> = (0..depth.len()).filter(|&i| depth[i] > 0).collect();
        assert!(!hit.is_empty());
        let nearest = hit.iter().map(|&i| depth[i]).min().unwrap();
        // The tips are 100 mm · sqrt(1 + 0.04) away; their near surface 6 mm closer along the ray.
        assert!((93..=97).contains(&nearest), "{nearest}");
        let red = hit.iter().filter(|&&i| rgb[i * 3] > rgb[i * 3 + 1]).count();
        let green = hit.iter().filter(|&&i| rgb[i * 3 + 1] > rgb[i * 3]).count();
        assert!(red > 10 && green > 10 && red.abs_diff(green) <= red / 5, "{red} {green}");
    }
}
