//! dataset.json: what a dataset version holds and where it came from (schemas/dataset.schema.json
//! describes the same structure; serde's `deny_unknown_fields` makes reading it a schema check).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::features::FeatureSpec;
use crate::split::Splits;
use crate::stats::FeatureStats;

/// `format` of every dataset.json.
pub const FORMAT: &str = "surgforge-dataset";
/// Version of dataset.json's structure and of the shard layout.
pub const SCHEMA_VERSION: u32 = 1;

/// What the manifest says about the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetInfo {
    pub name: String,
    /// Semver, from the manifest's `dataset.version`.
    pub version: String,
    #[serde(default)]
    pub description: String,
    /// SPDX id.
    #[serde(default)]
    pub license: String,
    /// Who made it (for the card and croissant.json).
    #[serde(default)]
    pub creators: Vec<String>,
    /// Where it will be published, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
}

/// Where a dataset came from. No wall-clock times or host names: they go in the run record.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Content hash of the manifest.
    pub manifest_hash: String,
    /// Version of the code that made it (crate version, git describe, …).
    pub code_version: String,
    /// Stage name → its VERSION.
    #[serde(default)]
    pub stage_versions: BTreeMap<String, u32>,
    /// Stage name → its parameters (defaults merged with the manifest), per patient where they differ.
    #[serde(default)]
    pub stage_parameters: BTreeMap<String, serde_json::Value>,
}

/// One file of the dataset version, relative to its directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// `/`-separated, relative.
    pub path: String,
    /// `parquet`, `mcap`, `json` or `extra`.
    pub kind: String,
    pub sha256: String,
    pub size: u64,
    /// Frames (parquet rows; MCAP frames); 0 for other files.
    pub rows: u64,
    /// Episode ids (`<patient>/<episode>`) in the file.
    pub episodes: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patient_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    /// sha256 of everything the file is made from (inputs, parameters, format version): equal keys,
    /// equal bytes, which is how an unchanged shard is reused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub content_key: Option<String>,
}

/// The episode index: where each episode's frames are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    pub episode_index: i64,
    /// `<patient>/<episode>`, unique in the dataset.
    pub key: String,
    pub episode_id: String,
    pub patient_id: String,
    pub scene_id: String,
    pub split: String,
    pub length: u64,
    /// Parquet shard and the episode's row range in it, `[row_start, row_start + length)`.
    pub file: String,
    pub row_start: u64,
    /// `index` of its first frame (frames are `index_start ..< index_start + length`).
    pub index_start: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap: Option<String>,
    pub first_timestamp_ns: i64,
    pub last_timestamp_ns: i64,
    pub has_depth: bool,
    /// BLAKE3 of the episode's content (rows, images, calibration, scene).
    pub content_hash: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Totals {
    pub patients: u64,
    pub episodes: u64,
    pub frames: u64,
    /// Frames per split.
    pub frames_per_split: BTreeMap<String, u64>,
}

/// dataset.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetManifest {
    pub format: String,
    pub schema_version: u32,
    pub shard_version: u32,
    pub name: String,
    pub version: String,
    pub description: String,
    pub license: String,
    #[serde(default)]
    pub creators: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    pub provenance: Provenance,
    /// The shard parameters the version was written with.
    pub parameters: crate::params::ShardParams,
    pub features: Vec<FeatureSpec>,
    pub splits: Splits,
    /// Feature name → stats (`observation.state`, `action`, `timestamp`).
    pub stats: BTreeMap<String, FeatureStats>,
    pub totals: Totals,
    /// Every file of the version except dataset.json and SHA256SUMS, sorted by path.
    pub files: Vec<FileEntry>,
    /// Sorted by `episode_index`.
    pub episodes: Vec<EpisodeEntry>,
}

/// Pretty JSON with a trailing newline (stable: struct field order, BTreeMaps).
pub(crate) fn to_json_bytes<T: Serialize>(v: &T) -> Vec<u8> {
    // Our own plain data structures always serialize.
    let mut out = serde_json::to_vec_pretty(v).unwrap_or_default();
    out.push(b'\n');
    out
}
