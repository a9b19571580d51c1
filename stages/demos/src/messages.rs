//! The ROS message types a demonstration uses, decoded from (and encoded to) CDR or ROS 1 bytes.
//!
//! Pure functions over byte slices: [`decode`] takes a type name as ROS 2 (`geometry_msgs/msg/
//! PoseStamped`) or ROS 1 (`geometry_msgs/PoseStamped`) spells it. ROS 2 and ROS 1 lay these
//! types out with the same fields in the same order; they differ only in the wire rules of
//! [`crate::wire`] and in `Header.seq`, which exists only in ROS 1 (0 here for ROS 2).

pub use crate::definitions::MsgKind;
use crate::error::DecodeError;
use crate::wire::{WireFormat, WireReader};
use crate::wire_write::WireWriter;

type R<T> = Result<T, DecodeError>;

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// ROS 1 only; 0 for ROS 2.
    pub seq: u32,
    /// Nanoseconds since the epoch of the recording's clock.
    pub stamp_ns: i64,
    pub frame_id: String,
}

/// `geometry_msgs/Pose`: position (recording units, metres in ROS) and quaternion x, y, z, w.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/TransformStamped`; the transform is stored as a [`Pose`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Pose,
}

/// `tf2_msgs/TFMessage` (ROS 1: `tf2_msgs/TFMessage` or `tf/tfMessage`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/Image`, raw bytes as sent; see [`crate::pixels`] for conversions.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    /// Bytes per row (rows may be padded).
    pub step: u32,
    pub data: Vec<u8>,
}

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompressedImage {
    pub header: Header,
    /// `jpeg`, `png`, or the image_transport forms such as `rgb8; jpeg compressed bgr8` and
    /// `16UC1; compressedDepth png`.
    pub format: String,
    pub data: Vec<u8>,
}

/// A `sensor_msgs/Image` borrowed from its serialized bytes (no copy of the pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageView<'a> {
    pub stamp_ns: i64,
    pub height: u32,
    pub width: u32,
    pub encoding: &'a str,
    pub is_bigendian: bool,
    /// Bytes per row (rows may be padded).
    pub step: u32,
    pub data: &'a [u8],
}

/// A `sensor_msgs/CompressedImage` borrowed from its serialized bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompressedImageView<'a> {
    pub stamp_ns: i64,
    /// See [`CompressedImage::format`].
    pub format: &'a str,
    pub data: &'a [u8],
}

/// An image message of either kind, borrowed; see [`decode_image_view`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ImageMessageView<'a> {
    Raw(ImageView<'a>),
    Compressed(CompressedImageView<'a>),
}

impl ImageMessageView<'_> {
    pub fn stamp_ns(&self) -> i64 {
        match self {
            ImageMessageView::Raw(v) => v.stamp_ns,
            ImageMessageView::Compressed(v) => v.stamp_ns,
        }
    }
}

impl Image {
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            stamp_ns: self.header.stamp_ns,
            height: self.height,
            width: self.width,
            encoding: &self.encoding,
            is_bigendian: self.is_bigendian,
            step: self.step,
            data: &self.data,
        }
    }
}

impl CompressedImage {
    pub fn view(&self) -> CompressedImageView<'_> {
        CompressedImageView { stamp_ns: self.header.stamp_ns, format: &self.format, data: &self.data }
    }
}

/// Decodes an `Image` or `CompressedImage` without copying its data; `None` for other kinds.
/// The header's `frame_id` (and ROS 1 `seq`) are checked and skipped.
pub fn decode_image_view(kind: MsgKind, format: WireFormat, bytes: &[u8]) -> R<Option<ImageMessageView<'_>>> {
    let mut r = WireReader::new(format, bytes)?;
    let r = &mut r;
    let mut stamp = || -> R<i64> {
        if r.format() == WireFormat::Ros1 {
            r.u32("header.seq")?;
        }
        let t = r.time_ns("header.stamp")?;
        r.str_ref("header.frame_id")?;
        Ok(t)
    };
    Ok(Some(match kind {
        MsgKind::Image => {
            let stamp_ns = stamp()?;
            ImageMessageView::Raw(ImageView {
                stamp_ns,
                height: r.u32("height")?,
                width: r.u32("width")?,
                encoding: r.str_ref("encoding")?,
                is_bigendian: r.bool("is_bigendian")?,
                step: r.u32("step")?,
                data: r.bytes("data")?,
            })
        }
        MsgKind::CompressedImage => {
            let stamp_ns = stamp()?;
            ImageMessageView::Compressed(CompressedImageView {
                stamp_ns,
                format: r.str_ref("format")?,
                data: r.bytes("data")?,
            })
        }
        _ => return Ok(None),
    }))
}

/// `sensor_msgs/RegionOfInterest`.
pub use surgforge_contract::RegionOfInterest;

/// `sensor_msgs/CameraInfo` (ROS 1 names the matrices D, K, R, P): the header and the calibration,
/// which is the contract's [`CameraIntrinsics`](surgforge_contract::CameraIntrinsics) (what episodes
/// and datasets keep).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    pub header: Header,
    pub calibration: surgforge_contract::CameraIntrinsics,
}

impl CameraInfo {
    /// The calibration without the header.
    pub fn intrinsics(&self) -> surgforge_contract::CameraIntrinsics {
        self.calibration.clone()
    }
}

/// `sensor_msgs/JointState`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// `sensor_msgs/Joy`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Joy {
    pub header: Header,
    pub axes: Vec<f32>,
    pub buttons: Vec<i32>,
}

/// One decoded message.
#[derive(Debug, Clone, PartialEq)]
pub enum RosMessage {
    PoseStamped(PoseStamped),
    TransformStamped(TransformStamped),
    TfMessage(TfMessage),
    Image(Image),
    CompressedImage(CompressedImage),
    /// Boxed: three matrices make it the largest by far.
    CameraInfo(Box<CameraInfo>),
    JointState(JointState),
    Joy(Joy),
    Bool(bool),
    Float64(f64),
}

impl RosMessage {
    pub fn kind(&self) -> MsgKind {
        match self {
            RosMessage::PoseStamped(_) => MsgKind::PoseStamped,
            RosMessage::TransformStamped(_) => MsgKind::TransformStamped,
            RosMessage::TfMessage(_) => MsgKind::TfMessage,
            RosMessage::Image(_) => MsgKind::Image,
            RosMessage::CompressedImage(_) => MsgKind::CompressedImage,
            RosMessage::CameraInfo(_) => MsgKind::CameraInfo,
            RosMessage::JointState(_) => MsgKind::JointState,
            RosMessage::Joy(_) => MsgKind::Joy,
            RosMessage::Bool(_) => MsgKind::Bool,
            RosMessage::Float64(_) => MsgKind::Float64,
        }
    }

    /// The header stamp, for the types that have a header.
    pub fn stamp_ns(&self) -> Option<i64> {
        Some(match self {
            RosMessage::PoseStamped(m) => m.header.stamp_ns,
            RosMessage::TransformStamped(m) => m.header.stamp_ns,
            RosMessage::TfMessage(m) => m.transforms.first()?.header.stamp_ns,
            RosMessage::Image(m) => m.header.stamp_ns,
            RosMessage::CompressedImage(m) => m.header.stamp_ns,
            RosMessage::CameraInfo(m) => m.header.stamp_ns,
            RosMessage::JointState(m) => m.header.stamp_ns,
            RosMessage::Joy(m) => m.header.stamp_ns,
            RosMessage::Bool(_) | RosMessage::Float64(_) => return None,
        })
    }
}

/// Decodes one message of type `type_name` from `bytes` in `format`.
pub fn decode(type_name: &str, format: WireFormat, bytes: &[u8]) -> R<RosMessage> {
    let kind = MsgKind::from_type_name(type_name).ok_or_else(|| DecodeError::UnsupportedType(type_name.to_string()))?;
    decode_kind(kind, format, bytes)
}

/// Decodes one message of a known kind.
pub fn decode_kind(kind: MsgKind, format: WireFormat, bytes: &[u8]) -> R<RosMessage> {
    let mut r = WireReader::new(format, bytes)?;
    let r = &mut r;
    Ok(match kind {
        MsgKind::PoseStamped => RosMessage::PoseStamped(PoseStamped { header: header(r)?, pose: pose(r)? }),
        MsgKind::TransformStamped => RosMessage::TransformStamped(transform_stamped(r)?),
        MsgKind::TfMessage => {
            let n = r.seq_len("transforms", 4)?;
            let transforms = (0..n).map(|_| transform_stamped(r)).collect::<R<_>>()?;
            RosMessage::TfMessage(TfMessage { transforms })
        }
        MsgKind::Image => RosMessage::Image(Image {
            header: header(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.bool("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        }),
        MsgKind::CompressedImage => RosMessage::CompressedImage(CompressedImage {
            header: header(r)?,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        }),
        MsgKind::CameraInfo => RosMessage::CameraInfo(Box::new(CameraInfo {
            header: header(r)?,
            calibration: surgforge_contract::CameraIntrinsics {
                height: r.u32("height")?,
                width: r.u32("width")?,
                distortion_model: r.string("distortion_model")?,
                d: r.f64_seq("d")?,
                k: r.f64_array("k")?,
                r: r.f64_array("r")?,
                p: r.f64_array("p")?,
                binning_x: r.u32("binning_x")?,
                binning_y: r.u32("binning_y")?,
                roi: RegionOfInterest {
                    x_offset: r.u32("roi.x_offset")?,
                    y_offset: r.u32("roi.y_offset")?,
                    height: r.u32("roi.height")?,
                    width: r.u32("roi.width")?,
                    do_rectify: r.bool("roi.do_rectify")?,
                },
            },
        })),
        MsgKind::JointState => RosMessage::JointState(JointState {
            header: header(r)?,
            name: r.string_seq("name")?,
            position: r.f64_seq("position")?,
            velocity: r.f64_seq("velocity")?,
            effort: r.f64_seq("effort")?,
        }),
        MsgKind::Joy => {
            RosMessage::Joy(Joy { header: header(r)?, axes: r.f32_seq("axes")?, buttons: r.i32_seq("buttons")? })
        }
        MsgKind::Bool => RosMessage::Bool(r.bool("data")?),
        MsgKind::Float64 => RosMessage::Float64(r.f64("data")?),
    })
}

fn header(r: &mut WireReader<'_>) -> R<Header> {
    let seq = match r.format() {
        WireFormat::Ros1 => r.u32("header.seq")?,
        WireFormat::Cdr => 0,
    };
    Ok(Header { seq, stamp_ns: r.time_ns("header.stamp")?, frame_id: r.string("header.frame_id")? })
}

fn pose(r: &mut WireReader<'_>) -> R<Pose> {
    Ok(Pose { position: r.f64_array("pose.position")?, orientation: r.f64_array("pose.orientation")? })
}

fn transform_stamped(r: &mut WireReader<'_>) -> R<TransformStamped> {
    Ok(TransformStamped {
        header: header(r)?,
        child_frame_id: r.string("child_frame_id")?,
        transform: Pose {
            position: r.f64_array("transform.translation")?,
            orientation: r.f64_array("transform.rotation")?,
        },
    })
}

/// Serializes `msg` in `format` (CDR: little endian).
pub fn encode(msg: &RosMessage, format: WireFormat) -> Vec<u8> {
    let mut w = WireWriter::new(format);
    let w_ = &mut w;
    match msg {
        RosMessage::PoseStamped(m) => {
            write_header(w_, &m.header);
            write_pose(w_, &m.pose);
        }
        RosMessage::TransformStamped(m) => write_transform_stamped(w_, m),
        RosMessage::TfMessage(m) => {
            w_.u32(m.transforms.len() as u32);
            m.transforms.iter().for_each(|t| write_transform_stamped(w_, t));
        }
        RosMessage::Image(m) => {
            write_header(w_, &m.header);
            w_.u32(m.height);
            w_.u32(m.width);
            w_.string(&m.encoding);
            w_.bool(m.is_bigendian);
            w_.u32(m.step);
            w_.bytes(&m.data);
        }
        RosMessage::CompressedImage(m) => {
            write_header(w_, &m.header);
            w_.string(&m.format);
            w_.bytes(&m.data);
        }
        RosMessage::CameraInfo(info) => {
            write_header(w_, &info.header);
            let m = &info.calibration;
            w_.u32(m.height);
            w_.u32(m.width);
            w_.string(&m.distortion_model);
            w_.f64_seq(&m.d);
            w_.f64_array(&m.k);
            w_.f64_array(&m.r);
            w_.f64_array(&m.p);
            w_.u32(m.binning_x);
            w_.u32(m.binning_y);
            w_.u32(m.roi.x_offset);
            w_.u32(m.roi.y_offset);
            w_.u32(m.roi.height);
            w_.u32(m.roi.width);
            w_.bool(m.roi.do_rectify);
        }
        RosMessage::JointState(m) => {
            write_header(w_, &m.header);
            w_.string_seq(&m.name);
            w_.f64_seq(&m.position);
            w_.f64_seq(&m.velocity);
            w_.f64_seq(&m.effort);
        }
        RosMessage::Joy(m) => {
            write_header(w_, &m.header);
            w_.f32_seq(&m.axes);
            w_.i32_seq(&m.buttons);
        }
        RosMessage::Bool(b) => w_.bool(*b),
        RosMessage::Float64(v) => w_.f64(*v),
    }
    w.into_bytes()
}

fn write_header(w: &mut WireWriter, h: &Header) {
    if w.format() == WireFormat::Ros1 {
        w.u32(h.seq);
    }
    w.time_ns(h.stamp_ns);
    w.string(&h.frame_id);
}

fn write_pose(w: &mut WireWriter, p: &Pose) {
    w.f64_array(&p.position);
    w.f64_array(&p.orientation);
}

fn write_transform_stamped(w: &mut WireWriter, t: &TransformStamped) {
    write_header(w, &t.header);
    w.string(&t.child_frame_id);
    write_pose(w, &t.transform);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(stamp_ns: i64, frame: &str) -> Header {
        Header { seq: 0, stamp_ns, frame_id: frame.into() }
    }

    /// A PoseStamped laid out by hand, byte by byte, as rclcpp writes it (LE).
    #[test]
    fn pose_stamped_cdr_by_hand() {
        let mut b = vec![0u8, 1, 0, 0];
        b.extend(3i32.to_le_bytes()); // sec
        b.extend(500u32.to_le_bytes()); // nanosec
        b.extend(4u32.to_le_bytes());
        b.extend(b"map\0"); // rel offset 12..16
        // position at rel 16 (already 8-aligned)
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend(v.to_le_bytes());
        }
        let m = decode("geometry_msgs/msg/PoseStamped", WireFormat::Cdr, &b).unwrap();
        let RosMessage::PoseStamped(p) = m else { panic!() };
        assert_eq!(p.header, hdr(3_000_000_500, "map"));
        assert_eq!(p.pose.position, [1.0, 2.0, 3.0]);
        assert_eq!(p.pose.orientation, [0.0, 0.0, 0.0, 1.0]);
    }

    /// With a 2-character frame id the pose needs 4 bytes of padding before it.
    #[test]
    fn pose_stamped_cdr_padding_before_doubles() {
        let mut b = vec![0u8, 1, 0, 0];
        b.extend(0i32.to_le_bytes());
        b.extend(0u32.to_le_bytes());
        b.extend(2u32.to_le_bytes());
        b.extend(b"a\0"); // rel 14
        b.extend([0u8; 2]); // pad to 16
        for v in [0.5f64, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend(v.to_le_bytes());
        }
        let RosMessage::PoseStamped(p) = decode("geometry_msgs/PoseStamped", WireFormat::Cdr, &b).unwrap() else {
            panic!()
        };
        assert_eq!(p.pose.position[0], 0.5);
        // Our writer produces the same bytes.
        assert_eq!(encode(&RosMessage::PoseStamped(p), WireFormat::Cdr), b);
    }

    #[test]
    fn big_endian_cdr_image() {
        let mut b = vec![0u8, 0, 0, 0];
        b.extend(1i32.to_be_bytes());
        b.extend(2u32.to_be_bytes());
        b.extend(1u32.to_be_bytes());
        b.extend(b"\0"); // ""
        b.extend([0u8; 3]);
        b.extend(1u32.to_be_bytes()); // height
        b.extend(2u32.to_be_bytes()); // width
        b.extend(5u32.to_be_bytes());
        b.extend(b"mono8\0"); // rel 28+6=34
        b.push(0); // is_bigendian at 34
        b.push(0); // pad to 36
        b.extend(2u32.to_be_bytes()); // step
        b.extend(2u32.to_be_bytes());
        b.extend([10u8, 20]);
        let RosMessage::Image(img) = decode("sensor_msgs/msg/Image", WireFormat::Cdr, &b).unwrap() else { panic!() };
        assert_eq!(img.header.stamp_ns, 1_000_000_002);
        assert_eq!((img.width, img.height, img.step), (2, 1, 2));
        assert_eq!(img.encoding, "mono8");
        assert_eq!(img.data, vec![10, 20]);
    }

    fn samples() -> Vec<RosMessage> {
        let tf = TransformStamped {
            header: hdr(7, "world"),
            child_frame_id: "tool".into(),
            transform: Pose {
                position: [0.1, 0.2, 0.3],
                orientation: [0.0, 0.0, std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2],
            },
        };
        vec![
            RosMessage::PoseStamped(PoseStamped {
                header: hdr(-5, "f"),
                pose: Pose { position: [1.0, -2.0, 3.5], orientation: [0.1, 0.2, 0.3, 0.9] },
            }),
            RosMessage::TransformStamped(tf.clone()),
            RosMessage::TfMessage(TfMessage { transforms: vec![tf.clone(), tf] }),
            RosMessage::Image(Image {
                header: hdr(1, "cam"),
                height: 2,
                width: 3,
                encoding: "rgb8".into(),
                is_bigendian: false,
                step: 9,
                data: (0..18).collect(),
            }),
            RosMessage::CompressedImage(CompressedImage {
                header: hdr(2, "cam"),
                format: "png".into(),
                data: vec![1, 2, 3],
            }),
            RosMessage::CameraInfo(Box::new(CameraInfo {
                header: hdr(3, "cam"),
                calibration: surgforge_contract::CameraIntrinsics {
                    height: 480,
                    width: 640,
                    distortion_model: "plumb_bob".into(),
                    d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
                    k: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                    binning_x: 1,
                    binning_y: 1,
                    roi: RegionOfInterest { x_offset: 1, y_offset: 2, height: 3, width: 4, do_rectify: true },
                },
            })),
            RosMessage::JointState(JointState {
                header: hdr(4, ""),
                name: vec!["jaw".into()],
                position: vec![0.25],
                velocity: vec![],
                effort: vec![1.0],
            }),
            RosMessage::Joy(Joy { header: hdr(5, ""), axes: vec![0.5], buttons: vec![1, 0] }),
            RosMessage::Bool(true),
            RosMessage::Float64(-0.125),
        ]
    }

    #[test]
    fn every_type_round_trips_in_both_formats() {
        for format in [WireFormat::Cdr, WireFormat::Ros1] {
            for mut m in samples() {
                let bytes = encode(&m, format);
                let name = m.kind().ros2_name();
                let back = decode(name, format, &bytes).unwrap();
                if format == WireFormat::Ros1 {
                    // ROS 1 time is unsigned: -5 ns cannot be written.
                    if let RosMessage::PoseStamped(p) = &mut m {
                        p.header.stamp_ns = 0;
                    }
                }
                assert_eq!(back, m, "{name} {format:?}");
            }
        }
    }

    #[test]
    fn every_truncation_is_an_error_never_a_panic() {
        for format in [WireFormat::Cdr, WireFormat::Ros1] {
            for m in samples() {
                let bytes = encode(&m, format);
                for cut in 0..bytes.len() {
                    let r = decode_kind(m.kind(), format, &bytes[..cut]);
                    // Bool/Float64 need their last byte; every other type too.
                    assert!(r.is_err(), "{:?} cut at {cut} of {}", m.kind(), bytes.len());
                }
            }
        }
    }

    #[test]
    fn lying_lengths_are_refused_before_allocating() {
        for format in [WireFormat::Cdr, WireFormat::Ros1] {
            for m in samples() {
                let bytes = encode(&m, format);
                let mut refused = 0;
                for at in 0..bytes.len().saturating_sub(3) {
                    let mut b = bytes.clone();
                    b[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
                    let _ = decode_image_view(m.kind(), format, &b);
                    if let Err(DecodeError::Truncated { needed, .. }) = decode_kind(m.kind(), format, &b) {
                        refused += usize::from(needed >= u32::MAX as usize);
                    }
                }
                let has_lengths = !matches!(m.kind(), MsgKind::Bool | MsgKind::Float64);
                assert_eq!(refused > 0, has_lengths, "{:?} {format:?}", m.kind());
            }
        }
    }

    #[test]
    fn ros1_header_has_seq() {
        let m = RosMessage::PoseStamped(PoseStamped {
            header: Header { seq: 42, stamp_ns: 9, frame_id: "x".into() },
            pose: Pose::default(),
        });
        let b = encode(&m, WireFormat::Ros1);
        assert_eq!(&b[..4], &42u32.to_le_bytes());
        assert_eq!(b.len(), 4 + 8 + 4 + 1 + 56);
    }

    #[test]
    fn type_names() {
        assert_eq!(MsgKind::from_type_name("tf/tfMessage"), Some(MsgKind::TfMessage));
        assert_eq!(MsgKind::from_type_name("std_msgs/msg/Bool"), Some(MsgKind::Bool));
        assert_eq!(MsgKind::from_type_name("std_msgs/msg/String"), None);
        assert!(matches!(
            decode("nav_msgs/msg/Odometry", WireFormat::Cdr, &[0, 1, 0, 0]),
            Err(DecodeError::UnsupportedType(_))
        ));
        for k in MsgKind::ALL {
            assert_eq!(MsgKind::from_type_name(k.ros2_name()), Some(k));
        }
    }
}
