//! The message kinds this crate reads ([`MsgKind`]: their ROS 1 and ROS 2 type names) and their
//! `ros2msg` schema texts, as rosbag2 stores them in MCAP: the type's own fields, then each
//! dependency after a line of 80 `=` and `MSG: pkg/Name`. Comments are left out.
//!
//! The bottom layer of message handling: no other module of the crate is used here;
//! [`crate::messages`] re-exports [`MsgKind`] and decodes and encodes the messages themselves.

/// The message types this crate reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MsgKind {
    PoseStamped,
    TransformStamped,
    TfMessage,
    Image,
    CompressedImage,
    CameraInfo,
    JointState,
    Joy,
    Bool,
    Float64,
}

impl MsgKind {
    pub const ALL: [MsgKind; 10] = [
        MsgKind::PoseStamped,
        MsgKind::TransformStamped,
        MsgKind::TfMessage,
        MsgKind::Image,
        MsgKind::CompressedImage,
        MsgKind::CameraInfo,
        MsgKind::JointState,
        MsgKind::Joy,
        MsgKind::Bool,
        MsgKind::Float64,
    ];

    /// Parses `pkg/msg/Name` (ROS 2) or `pkg/Name` (ROS 1).
    pub fn from_type_name(name: &str) -> Option<Self> {
        let (pkg, ty) = match name.split('/').collect::<Vec<_>>()[..] {
            [pkg, "msg", ty] | [pkg, ty] => (pkg, ty),
            _ => return None,
        };
        Some(match (pkg, ty) {
            ("geometry_msgs", "PoseStamped") => MsgKind::PoseStamped,
            ("geometry_msgs", "TransformStamped") => MsgKind::TransformStamped,
            ("tf2_msgs", "TFMessage") | ("tf", "tfMessage") => MsgKind::TfMessage,
            ("sensor_msgs", "Image") => MsgKind::Image,
            ("sensor_msgs", "CompressedImage") => MsgKind::CompressedImage,
            ("sensor_msgs", "CameraInfo") => MsgKind::CameraInfo,
            ("sensor_msgs", "JointState") => MsgKind::JointState,
            ("sensor_msgs", "Joy") => MsgKind::Joy,
            ("std_msgs", "Bool") => MsgKind::Bool,
            ("std_msgs", "Float64") => MsgKind::Float64,
            _ => return None,
        })
    }

    /// The ROS 2 type name, `pkg/msg/Name`.
    pub fn ros2_name(self) -> &'static str {
        match self {
            MsgKind::PoseStamped => "geometry_msgs/msg/PoseStamped",
            MsgKind::TransformStamped => "geometry_msgs/msg/TransformStamped",
            MsgKind::TfMessage => "tf2_msgs/msg/TFMessage",
            MsgKind::Image => "sensor_msgs/msg/Image",
            MsgKind::CompressedImage => "sensor_msgs/msg/CompressedImage",
            MsgKind::CameraInfo => "sensor_msgs/msg/CameraInfo",
            MsgKind::JointState => "sensor_msgs/msg/JointState",
            MsgKind::Joy => "sensor_msgs/msg/Joy",
            MsgKind::Bool => "std_msgs/msg/Bool",
            MsgKind::Float64 => "std_msgs/msg/Float64",
        }
    }

    /// The `ros2msg` schema text (with its dependencies) that rosbag2 writes into MCAP.
    pub fn ros2msg_definition(self) -> String {
        ros2msg(self)
    }
}

const TIME: &str = "builtin_interfaces/Time\nint32 sec\nuint32 nanosec";
const HEADER: &str = "std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id";
const POSE: &str = "geometry_msgs/Pose\nPoint position\nQuaternion orientation";
const POINT: &str = "geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z";
const QUAT: &str = "geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1";
const TRANSFORM: &str = "geometry_msgs/Transform\nVector3 translation\nQuaternion rotation";
const VECTOR3: &str = "geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z";
const TF_STAMPED: &str =
    "geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\nTransform transform";
const ROI: &str =
    "sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify";

fn join(own: &str, deps: &[&str]) -> String {
    let mut s = own.to_string();
    for d in deps {
        s.push('\n');
        s.push_str(&"=".repeat(80));
        s.push_str("\nMSG: ");
        s.push_str(d);
    }
    s.push('\n');
    s
}

fn ros2msg(kind: MsgKind) -> String {
    match kind {
        MsgKind::PoseStamped => join("std_msgs/Header header\nPose pose", &[HEADER, TIME, POSE, POINT, QUAT]),
        MsgKind::TransformStamped => join(
            "std_msgs/Header header\nstring child_frame_id\nTransform transform",
            &[HEADER, TIME, TRANSFORM, VECTOR3, QUAT],
        ),
        MsgKind::TfMessage => {
            join("geometry_msgs/TransformStamped[] transforms", &[TF_STAMPED, HEADER, TIME, TRANSFORM, VECTOR3, QUAT])
        }
        MsgKind::Image => join(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data",
            &[HEADER, TIME],
        ),
        MsgKind::CompressedImage => join("std_msgs/Header header\nstring format\nuint8[] data", &[HEADER, TIME]),
        MsgKind::CameraInfo => join(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi",
            &[HEADER, TIME, ROI],
        ),
        MsgKind::JointState => join(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort",
            &[HEADER, TIME],
        ),
        MsgKind::Joy => join("std_msgs/Header header\nfloat32[] axes\nint32[] buttons", &[HEADER, TIME]),
        MsgKind::Bool => "bool data\n".to_string(),
        MsgKind::Float64 => "float64 data\n".to_string(),
    }
}
