//! `shard`: episodes → a versioned dataset: parquet shards (one per patient, whole episodes), one
//! MCAP per episode, dataset.json, splits and stats; releases, verification and diffs.
//!
//! Takes each patient's episodes ([`PatientEpisodes`]: episode directories written by
//! `surgforge_demos::write_episode_dir`, read patient by patient, or in-memory [`EpisodeInput`]s), a [`DatasetInfo`], a [`Provenance`] and
//! [`ShardParams`]. Gives `dataset/<version>/` ([`write_dataset`]), `releases/<name>-<version>/`
//! ([`release`]), the problems of either ([`verify`]) and the changes between two versions
//! ([`diff`]).
//!
//! Guarantees:
//! - Same inputs and parameters, same bytes: fixed compression settings, sorted iteration, no
//!   wall-clock times or host names in any file.
//! - A patient's rows live in its own shard `data/<split>/<patient>.parquet`, and its ids
//!   (`index`, `episode_index`) do not depend on other patients' lengths once allocated, so a
//!   changed patient rewrites only its shard and MCAPs; the rest are reused byte for byte.
//! - Splits are patient-level and depend only on patient ids and the seed.
//! - A malformed input is an error naming the patient, episode or file, never a panic.
//!
//! Layers: [`features`] (the one list of columns), [`parquet_shard`] and [`mcap_episode`] (pure
//! bytes from rows), [`split`] and [`stats`] (pure functions), [`manifest`] (dataset.json types),
//! then [`write`], [`release`], [`verify`] and [`diff`], which do the file work; [`stage`] is the
//! dataset stage's contract (every included patient's episodes and scene in, the version out).

mod checksummed_file;
pub mod croissant;
pub mod diff;
pub mod error;
pub mod features;
mod files;
pub mod input;
pub mod manifest;
pub mod mcap_episode;
pub mod params;
pub mod parquet_shard;
pub mod release;
pub mod split;
pub mod stage;
pub mod stats;
pub mod synthetic;
pub mod verify;
pub mod write;

pub use diff::{DatasetDiff, diff};
pub use error::{Result, ShardError};
pub use features::FeatureSpec;
pub use input::{EpisodeInput, EpisodeSource, FrameImages, PatientEpisodes, SceneGeometry, SceneMesh};
pub use manifest::{DatasetInfo, DatasetManifest, EpisodeEntry, FileEntry, LeftOut, Provenance, SCHEMA_VERSION};
pub use params::{ImageEncoding, ShardParams};
pub use parquet_shard::frame_schema;
pub use release::{ReleaseFormat, ReleaseSummary, release};
pub use split::{Splits, assign_splits};
pub use stats::FeatureStats;
pub use verify::{Problem, verify};
pub use write::{DatasetInputs, DatasetSummary, ExtraFile, write_dataset};

pub use stage::{NAME, ShardInputs, ShardStage, VERSION};

/// A serializable value as plain JSON (for comparisons that ignore formatting).
pub(crate) fn manifest_value<T: serde::Serialize>(v: &T) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// The scene directory, inside a dataset version, of an episode of `patient` showing `scene_id`:
/// `scenes/<patient>/` for the base scene (`<patient>_base`, or an id without the patient's prefix),
/// `scenes/<patient>/variants/<variant>/` for a variant (`<patient>_<variant>`).
pub fn scene_dir(version_dir: &std::path::Path, patient: &str, scene_id: &str) -> std::path::PathBuf {
    let base = version_dir.join("scenes").join(patient);
    match scene_id.strip_prefix(&format!("{patient}_")) {
        Some("base") | None => base,
        Some(variant) => base.join("variants").join(variant),
    }
}
