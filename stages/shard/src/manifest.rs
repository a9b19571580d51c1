//! dataset.json: what a dataset version holds and where it came from (schemas/dataset.schema.json is
//! generated from these types by [`json_schema`]; serde's `deny_unknown_fields` makes reading it a
//! schema check).

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::features::FeatureSpec;
use crate::split::Splits;
use crate::stats::FeatureStats;

/// `format` of every dataset.json.
pub const FORMAT: &str = "surgforge-dataset";
/// Version of dataset.json's structure and of the shard layout.
pub const SCHEMA_VERSION: u32 = 1;

/// A semantic version as the `semver` crate parses it (semver.org's regular expression): what the
/// manifest's `dataset.version` must be, in both schemas.
pub const SEMVER_PATTERN: &str = r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)(?:-((?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*)(?:\.(?:0|[1-9]\d*|\d*[a-zA-Z-][0-9a-zA-Z-]*))*))?(?:\+([0-9a-zA-Z-]+(?:\.[0-9a-zA-Z-]+)*))?$";
/// Lowercase hex of a 32-byte digest (sha256, BLAKE3).
const DIGEST_PATTERN: &str = "^[0-9a-f]{64}$";
/// A relative `/`-separated path whose parts do not start with a dot.
const PATH_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9._-]*(/[A-Za-z0-9_-][A-Za-z0-9._-]*)*$";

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
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// `/`-separated, relative.
    #[schemars(regex(pattern = PATH_PATTERN))]
    pub path: String,
    /// `parquet`, `mcap`, `json` or `extra`.
    #[schemars(extend("enum" = ["parquet", "mcap", "json", "extra"]))]
    pub kind: String,
    #[schemars(regex(pattern = DIGEST_PATTERN))]
    pub sha256: String,
    pub size: u64,
    /// Frames (parquet rows; MCAP frames); 0 for other files.
    pub rows: u64,
    /// Episode ids (`<patient>/<episode>`) in the file.
    pub episodes: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patient_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = crate::split::SPLIT_NAMES))]
    pub split: Option<String>,
    /// sha256 of everything the file is made from (inputs, parameters, format version): equal keys,
    /// equal bytes, which is how an unchanged shard is reused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(regex(pattern = DIGEST_PATTERN))]
    pub content_key: Option<String>,
}

/// The episode index: where each episode's frames are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEntry {
    #[schemars(range(min = 0))]
    pub episode_index: i64,
    /// `<patient>/<episode>`, unique in the dataset.
    pub key: String,
    pub episode_id: String,
    pub patient_id: String,
    pub scene_id: String,
    #[schemars(extend("enum" = crate::split::SPLIT_NAMES))]
    pub split: String,
    #[schemars(range(min = 1))]
    pub length: u64,
    /// Parquet shard and the episode's row range in it, `[row_start, row_start + length)`.
    pub file: String,
    pub row_start: u64,
    /// `index` of its first frame (frames are `index_start ..< index_start + length`).
    #[schemars(range(min = 0))]
    pub index_start: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcap: Option<String>,
    #[schemars(range(min = 0))]
    pub first_timestamp_ns: i64,
    #[schemars(range(min = 0))]
    pub last_timestamp_ns: i64,
    pub has_depth: bool,
    /// BLAKE3 of the episode's content (rows, images, calibration, scene).
    #[schemars(regex(pattern = DIGEST_PATTERN))]
    pub content_hash: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Totals {
    pub patients: u64,
    pub episodes: u64,
    pub frames: u64,
    /// Frames per split.
    pub frames_per_split: BTreeMap<String, u64>,
}

/// dataset.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(
    title = "surgforge dataset.json",
    description = "What a dataset version (dataset/<version>/ or releases/<name>-<version>/) holds and where it came from. Written by surgforge-shard; the Rust types in stages/shard/src/manifest.rs read it with deny_unknown_fields.",
    extend("$id" = "https://example.invalid/surgforge/schemas/dataset.schema.json")
)]
pub struct DatasetManifest {
    #[schemars(extend("const" = FORMAT))]
    pub format: String,
    #[schemars(extend("const" = SCHEMA_VERSION))]
    pub schema_version: u32,
    #[schemars(range(min = 1))]
    pub shard_version: u32,
    #[schemars(length(min = 1))]
    pub name: String,
    #[schemars(regex(pattern = SEMVER_PATTERN))]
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
    /// Manifest patients that are not in this version, and why (absent when every patient is in).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub left_out: Vec<LeftOut>,
}

/// A manifest patient the version was built without.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LeftOut {
    pub patient: String,
    /// Which stage was not fresh, and its error when it failed.
    pub reason: String,
}

/// The JSON Schema of dataset.json as the dataset stage writes it (schemas/dataset.schema.json).
pub fn json_schema() -> schemars::Schema {
    schemars::generate::SchemaSettings::draft2020_12()
        .for_serialize()
        .into_generator()
        .into_root_schema_for::<DatasetManifest>()
}

/// Pretty JSON with a trailing newline (stable: struct field order, BTreeMaps).
pub(crate) fn to_json_bytes<T: Serialize>(v: &T) -> Vec<u8> {
    // Our own plain data structures always serialize.
    let mut out = serde_json::to_vec_pretty(v).unwrap_or_default();
    out.push(b'\n');
    out
}
