//! `meta/info.json` of a LeRobot v3.0 dataset, as `lerobot` 0.4 writes and reads it (the one owner of
//! the format's metadata: `lerobot` reads folders with it, `surgforge-export` writes them)
//! (`lerobot/datasets/utils.py`: `create_empty_dataset_info`, `DEFAULT_FEATURES`, the path templates).

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The layout version this crate writes and reads.
pub const CODEBASE_VERSION: &str = "v3.0";
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
pub const INFO_PATH: &str = "meta/info.json";
pub const STATS_PATH: &str = "meta/stats.json";
pub const TASKS_PATH: &str = "meta/tasks.parquet";

/// `data/chunk-XXX/file-YYY.parquet` (and the episodes metadata, under `meta/episodes/`).
pub fn data_file(chunk: u64, file: u64) -> String {
    format!("data/chunk-{chunk:03}/file-{file:03}.parquet")
}

pub fn episodes_file(chunk: u64, file: u64) -> String {
    format!("meta/episodes/chunk-{chunk:03}/file-{file:03}.parquet")
}

pub fn video_file(key: &str, chunk: u64, file: u64) -> String {
    format!("videos/{key}/chunk-{chunk:03}/file-{file:03}.mp4")
}

/// A map that keeps its insertion order (info.json's `features` and `splits` are read by position by
/// nobody, but people read them: columns in file order, splits train → validation → test).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Ordered<V>(pub Vec<(String, V)>);

impl<V> Ordered<V> {
    pub fn get(&self, key: &str) -> Option<&V> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(k, _)| k.as_str())
    }
}

impl<V: Serialize> Serialize for Ordered<V> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

impl<'de, V: Deserialize<'de>> Deserialize<'de> for Ordered<V> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V2<V>(std::marker::PhantomData<V>);
        impl<'de, V: Deserialize<'de>> Visitor<'de> for V2<V> {
            type Value = Ordered<V>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> Result<Ordered<V>, A::Error> {
                let mut v = vec![];
                while let Some((k, x)) = a.next_entry()? {
                    v.push((k, x));
                }
                Ok(Ordered(v))
            }
        }
        d.deserialize_map(V2(std::marker::PhantomData))
    }
}

/// One feature: dtype, shape and names (`names` is written as `null` when absent, as LeRobot does).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub names: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    /// Video features: how they were encoded (`video.height`, `video.codec`, … as LeRobot probes
    /// them; depth maps add the quantiser, as LeRobot 0.6 does).
    pub info: Option<Ordered<serde_json::Value>>,
}

impl Feature {
    pub fn scalar(dtype: &str) -> Feature {
        Feature { dtype: dtype.into(), shape: vec![1], names: None, info: None }
    }
    pub fn is_visual(&self) -> bool {
        self.dtype == "image" || self.dtype == "video"
    }
}

/// meta/info.json, keys in LeRobot's order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    pub chunks_size: u64,
    pub data_files_size_in_mb: u64,
    pub video_files_size_in_mb: u64,
    pub fps: u32,
    /// Split name → `"start:end"` episode range.
    pub splits: Ordered<String>,
    pub data_path: String,
    pub video_path: Option<String>,
    pub features: Ordered<Feature>,
    /// Where the export came from (LeRobot ignores keys it does not know).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surgforge: Option<serde_json::Value>,
}

impl Info {
    /// Episode range `start..end` of a `splits` entry.
    pub fn split_range(&self, name: &str) -> Option<std::ops::Range<u64>> {
        let (a, b) = self.splits.get(name)?.split_once(':')?;
        Some(a.parse().ok()?..b.parse().ok()?)
    }
}

/// LeRobot's five default features, in its order.
pub fn default_features() -> Vec<(String, Feature)> {
    vec![
        ("timestamp".into(), Feature::scalar("float32")),
        ("frame_index".into(), Feature::scalar("int64")),
        ("episode_index".into(), Feature::scalar("int64")),
        ("index".into(), Feature::scalar("int64")),
        ("task_index".into(), Feature::scalar("int64")),
    ]
}

/// JSON indented by four spaces, as Python's `json.dump(indent=4)` writes LeRobot's metadata, with a
/// trailing newline.
pub fn to_json4<T: Serialize>(v: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    // Plain data: serializing to memory cannot fail.
    let _ = v.serialize(&mut ser);
    out.push(b'\n');
    out
}

/// LeRobot 0.6's 12-bit depth quantiser (`quantize_depth` / `dequantize_depth`), for millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthQuantizer {
    pub min_mm: f64,
    pub max_mm: f64,
    pub shift_mm: f64,
    pub use_log: bool,
}

pub const DEPTH_QMAX: f64 = 4095.0;

impl DepthQuantizer {
    /// The quantiser a depth video's `features.<key>.info` describes (`video.depth_min`,
    /// `video.depth_max`, `video.shift` in metres, `video.use_log`), as LeRobot 0.6 writes it.
    pub fn from_info(info: &Ordered<serde_json::Value>) -> Option<DepthQuantizer> {
        let f = |k: &str| info.get(k).and_then(|v| v.as_f64());
        Some(DepthQuantizer {
            min_mm: f("video.depth_min")? * 1000.0,
            max_mm: f("video.depth_max")? * 1000.0,
            shift_mm: f("video.shift")? * 1000.0,
            use_log: info.get("video.use_log").and_then(|v| v.as_bool()).unwrap_or(true),
        })
    }

    fn norm(&self, d: f64) -> f64 {
        if self.use_log {
            let lo = (self.min_mm + self.shift_mm).ln();
            ((d + self.shift_mm).ln() - lo) / ((self.max_mm + self.shift_mm).ln() - lo)
        } else {
            (d - self.min_mm) / (self.max_mm - self.min_mm)
        }
    }

    /// `clip(rint(norm(d) * 4095), 0, 4095)`.
    pub fn quantize(&self, mm: u16) -> u16 {
        let d = (mm as f64).clamp(self.min_mm, self.max_mm);
        (self.norm(d) * DEPTH_QMAX).round_ties_even().clamp(0.0, DEPTH_QMAX) as u16
    }

    /// The depth (mm) a code stands for, clamped to `[min, max]`.
    pub fn dequantize(&self, q: u16) -> f64 {
        let n = q as f64 / DEPTH_QMAX;
        let d = if self.use_log {
            let lo = (self.min_mm + self.shift_mm).ln();
            (n * ((self.max_mm + self.shift_mm).ln() - lo) + lo).exp() - self.shift_mm
        } else {
            self.min_mm + n * (self.max_mm - self.min_mm)
        };
        d.clamp(self.min_mm, self.max_mm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn info_round_trips_in_order() {
        let info = Info {
            codebase_version: CODEBASE_VERSION.into(),
            robot_type: None,
            total_episodes: 3,
            total_frames: 30,
            total_tasks: 1,
            chunks_size: 1000,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: 30,
            splits: Ordered(vec![("train".into(), "0:2".into()), ("test".into(), "2:3".into())]),
            data_path: DATA_PATH.into(),
            video_path: None,
            features: Ordered(default_features()),
            surgforge: None,
        };
        let text = String::from_utf8(to_json4(&info)).unwrap();
        assert!(text.contains("\n    \"codebase_version\": \"v3.0\""), "{text}");
        assert!(text.contains("\"names\": null"));
        assert!(text.contains("\"video_path\": null"));
        assert!(text.find("\"train\"").unwrap() < text.find("\"test\"").unwrap());
        let back: Info = serde_json::from_str(&text).unwrap();
        assert_eq!(back, info);
        assert_eq!(back.split_range("test"), Some(2..3));
        assert_eq!(data_file(0, 12), "data/chunk-000/file-012.parquet");
        assert_eq!(
            video_file("observation.images.color", 1, 0),
            "videos/observation.images.color/chunk-001/file-000.mp4"
        );
    }
}
