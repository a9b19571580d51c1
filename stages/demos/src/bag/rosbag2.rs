//! rosbag2 directories: `metadata.yaml` names the storage plugin and the files, in order. This module
//! owns the file: [`Rosbag2Metadata`] is its typed form (rosbag2's `BagMetadata`, format version 9, as
//! `ros2 bag` and rosbags write it), read and written through a YAML crate (serde_norway, the
//! maintained fork of serde_yaml). A directory without it is read as its `*.mcap` files in name order
//! (or, when it has none, its `*.db3` files).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DemoError, Result, io_err};

/// `metadata.yaml`: one top-level key around the bag's description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rosbag2Document {
    pub rosbag2_bagfile_information: Rosbag2Metadata,
}

/// rosbag2's `BagMetadata`. Readers need `storage_identifier`, `relative_file_paths` and the
/// compression fields; the rest is optional on reading (older format versions lack some of it).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Rosbag2Metadata {
    #[serde(default)]
    pub version: u32,
    pub storage_identifier: String,
    #[serde(default)]
    pub duration: Nanoseconds,
    #[serde(default)]
    pub starting_time: NanosecondsSinceEpoch,
    #[serde(default)]
    pub message_count: u64,
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicWithCount>,
    /// `""` or e.g. `zstd`.
    #[serde(default)]
    pub compression_format: String,
    /// `""`, `FILE`, `MESSAGE` (rosbag2 compression outside the storage; not supported).
    #[serde(default)]
    pub compression_mode: String,
    #[serde(default)]
    pub relative_file_paths: Vec<String>,
    #[serde(default)]
    pub files: Vec<FileInformation>,
    #[serde(default)]
    pub custom_data: Option<std::collections::BTreeMap<String, String>>,
    #[serde(default)]
    pub ros_distro: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Nanoseconds {
    pub nanoseconds: i64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct NanosecondsSinceEpoch {
    pub nanoseconds_since_epoch: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicWithCount {
    pub topic_metadata: TopicMetadata,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub serialization_format: String,
    /// rosbag2 writes QoS profiles as a YAML string or a list, depending on the version.
    #[serde(default)]
    pub offered_qos_profiles: serde_norway::Value,
    #[serde(default)]
    pub type_description_hash: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileInformation {
    pub path: String,
    pub starting_time: NanosecondsSinceEpoch,
    pub duration: Nanoseconds,
    pub message_count: u64,
}

impl Rosbag2Metadata {
    /// The metadata of a bag of one uncompressed-container MCAP file (`file_name`, CDR) holding
    /// `topics` (name, ROS 2 type, message count) in this order, from `start_ns` to `end_ns`, as
    /// rosbag2 (format version 9) writes it.
    pub fn single_mcap(file_name: &str, topics: &[(&str, &str, u64)], start_ns: i64, end_ns: i64) -> Rosbag2Metadata {
        let total: u64 = topics.iter().map(|t| t.2).sum();
        let duration = Nanoseconds { nanoseconds: end_ns - start_ns };
        let starting_time = NanosecondsSinceEpoch { nanoseconds_since_epoch: start_ns };
        Rosbag2Metadata {
            version: 9,
            storage_identifier: "mcap".into(),
            duration,
            starting_time,
            message_count: total,
            topics_with_message_count: topics
                .iter()
                .map(|(topic, ty, count)| TopicWithCount {
                    topic_metadata: TopicMetadata {
                        name: topic.to_string(),
                        type_name: ty.to_string(),
                        serialization_format: "cdr".into(),
                        offered_qos_profiles: serde_norway::Value::Sequence(Vec::new()),
                        type_description_hash: String::new(),
                    },
                    message_count: *count,
                })
                .collect(),
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![file_name.to_string()],
            files: vec![FileInformation { path: file_name.to_string(), starting_time, duration, message_count: total }],
            custom_data: None,
            ros_distro: String::new(),
        }
    }

    /// The text of `metadata.yaml`.
    pub fn to_yaml(&self) -> String {
        let doc = Rosbag2Document { rosbag2_bagfile_information: self.clone() };
        // Plain structs of strings and numbers always serialize.
        serde_norway::to_string(&doc).unwrap_or_default()
    }
}

/// Parses the text of a `metadata.yaml`.
pub fn parse_metadata_yaml(text: &str) -> std::result::Result<Rosbag2Metadata, String> {
    serde_norway::from_str::<Rosbag2Document>(text).map(|d| d.rosbag2_bagfile_information).map_err(|e| e.to_string())
}

/// How a rosbag2 directory stores its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Storage {
    Mcap,
    /// rosbag2_storage_default_plugins' sqlite3 (`.db3`), see [`super::sqlite3`].
    Sqlite3,
}

/// The storage files of the rosbag2 directory `dir`, in reading order.
pub(super) fn files(dir: &Path) -> Result<(Storage, Vec<PathBuf>)> {
    let err = |reason: String| DemoError::Container { path: dir.to_path_buf(), reason };
    let meta_path = dir.join("metadata.yaml");
    if !meta_path.exists() {
        let listed: Vec<PathBuf> =
            std::fs::read_dir(dir).map_err(io_err(dir))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
        for (storage, ext) in [(Storage::Mcap, "mcap"), (Storage::Sqlite3, "db3")] {
            let mut files: Vec<PathBuf> =
                listed.iter().filter(|p| p.extension().is_some_and(|e| e == ext)).cloned().collect();
            if !files.is_empty() {
                files.sort();
                return Ok((storage, files));
            }
        }
        return Err(err("a directory with neither metadata.yaml nor .mcap or .db3 files".into()));
    }
    let text = std::fs::read_to_string(&meta_path).map_err(io_err(&meta_path))?;
    let m = parse_metadata_yaml(&text).map_err(|e| DemoError::Container { path: meta_path.clone(), reason: e })?;
    let storage = match m.storage_identifier.as_str() {
        "mcap" => Storage::Mcap,
        "sqlite3" => Storage::Sqlite3,
        other => {
            return Err(err(format!(
                "storage {other:?} is not supported, only mcap and sqlite3 (convert with `ros2 bag convert`)"
            )));
        }
    };
    if !m.compression_mode.is_empty() && !m.compression_mode.eq_ignore_ascii_case("none") {
        return Err(err(format!(
            "rosbag2 {} compression ({}) is not supported; record with MCAP chunk compression instead",
            m.compression_mode, m.compression_format
        )));
    }
    if m.relative_file_paths.is_empty() {
        return Err(err("metadata.yaml lists no relative_file_paths".into()));
    }
    Ok((storage, m.relative_file_paths.iter().map(|f| dir.join(f)).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_rosbag2_metadata() {
        let text = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: 5\n  relative_file_paths:\n  - demo_0.mcap\n  - 'demo_1.mcap'\n  starting_time:\n    nanoseconds_since_epoch: 1\n  compression_format: ''\n  compression_mode: ''\n";
        let m = parse_metadata_yaml(text).unwrap();
        assert_eq!(m.storage_identifier, "mcap");
        assert_eq!(m.relative_file_paths, vec!["demo_0.mcap", "demo_1.mcap"]);
        assert_eq!(m.compression_mode, "");
        assert_eq!(m.duration.nanoseconds, 5);
        let inline = parse_metadata_yaml(
            "rosbag2_bagfile_information:\n  storage_identifier: \"sqlite3\"\n  relative_file_paths: [a.db3, b.db3]\n",
        )
        .unwrap();
        assert_eq!(inline.storage_identifier, "sqlite3");
        assert_eq!(inline.relative_file_paths, vec!["a.db3", "b.db3"]);
        assert!(parse_metadata_yaml("storage_identifier: mcap\n").unwrap_err().contains("rosbag2_bagfile_information"));
    }

    #[test]
    fn writes_what_it_reads() {
        let m = Rosbag2Metadata {
            version: 9,
            storage_identifier: "mcap".into(),
            message_count: 3,
            relative_file_paths: vec!["x_0.mcap".into()],
            topics_with_message_count: vec![TopicWithCount {
                topic_metadata: TopicMetadata {
                    name: "/tf".into(),
                    type_name: "tf2_msgs/msg/TFMessage".into(),
                    serialization_format: "cdr".into(),
                    offered_qos_profiles: serde_norway::Value::Sequence(vec![]),
                    type_description_hash: String::new(),
                },
                message_count: 3,
            }],
            ..Default::default()
        };
        assert_eq!(parse_metadata_yaml(&m.to_yaml()).unwrap(), m);
    }
}
