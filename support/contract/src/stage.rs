//! The stage contract: what a stage crate gives the pipeline, and what the pipeline hands it.
//!
//! A stage is a pure function of its inputs' content and its parameters. Each stage crate's
//! `src/stage.rs` has one unit struct implementing [`Stage`] (per patient), [`DatasetStage`] (once
//! per dataset, after the patients) or [`ArtefactStage`] (over the dataset version, after it): its `NAME`, its `VERSION` (bumped whenever the same inputs and
//! parameters would give different bytes, with the reason in the crate's README), its `Params` (one
//! serde struct with `deny_unknown_fields`, defaults and units in the doc comments: what the manifest
//! holds under `[stages.<NAME>]` and what the key hashes), its `Inputs`, and `run`.
//!
//! The pipeline's adapter drives a stage in this order, and the stage never decides whether it must
//! run:
//! 1. [`Stage::params`] parses the manifest's table for the patient (defaults, `[stages.<NAME>]`, the
//!    patient's overrides) and checks it; an error is a manifest error naming the key.
//! 2. [`Stage::input_files`] names the external files the stage reads; their content hashes, the
//!    [`Stage::key_params`] and the upstream stages' keys make the run's key.
//! 3. Only when no committed result has that key: [`Stage::inputs`] resolves the inputs from the
//!    patient and the committed directories of [`Stage::DEPS`], then [`Stage::run`] writes into an
//!    empty temporary directory that becomes the result when it returns `Ok`. An error fails this
//!    patient only; its text names the file and what is wrong with it.

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The small record of what a run did (counts, QA figures, warnings under `warnings`), kept in the
/// stage's `record.json`.
pub type Metrics = serde_json::Value;

/// The scripted expert's demonstrations a patient asks for (`demos = { synthetic = { ... } }`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SyntheticDemos {
    /// Episodes to record.
    pub episodes: usize,
    /// Seed of the first episode's style; episode i uses a seed derived from it.
    #[serde(default)]
    pub seed: u64,
}

/// What the manifest says of one patient, as a stage may read it.
#[derive(Debug, Clone, Copy)]
pub struct Patient<'a> {
    pub id: &'a str,
    /// The CT: a NIfTI file or a DICOM series folder.
    pub ct: &'a Path,
    /// Provided labels on the CT's grid, if any.
    pub labels: Option<&'a Path>,
    /// Recordings (bags, folders, JIGSAWS trials), globs already expanded, sorted.
    pub demos: &'a [PathBuf],
    pub synthetic: Option<SyntheticDemos>,
    /// Organ name → label value: the manifest's `[labels]`.
    pub organs: &'a BTreeMap<String, u8>,
    /// The manifest's directory: relative paths in parameters are relative to it.
    pub base_dir: &'a Path,
}

/// The committed result directories of a stage's dependencies, by stage name.
#[derive(Debug, Clone, Default)]
pub struct Upstream {
    dirs: BTreeMap<&'static str, PathBuf>,
}

impl Upstream {
    pub fn new(dirs: BTreeMap<&'static str, PathBuf>) -> Self {
        Upstream { dirs }
    }

    /// The directory of dependency `stage`. The adapter hands every stage of [`Stage::DEPS`]; asking
    /// for another is a programming error reported as an `Err` naming it.
    pub fn dir(&self, stage: &str) -> Result<&Path, String> {
        self.dirs.get(stage).map(PathBuf::as_path).ok_or_else(|| format!("stage `{stage}` is not a dependency"))
    }
}

/// A per-patient stage. See the module documentation for the order of calls.
pub trait Stage: 'static {
    /// The stage's name in manifests (`[stages.<NAME>]`), the store and `pipeline status`.
    const NAME: &'static str;
    /// Bumped whenever the same inputs and parameters would give different bytes.
    const VERSION: u32;
    /// The stages (of the same patient) whose committed results [`Stage::inputs`] reads.
    const DEPS: &'static [&'static str];

    type Params: Serialize + DeserializeOwned;
    /// What `run` reads besides its parameters (paths, organ names, loaded models…).
    type Inputs;
    type Error: std::fmt::Display;

    /// Parses and checks the manifest's table for `patient`. The default deserializes the table and
    /// calls [`Stage::check`].
    fn params(table: toml::Table, patient: &Patient) -> Result<Self::Params, String> {
        let _ = patient;
        let params: Self::Params = table.try_into().map_err(|e: toml::de::Error| e.to_string().trim().to_string())?;
        Self::check(&params)?;
        Ok(params)
    }

    /// Checks beyond what serde checks (ranges, combinations); the error names the key.
    fn check(params: &Self::Params) -> Result<(), String> {
        let _ = params;
        Ok(())
    }

    /// External files this stage reads (name → path), hashed into the key.
    fn input_files(patient: &Patient, params: &Self::Params) -> Vec<(String, PathBuf)> {
        let _ = (patient, params);
        Vec::new()
    }

    /// What of the parameters goes into the key: all of them by default. A stage whose parameters
    /// name files that [`Stage::input_files`] lists leaves those paths out, so that moving the files
    /// does not rebuild it; their content is in the key.
    fn key_params(params: &Self::Params) -> serde_json::Value {
        serde_json::to_value(params).unwrap_or(serde_json::Value::Null)
    }

    /// Resolves the inputs of one run.
    fn inputs(patient: &Patient, params: &Self::Params, upstream: &Upstream) -> Result<Self::Inputs, Self::Error>;

    /// Runs the stage, writing only into `out_dir` (empty, and renamed into place on `Ok`).
    fn run(inputs: &Self::Inputs, params: &Self::Params, out_dir: &Path) -> Result<Metrics, Self::Error>;
}

/// One patient stage's committed result, as the dataset stage reads it. Its metrics stay in the
/// record file until [`CommittedStage::metrics`] reads them, so a dataset over thousands of patients
/// does not hold every record at once.
#[derive(Debug, Clone)]
pub struct CommittedStage {
    pub dir: PathBuf,
    pub key: String,
    pub params: serde_json::Value,
    /// The stage's record (a JSON object with `key` and `metrics`).
    pub record: PathBuf,
}

impl CommittedStage {
    /// The stage's metrics, read from its record now; an error when the record cannot be read or
    /// was replaced by another run since it was planned (its key differs).
    pub fn metrics(&self) -> Result<Metrics, FileError> {
        let bytes = std::fs::read(&self.record).map_err(|e| FileError::new(&self.record, e))?;
        let mut record: serde_json::Value =
            serde_json::from_slice(&bytes).map_err(|e| FileError::new(&self.record, e))?;
        if record["key"].as_str() != Some(self.key.as_str()) {
            return Err(FileError::new(&self.record, "replaced by another run since the dataset was planned"));
        }
        Ok(record["metrics"].take())
    }
}

/// A patient's committed results of the stages a [`DatasetStage`] reads.
#[derive(Debug, Clone)]
pub struct PatientResults {
    pub id: String,
    /// Stage name → its committed result; every stage of [`DatasetStage::DEPS`] is present.
    pub stages: BTreeMap<String, CommittedStage>,
}

/// What the dataset stage is handed: the manifest's description of the dataset and every patient
/// whose stages of [`DatasetStage::DEPS`] are committed and fresh, in manifest order.
#[derive(Debug, Clone)]
pub struct DatasetContext<'a> {
    pub name: &'a str,
    /// Semver of the version being built.
    pub version: &'a str,
    pub description: &'a str,
    pub license: &'a str,
    /// Organ name → label value: the manifest's `[labels]`.
    pub organs: &'a BTreeMap<String, u8>,
    /// Content hash of the manifest.
    pub manifest_hash: &'a str,
    /// Every stage's VERSION, by name (the dataset's provenance).
    pub stage_versions: BTreeMap<String, u32>,
    pub patients: Vec<PatientResults>,
    /// Patients left out (no fresh result of a dependency, or a failure), with why.
    pub left_out: Vec<(String, String)>,
    /// The directory of an earlier version (or this one) whose unchanged parts may be reused.
    pub previous: Option<PathBuf>,
}

/// A stage that runs once per dataset, after the patients (the `shard` stage).
///
/// The adapter keys it by its name, VERSION, parameters and every included patient's keys of
/// [`DatasetStage::DEPS`]; takes the dataset lock; runs it only when no committed result has the key;
/// and hands `out_dir`, the dataset version's directory. Unlike a patient stage it replaces `out_dir`
/// itself, atomically, because it reuses the unchanged files of [`DatasetContext::previous`] (which
/// may be `out_dir`).
pub trait DatasetStage: 'static {
    const NAME: &'static str;
    const VERSION: u32;
    const DEPS: &'static [&'static str];

    type Params: Serialize + DeserializeOwned;
    type Inputs;
    type Error: std::fmt::Display;

    /// Parses and checks `[stages.<NAME>]`.
    fn params(table: toml::Table) -> Result<Self::Params, String> {
        table.try_into().map_err(|e: toml::de::Error| e.to_string().trim().to_string())
    }

    /// Resolves the inputs from the committed patient results.
    fn inputs(dataset: &DatasetContext, params: &Self::Params) -> Result<Self::Inputs, Self::Error>;

    fn run(inputs: &Self::Inputs, params: &Self::Params, out_dir: &Path) -> Result<Metrics, Self::Error>;
}

/// A stage that runs over a committed dataset version, after the dataset stage: a consumer's
/// artefact of the dataset (the camera-guidance model of `[stages.guidance]`).
///
/// It runs only when the manifest has its table `[stages.<NAME>]`. The runner keys it by its name,
/// VERSION, parameters and the dataset version's key; runs it only when no committed result has the
/// key; hands it the dataset version's directory (read-only) and an empty `out_dir`, which becomes
/// `<out>/<NAME>/<version>/` when it returns `Ok`; and keeps its record beside it.
pub trait ArtefactStage: 'static {
    const NAME: &'static str;
    const VERSION: u32;

    type Params: Serialize + DeserializeOwned;
    type Error: std::fmt::Display;

    /// Parses and checks `[stages.<NAME>]`.
    fn params(table: toml::Table) -> Result<Self::Params, String> {
        table.try_into().map_err(|e: toml::de::Error| e.to_string().trim().to_string())
    }

    fn run(dataset_dir: &Path, params: &Self::Params, out_dir: &Path) -> Result<Metrics, Self::Error>;
}

/// A stage failure that names the file and what is wrong with it, for stages whose own error types
/// do not carry the file.
#[derive(Debug, Clone, PartialEq)]
pub struct FileError {
    pub file: PathBuf,
    pub problem: String,
}

impl FileError {
    pub fn new(file: impl Into<PathBuf>, problem: impl std::fmt::Display) -> Self {
        FileError { file: file.into(), problem: problem.to_string() }
    }
}

impl std::fmt::Display for FileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.file.display(), self.problem)
    }
}

impl std::error::Error for FileError {}
