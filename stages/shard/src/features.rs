//! The features of a frame row: one list that the parquet schema, the Hugging Face feature
//! metadata, dataset.json and the dataset card all come from.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use surgforge_demos::STATE_NAMES;

/// One column of the shards, as dataset.json describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FeatureSpec {
    pub name: String,
    /// `int64`, `float64`, `float32`, `string`, `image` (struct{bytes, path} with PNG bytes).
    #[schemars(extend("enum" = ["int64", "float64", "float32", "string", "image"]))]
    pub dtype: String,
    #[schemars(inner(range(min = 1)))]
    pub shape: Vec<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    pub description: String,
}

/// Units of the 16 state elements, in `STATE_NAMES` order.
pub fn state_units() -> Vec<String> {
    surgforge_contract::STATE_UNITS.iter().map(|u| u.to_string()).collect()
}

fn f(name: &str, dtype: &str, shape: &[usize], unit: Option<&str>, description: &str) -> FeatureSpec {
    FeatureSpec {
        name: name.into(),
        dtype: dtype.into(),
        shape: shape.to_vec(),
        names: None,
        unit: unit.map(str::to_string),
        description: description.into(),
    }
}

/// The names of `observation.camera_pose`'s seven values.
pub const CAMERA_POSE_NAMES: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];

/// The column of the camera (endoscope) pose, in datasets whose episodes record one.
pub const CAMERA_POSE: &str = "observation.camera_pose";

/// Every column, in file order; `observation.camera_pose` last, only when `camera_pose` (a dataset
/// with at least one episode that records the camera's pose).
pub fn frame_features(camera_pose: bool) -> Vec<FeatureSpec> {
    let names: Vec<String> = STATE_NAMES.iter().map(|s| s.to_string()).collect();
    let mut v = vec![
        f("index", "int64", &[1], None, "frame id, unique in the dataset and stable across versions"),
        f("episode_index", "int64", &[1], None, "episode id number, unique in the dataset and stable across versions"),
        f("frame_index", "int64", &[1], None, "frame number within the episode, from 0"),
        f("timestamp", "float64", &[1], Some("s"), "seconds since the episode's first frame (camera clock)"),
        f("timestamp_ns", "int64", &[1], Some("ns"), "camera clock"),
        f("episode_id", "string", &[1], None, "episode name (recording stem)"),
        f("patient_id", "string", &[1], None, "patient"),
        f("scene_id", "string", &[1], None, "simulation scene of the patient"),
        f("split", "string", &[1], None, "train, validation or test (patient-level)"),
        f("observation.image", "image", &[3], None, "colour frame, 8-bit RGB PNG (height × width × 3)"),
        f(
            "observation.depth",
            "image",
            &[1],
            Some("mm"),
            "depth frame, 16-bit grey PNG, millimetres, 0 = no return; null without depth",
        ),
        FeatureSpec {
            names: Some(names.clone()),
            ..f(
                "observation.state",
                "float32",
                &[16],
                Some("mm, quaternion xyzw, 0/1, rad"),
                "tool state at this frame, scene frame",
            )
        },
        FeatureSpec {
            names: Some(names),
            ..f(
                "action",
                "float32",
                &[16],
                Some("mm, quaternion xyzw, 0/1, rad"),
                "the next frame's state (the last frame holds)",
            )
        },
    ];
    for (n, u) in STATE_NAMES.iter().zip(state_units()) {
        v.push(f(&format!("observation.state.{n}"), "float32", &[1], Some(&u), &format!("observation.state[{n}]")));
    }
    if camera_pose {
        v.push(FeatureSpec {
            names: Some(CAMERA_POSE_NAMES.iter().map(|s| s.to_string()).collect()),
            ..f(
                CAMERA_POSE,
                "float64",
                &[7],
                Some("mm, quaternion xyzw"),
                "the camera's (endoscope's) optical frame in the scene frame at this frame; null for episodes that record none",
            )
        });
    }
    v
}

/// Whether a dataset's feature list (dataset.json's) holds `observation.camera_pose`.
pub fn has_camera_pose(features: &[FeatureSpec]) -> bool {
    features.iter().any(|f| f.name == CAMERA_POSE)
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// The `huggingface` key-value metadata: `{"info": {"features": …}}` in column order, so that
/// `datasets` reads the image structs as `Image` and the fixed lists as length-16 sequences.
pub fn huggingface_metadata(camera_pose: bool) -> String {
    let value = |dtype: &str| format!(r#"{{"dtype":{},"_type":"Value"}}"#, json_str(dtype));
    let entries: Vec<String> = frame_features(camera_pose)
        .iter()
        .map(|spec| {
            let t = match (spec.dtype.as_str(), spec.shape.as_slice()) {
                ("image", _) => r#"{"_type":"Image"}"#.to_string(),
                (d, [n]) if spec.names.is_some() => {
                    format!(r#"{{"feature":{},"length":{n},"_type":"Sequence"}}"#, value(d))
                }
                (d, _) => value(d),
            };
            format!("{}:{}", json_str(&spec.name), t)
        })
        .collect();
    format!(r#"{{"info":{{"features":{{{}}}}}}}"#, entries.join(","))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hf_metadata_is_json_in_column_order() {
        let v: serde_json::Value = serde_json::from_str(&huggingface_metadata(false)).unwrap();
        let feats = v["info"]["features"].as_object().unwrap();
        assert_eq!(feats.len(), 13 + 16);
        assert_eq!(feats["observation.image"]["_type"], "Image");
        assert_eq!(feats["observation.state"]["length"], 16);
        let with: serde_json::Value = serde_json::from_str(&huggingface_metadata(true)).unwrap();
        assert_eq!(with["info"]["features"][CAMERA_POSE]["length"], 7);
        assert_eq!(with["info"]["features"][CAMERA_POSE]["feature"]["dtype"], "float64");
        let s = huggingface_metadata(false);
        assert!(s.find("\"index\"").unwrap() < s.find("\"action\"").unwrap());
        assert_eq!(state_units()[3], "quaternion");
        assert_eq!(state_units()[15], "rad");
        assert_eq!(state_units()[14], "0/1");
    }
}
