//! Camera intrinsics as ROS calibrates them (`sensor_msgs/CameraInfo` without its header): what an
//! episode's `camera_info.json` holds and what the dataset's MCAP calibration is made from. The JSON
//! form is the field order below; it is part of the episode directory and of the dataset's content
//! hashes, so it does not change.

/// A camera's calibration: image size, distortion, and the K, R, P matrices (row-major).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct CameraIntrinsics {
    pub height: u32,
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, … (empty: none given).
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// Row-major 3×3 intrinsics: fx 0 cx / 0 fy cy / 0 0 1, pixels.
    pub k: [f64; 9],
    /// Row-major 3×3 rectification.
    pub r: [f64; 9],
    /// Row-major 3×4 projection; serde as a list.
    #[serde(with = "p_matrix")]
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl CameraIntrinsics {
    /// A pinhole camera without distortion: K from the focal lengths and principal point (pixels),
    /// R the identity, P = [K | 0].
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> CameraIntrinsics {
        CameraIntrinsics {
            height,
            width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ..Default::default()
        }
    }

    pub fn fx(&self) -> f64 {
        self.k[0]
    }
    pub fn fy(&self) -> f64 {
        self.k[4]
    }
    pub fn cx(&self) -> f64 {
        self.k[2]
    }
    pub fn cy(&self) -> f64 {
        self.k[5]
    }
}

mod p_matrix {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(p: &[f64; 12], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(p.iter())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 12], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into().map_err(|v: Vec<f64>| serde::de::Error::invalid_length(v.len(), &"12 values"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_field_order_is_frozen() {
        let c = CameraIntrinsics::pinhole(4, 2, 3.0, 3.0, 2.0, 1.0);
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.starts_with(
            r#"{"height":2,"width":4,"distortion_model":"plumb_bob","d":[0.0,0.0,0.0,0.0,0.0],"k":[3.0,"#
        ));
        assert!(s.ends_with(
            r#""binning_x":0,"binning_y":0,"roi":{"x_offset":0,"y_offset":0,"height":0,"width":0,"do_rectify":false}}"#
        ));
        let back: CameraIntrinsics = serde_json::from_str(&s).unwrap();
        assert_eq!(back, c);
        assert_eq!((c.fx(), c.fy(), c.cx(), c.cy()), (3.0, 3.0, 2.0, 1.0));
    }
}
