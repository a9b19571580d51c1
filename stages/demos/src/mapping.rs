//! Which topic (or column) plays which role. Defaults fit the bags of the scripted expert;
//! [`DemoMapping::dvrk`] and [`DemoMapping::jigsaws`] are presets.

use crate::geometry::RigidTransform;
use crate::scene_tf::SceneTfSource;

/// A tool pose stream: `geometry_msgs/PoseStamped` or `TransformStamped`, or a
/// `tf2_msgs/TFMessage` topic filtered by `child_frame_id`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PoseSource {
    pub topic: String,
    /// For TFMessage topics: the transform whose child frame this is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub child_frame_id: Option<String>,
}

impl PoseSource {
    pub fn topic(topic: &str) -> Self {
        Self { topic: topic.into(), child_frame_id: None }
    }
}

/// Where the grasper opening angle (radians) comes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, tag = "type", rename_all = "snake_case")]
pub enum JawSource {
    /// `sensor_msgs/JointState`, `position[index]`.
    JointState { topic: String, index: usize },
    /// `std_msgs/Float64`.
    Float64 { topic: String },
}

impl JawSource {
    pub fn topic(&self) -> &str {
        match self {
            JawSource::JointState { topic, .. } | JawSource::Float64 { topic } => topic,
        }
    }
}

/// Where a boolean flag comes from: the cauter cutting flag and the instrument buttons.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, tag = "type", rename_all = "snake_case")]
pub enum CuttingSource {
    /// `std_msgs/Bool`.
    Bool { topic: String },
    /// `sensor_msgs/Joy`: pressed when `buttons[button] != 0` (a foot pedal).
    JoyButton { topic: String, button: usize },
}

impl CuttingSource {
    pub fn topic(&self) -> &str {
        match self {
            CuttingSource::Bool { topic } | CuttingSource::JoyButton { topic, .. } => topic,
        }
    }
}

/// Which timestamp a message is placed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TimeSource {
    /// `header.stamp`; the bag's log time for types without a header or a zero stamp.
    #[default]
    Header,
    /// The bag's log (receive) time.
    Log,
}

/// The mapping from a recording's topics to the episode's roles.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DemoMapping {
    /// `sensor_msgs/Image` (rgb8, bgr8, rgba8, bgra8, mono8) or `CompressedImage` (jpeg, png);
    /// none (`null`): a kinematic-only recording, its frames on the clock of `camera_pose` if
    /// mapped, else of `cauter_pose` (then `depth_topic` must be none too).
    /// TOML has no null: there, `""` means none (for `depth_topic` and `camera_info_topic` too).
    #[serde(deserialize_with = "empty_is_none")]
    pub color_topic: Option<String>,
    /// `sensor_msgs/Image` (16UC1, 32FC1) or `CompressedImage` (16-bit PNG); none: no depth.
    #[serde(deserialize_with = "empty_is_none")]
    pub depth_topic: Option<String>,
    #[serde(deserialize_with = "empty_is_none")]
    pub camera_info_topic: Option<String>,
    pub cauter_pose: PoseSource,
    pub grasper_pose: PoseSource,
    pub grasper_jaw: Option<JawSource>,
    pub cutting: Option<CuttingSource>,
    /// The camera (endoscope) pose, recorded in the tool poses' frame: put into the scene frame
    /// as they are (unit, `scene_tf`, `to_scene`) and onto the frame clock as they are; frames
    /// outside its time range are dropped. Stored as the episode's `camera_pose.csv`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_pose: Option<PoseSource>,
    /// Instrument buttons by name (`[a-z0-9_]`, e.g. `left`, `right`): held onto the frame clock
    /// like `cutting` (false before the first sample); stored as the episode's `buttons.csv`.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub buttons: std::collections::BTreeMap<String, CuttingSource>,
    /// Millimetres per unit of a 16UC1 depth image (1: the camera writes millimetres).
    pub depth_mm_per_unit: f64,
    /// Millimetres per unit of the recorded tool positions (1000: ROS metres).
    pub position_mm_per_unit: f64,
    /// A recorded transform (a `/tf` or `/tf_static` frame pair) from the tool poses' frame to
    /// the scene frame, applied to each tool sample at its time after the unit change; see
    /// [`crate::scene_tf`]. The configured `to_scene` is applied after it (leave that the
    /// identity when the recorded parent frame is the scene frame).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_tf: Option<SceneTfSource>,
    /// Recording frame → scene frame (translation millimetres), applied to tool poses after the
    /// unit change (and after `scene_tf`, if any).
    pub to_scene: RigidTransform,
    pub time_source: TimeSource,
}

/// An optional topic: `null` or `""` is none.
fn empty_is_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    let t: Option<String> = serde::Deserialize::deserialize(d)?;
    Ok(t.filter(|t| !t.is_empty()))
}

/// The topics of surgforge's own recordings (the scripted expert's bags and the `surgforge` preset):
/// spelled here once; the expert writes them, the preset reads them.
pub mod topics {
    pub const COLOR: &str = "/camera/color/image_raw";
    pub const DEPTH: &str = "/camera/depth/image_raw";
    pub const CAMERA_INFO: &str = "/camera/color/camera_info";
    pub const CAUTER_POSE: &str = "/tools/cauter/pose";
    pub const GRASPER_POSE: &str = "/tools/grasper/pose";
    pub const GRASPER_JAW: &str = "/tools/grasper/jaw";
    pub const CUTTING: &str = "/tools/cauter/cutting";
}

impl Default for DemoMapping {
    fn default() -> Self {
        Self {
            color_topic: Some(topics::COLOR.into()),
            depth_topic: Some(topics::DEPTH.into()),
            camera_info_topic: Some(topics::CAMERA_INFO.into()),
            cauter_pose: PoseSource::topic(topics::CAUTER_POSE),
            grasper_pose: PoseSource::topic(topics::GRASPER_POSE),
            grasper_jaw: Some(JawSource::JointState { topic: topics::GRASPER_JAW.into(), index: 0 }),
            cutting: Some(CuttingSource::Bool { topic: topics::CUTTING.into() }),
            depth_mm_per_unit: 1.0,
            position_mm_per_unit: 1000.0,
            scene_tf: None,
            camera_pose: None,
            buttons: Default::default(),
            to_scene: RigidTransform::default(),
            time_source: TimeSource::Header,
        }
    }
}

impl DemoMapping {
    /// The da Vinci Research Kit (dVRK 2.x names): PSM1 holds the cautery, PSM2 the grasper,
    /// the coagulation foot pedal is the cutting flag; the endoscope has no depth.
    pub fn dvrk() -> Self {
        Self {
            depth_topic: None,
            cauter_pose: PoseSource::topic("/PSM1/measured_cp"),
            grasper_pose: PoseSource::topic("/PSM2/measured_cp"),
            grasper_jaw: Some(JawSource::JointState { topic: "/PSM2/jaw/measured_js".into(), index: 0 }),
            cutting: Some(CuttingSource::JoyButton { topic: "/footpedals/coag".into(), button: 0 }),
            ..Self::default()
        }
    }

    /// JIGSAWS: no topics; the columns are fixed (see [`crate::jigsaws`]). Positions in metres.
    pub fn jigsaws() -> Self {
        Self {
            color_topic: Some("frames".into()),
            depth_topic: None,
            camera_info_topic: None,
            cauter_pose: PoseSource::topic("kinematics:slave_right"),
            grasper_pose: PoseSource::topic("kinematics:slave_left"),
            grasper_jaw: Some(JawSource::Float64 { topic: "kinematics:slave_left_gripper".into() }),
            cutting: None,
            ..Self::default()
        }
    }

    /// A preset by name: `surgforge` (the default), `dvrk`, `jigsaws`.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "surgforge" | "default" => Some(Self::default()),
            "dvrk" => Some(Self::dvrk()),
            "jigsaws" => Some(Self::jigsaws()),
            _ => None,
        }
    }

    /// Every topic the mapping reads, with its role, required ones first (buttons: `button`).
    pub fn topics(&self) -> Vec<(&'static str, &str, bool)> {
        let mut v = Vec::new();
        if let Some(c) = &self.color_topic {
            v.push(("color", c.as_str(), true));
        }
        v.push(("cauter_pose", self.cauter_pose.topic.as_str(), true));
        v.push(("grasper_pose", self.grasper_pose.topic.as_str(), true));
        if let Some(c) = &self.camera_pose {
            v.push(("camera_pose", c.topic.as_str(), true));
        }
        if let Some(d) = &self.depth_topic {
            v.push(("depth", d, true));
        }
        if let Some(c) = &self.camera_info_topic {
            v.push(("camera_info", c, false));
        }
        if let Some(j) = &self.grasper_jaw {
            v.push(("grasper_jaw", j.topic(), false));
        }
        if let Some(c) = &self.cutting {
            v.push(("cutting", c.topic(), false));
        }
        for b in self.buttons.values() {
            v.push(("button", b.topic(), false));
        }
        v
    }

    /// Mapping rules serde cannot state: depth needs colour; button names are `[a-z0-9_]+`.
    pub fn check(&self) -> Result<(), String> {
        if self.color_topic.is_none() && self.depth_topic.is_some() {
            return Err("mapping: depth_topic needs color_topic (set depth_topic to null for a kinematic-only \
                        recording)"
                .into());
        }
        for name in self.buttons.keys() {
            if name.is_empty() || !name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_') {
                return Err(format!("mapping: button name {name:?} is not [a-z0-9_]+"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serde_defaults_and_unknown_fields() {
        let m: DemoMapping = serde_json::from_str("{}").unwrap();
        assert_eq!(m, DemoMapping::default());
        let m: DemoMapping = serde_json::from_str(
            r#"{"cutting": {"type": "joy_button", "topic": "/footpedals/coag", "button": 0}, "depth_topic": null}"#,
        )
        .unwrap();
        assert_eq!(m.depth_topic, None);
        assert_eq!(m.cutting, DemoMapping::dvrk().cutting);
        let e = serde_json::from_str::<DemoMapping>(r#"{"colour_topic": "/x"}"#).unwrap_err();
        assert!(e.to_string().contains("colour_topic"), "{e}");
        let back: DemoMapping = serde_json::from_str(&serde_json::to_string(&DemoMapping::dvrk()).unwrap()).unwrap();
        assert_eq!(back, DemoMapping::dvrk());
    }

    #[test]
    fn presets() {
        assert_eq!(DemoMapping::preset("dvrk").unwrap().cauter_pose.topic, "/PSM1/measured_cp");
        assert!(DemoMapping::preset("nope").is_none());
        let m = DemoMapping::default();
        let t = m.topics();
        assert_eq!(t[0], ("color", "/camera/color/image_raw", true));
        assert_eq!(t.len(), 7);
    }

    #[test]
    fn kinematic_only_camera_pose_and_buttons() {
        let m: DemoMapping = serde_json::from_str(
            r#"{"color_topic": "", "depth_topic": null, "camera_info_topic": "",
                "camera_pose": {"topic": "/tf", "child_frame_id": "camera"},
                "buttons": {"left": {"type": "bool", "topic": "/left/button"},
                            "right": {"type": "joy_button", "topic": "/joy", "button": 1}}}"#,
        )
        .unwrap();
        assert_eq!(m.color_topic, None);
        assert_eq!(m.camera_info_topic, None);
        m.check().unwrap();
        let t = m.topics();
        assert_eq!(t[0], ("cauter_pose", "/tools/cauter/pose", true));
        assert!(t.contains(&("camera_pose", "/tf", true)) && t.contains(&("button", "/joy", false)));
        let back: DemoMapping = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        // The default mapping serialises as before (no new keys): artefact keys do not move.
        let j = serde_json::to_string(&DemoMapping::default()).unwrap();
        assert!(!j.contains("camera_pose") && !j.contains("buttons"), "{j}");
        let e = DemoMapping { color_topic: None, ..DemoMapping::default() }.check().unwrap_err();
        assert!(e.contains("depth_topic needs color_topic"), "{e}");
        let mut bad = m.clone();
        bad.buttons.insert("Left Button".into(), CuttingSource::Bool { topic: "/x".into() });
        assert!(bad.check().unwrap_err().contains("Left Button"));
    }
}
