//! One demonstration → a rosbag2 directory: `<id>_0.mcap` (profile ros2, CDR, ros2msg schemas,
//! written by `surgforge_demos::bag::Ros2BagWriter`) and `metadata.yaml` as rosbag2 (format
//! version 9) writes it.
//!
//! Topics, in the scene frame (`frame_id` "scene"), positions in metres as ROS expects:
//!
//! | topic | type | rate |
//! |---|---|---|
//! | /camera/color/image_raw | sensor_msgs/msg/Image, rgb8 | camera_hz |
//! | /camera/depth/image_raw | sensor_msgs/msg/Image, 16UC1, mm, little endian | camera_hz |
//! | /camera/color/camera_info | sensor_msgs/msg/CameraInfo (plumb_bob, zero distortion) | camera_hz |
//! | /tools/cauter/pose, /tools/grasper/pose | geometry_msgs/msg/PoseStamped | tool_hz |
//! | /tools/grasper/jaw | sensor_msgs/msg/JointState, `grasper_jaw`, radians | tool_hz |
//! | /tools/cauter/cutting | std_msgs/msg/Bool | tool_hz |
//!
//! Messages are in time order; at equal times the tools come before the camera. Log time =
//! header stamp.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_demos::bag::{Ros2BagWriter, Rosbag2Metadata};
use surgforge_demos::messages::{CameraInfo, Header, Image, JointState, Pose, PoseStamped, RosMessage};
use surgforge_scene::camera::Camera;

use crate::ExpertError;
use crate::pose::Rigid;
use crate::raster::RgbdFrame;
use crate::script::ToolSample;

use surgforge_demos::mapping::topics;
pub const COLOR_TOPIC: &str = topics::COLOR;
pub const DEPTH_TOPIC: &str = topics::DEPTH;
pub const CAMERA_INFO_TOPIC: &str = topics::CAMERA_INFO;
pub const CAUTER_POSE_TOPIC: &str = topics::CAUTER_POSE;
pub const GRASPER_POSE_TOPIC: &str = topics::GRASPER_POSE;
pub const GRASPER_JAW_TOPIC: &str = topics::GRASPER_JAW;
pub const CUTTING_TOPIC: &str = topics::CUTTING;
/// The frame of the tool poses.
pub const SCENE_FRAME: &str = "scene";
/// The frame of the images (depth is registered to colour).
pub const CAMERA_FRAME: &str = "camera_color_optical_frame";
/// The joint name of the jaw opening.
pub const JAW_JOINT: &str = "grasper_jaw";

/// Every topic with its ROS 2 type, in the order metadata.yaml lists them.
pub const TOPICS: [(&str, &str); 7] = [
    (COLOR_TOPIC, "sensor_msgs/msg/Image"),
    (DEPTH_TOPIC, "sensor_msgs/msg/Image"),
    (CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo"),
    (CAUTER_POSE_TOPIC, "geometry_msgs/msg/PoseStamped"),
    (GRASPER_POSE_TOPIC, "geometry_msgs/msg/PoseStamped"),
    (GRASPER_JAW_TOPIC, "sensor_msgs/msg/JointState"),
    (CUTTING_TOPIC, "std_msgs/msg/Bool"),
];

fn header(stamp_ns: i64, frame: &str) -> Header {
    Header { seq: 0, stamp_ns, frame_id: frame.into() }
}

/// A tool pose in ROS units: metres, quaternion (x, y, z, w).
pub fn ros_pose(p: &Rigid) -> Pose {
    Pose { position: p.translation.map(|x| x / 1000.0), orientation: p.quaternion() }
}

/// The CameraInfo of the recording camera (no distortion, P = [K | 0]).
pub fn camera_info(cam: &Camera, stamp_ns: i64) -> CameraInfo {
    CameraInfo {
        header: header(stamp_ns, CAMERA_FRAME),
        calibration: surgforge_contract::CameraIntrinsics::pinhole(
            cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy,
        ),
    }
}

/// Writes messages into one MCAP file, counting them per topic.
pub struct EpisodeBagWriter {
    w: Ros2BagWriter,
    counts: BTreeMap<&'static str, usize>,
    first_ns: Option<i64>,
    last_ns: i64,
}

impl EpisodeBagWriter {
    pub fn create(path: &Path, compression: surgforge_demos::bag::ChunkCompression) -> Result<Self, ExpertError> {
        Ok(Self { w: Ros2BagWriter::create(path, compression)?, counts: BTreeMap::new(), first_ns: None, last_ns: 0 })
    }

    fn put(&mut self, topic: &'static str, msg: &RosMessage, t: i64) -> Result<(), ExpertError> {
        self.w.write(topic, msg, t)?;
        *self.counts.entry(topic).or_default() += 1;
        self.first_ns.get_or_insert(t);
        self.last_ns = self.last_ns.max(t);
        Ok(())
    }

    /// The four tool messages of one instant.
    pub fn write_tools(&mut self, s: &ToolSample, t: i64) -> Result<(), ExpertError> {
        let ps = |p: &Rigid| RosMessage::PoseStamped(PoseStamped { header: header(t, SCENE_FRAME), pose: ros_pose(p) });
        self.put(CAUTER_POSE_TOPIC, &ps(&s.cauter), t)?;
        self.put(GRASPER_POSE_TOPIC, &ps(&s.grasper), t)?;
        let js = JointState {
            header: header(t, SCENE_FRAME),
            name: vec![JAW_JOINT.into()],
            position: vec![s.jaw_rad],
            velocity: vec![],
            effort: vec![],
        };
        self.put(GRASPER_JAW_TOPIC, &RosMessage::JointState(js), t)?;
        self.put(CUTTING_TOPIC, &RosMessage::Bool(s.cutting), t)
    }

    /// One camera frame: colour, depth (mm, little endian), camera info.
    pub fn write_frame(&mut self, frame: &RgbdFrame, cam: &Camera, t: i64) -> Result<(), ExpertError> {
        let (w, h) = (frame.width, frame.height);
        let color = Image {
            header: header(t, CAMERA_FRAME),
            height: h,
            width: w,
            encoding: "rgb8".into(),
            is_bigendian: false,
            step: w * 3,
            data: frame.rgb.clone(),
        };
        self.put(COLOR_TOPIC, &RosMessage::Image(color), t)?;
        let depth = Image {
            header: header(t, CAMERA_FRAME),
            height: h,
            width: w,
            encoding: "16UC1".into(),
            is_bigendian: false,
            step: w * 2,
            data: frame.depth_mm.iter().flat_map(|v| v.to_le_bytes()).collect(),
        };
        self.put(DEPTH_TOPIC, &RosMessage::Image(depth), t)?;
        self.put(CAMERA_INFO_TOPIC, &RosMessage::CameraInfo(Box::new(camera_info(cam, t))), t)
    }

    /// Closes the MCAP file; returns the per-topic counts and the first and last log times.
    pub fn finish(self) -> Result<(BTreeMap<&'static str, usize>, i64, i64), ExpertError> {
        self.w.finish()?;
        Ok((self.counts, self.first_ns.unwrap_or(0), self.last_ns))
    }
}

/// The text of a rosbag2 `metadata.yaml` (format version 9) for one MCAP file, through the demos
/// crate's typed [`Rosbag2Metadata`] (the file's one owner).
pub fn metadata_yaml(file_name: &str, counts: &BTreeMap<&'static str, usize>, start_ns: i64, end_ns: i64) -> String {
    let topics: Vec<(&str, &str, u64)> =
        TOPICS.iter().map(|(t, ty)| (*t, *ty, counts.get(t).copied().unwrap_or(0) as u64)).collect();
    Rosbag2Metadata::single_mcap(file_name, &topics, start_ns, end_ns).to_yaml()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_reads_back_with_the_demos_parser() {
        let counts: BTreeMap<&'static str, usize> = TOPICS.iter().map(|(t, _)| (*t, 3)).collect();
        let text = metadata_yaml("ep_0.mcap", &counts, 10, 20);
        let m = surgforge_demos::bag::parse_metadata_yaml(&text).unwrap();
        assert_eq!(m.storage_identifier, "mcap");
        assert_eq!(m.relative_file_paths, vec!["ep_0.mcap"]);
        assert_eq!(m.compression_mode, "");
        assert_eq!(m.message_count, 21);
        assert_eq!(m.topics_with_message_count.len(), TOPICS.len());
    }
}
