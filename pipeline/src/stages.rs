//! The one adapter between the stage contract (`surgforge_contract::Stage` and `DatasetStage`, which
//! every stage crate implements in its `src/stage.rs`) and the runner, plus the list of stages. No
//! stage logic lives here: the adapter only turns the manifest's patient into the contract's view,
//! the typed parameters into the canonical JSON the key hashes, and the stage's error into text.
//!
//! Adding a stage is one line in [`all`] (see docs/architecture.md, "Adding a stage").

use crate::manifest::{Manifest, Patient};
use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use surgforge_contract as contract;

/// What a stage run is handed by the runner.
pub struct StageContext<'a> {
    pub manifest: &'a Manifest,
    pub patient: &'a Patient,
    /// The stage's resolved parameters (defaults, `[stages.<stage>]`, the patient's overrides).
    pub params: &'a serde_json::Value,
    /// Committed result directories of the stages this one depends on.
    pub upstream: BTreeMap<&'static str, PathBuf>,
    /// The empty directory to write into; it becomes the result when the run succeeds.
    pub out_dir: &'a Path,
}

/// A per-patient stage as the runner, planner and status see it: the contract behind a trait object,
/// parameters as their canonical JSON. Implemented once, by [`Adapter`].
pub trait PatientStage: Sync {
    fn name(&self) -> &'static str;
    fn version(&self) -> u32;
    fn deps(&self) -> &'static [&'static str];
    /// Parses and checks the parameters, giving their canonical JSON with every default filled in.
    fn params(&self, manifest: &Manifest, patient: &Patient) -> Result<serde_json::Value, String>;
    fn key_params(&self, params: &serde_json::Value) -> serde_json::Value;
    fn input_files(&self, manifest: &Manifest, patient: &Patient, params: &serde_json::Value)
    -> Vec<(String, PathBuf)>;
    fn run(&self, ctx: &StageContext) -> Result<serde_json::Value, String>;
}

/// The adapter: any [`contract::Stage`] as a [`PatientStage`].
pub struct Adapter<S>(PhantomData<fn() -> S>);

impl<S> Adapter<S> {
    /// The adapter of `S`, as a constant so that `&Adapter::<S>::STAGE` is `'static`.
    pub const STAGE: Adapter<S> = Adapter(PhantomData);
}

/// The contract's view of a patient of the manifest.
fn view<'a>(manifest: &'a Manifest, patient: &'a Patient, base_dir: &'a Path) -> contract::Patient<'a> {
    contract::Patient {
        id: &patient.id,
        ct: &patient.ct,
        labels: patient.labels.as_deref(),
        demos: &patient.demos,
        synthetic: patient.synthetic,
        organs: &manifest.labels,
        base_dir,
    }
}

fn typed<T: serde::de::DeserializeOwned>(params: &serde_json::Value) -> Result<T, String> {
    serde_json::from_value(params.clone()).map_err(|e| format!("parameters: {e}"))
}

impl<S: contract::Stage> PatientStage for Adapter<S> {
    fn name(&self) -> &'static str {
        S::NAME
    }
    fn version(&self) -> u32 {
        S::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        S::DEPS
    }
    fn params(&self, manifest: &Manifest, patient: &Patient) -> Result<serde_json::Value, String> {
        let base = manifest.base_dir();
        let p = S::params(manifest.stage_table(S::NAME, patient), &view(manifest, patient, &base))?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn key_params(&self, params: &serde_json::Value) -> serde_json::Value {
        match typed::<S::Params>(params) {
            Ok(p) => S::key_params(&p),
            Err(_) => params.clone(),
        }
    }
    fn input_files(
        &self,
        manifest: &Manifest,
        patient: &Patient,
        params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        let base = manifest.base_dir();
        match typed::<S::Params>(params) {
            Ok(p) => S::input_files(&view(manifest, patient, &base), &p),
            Err(_) => Vec::new(),
        }
    }
    fn run(&self, ctx: &StageContext) -> Result<serde_json::Value, String> {
        let params: S::Params = typed(ctx.params)?;
        let base = ctx.manifest.base_dir();
        let patient = view(ctx.manifest, ctx.patient, &base);
        let upstream = contract::Upstream::new(ctx.upstream.clone());
        let inputs = S::inputs(&patient, &params, &upstream).map_err(|e| e.to_string())?;
        S::run(&inputs, &params, ctx.out_dir).map_err(|e| e.to_string())
    }
}

/// The dataset stage as the dataset runner sees it. Implemented once, by [`DatasetAdapter`].
pub trait DatasetStageDyn: Sync {
    fn name(&self) -> &'static str;
    fn version(&self) -> u32;
    fn deps(&self) -> &'static [&'static str];
    fn params(&self, manifest: &Manifest) -> Result<serde_json::Value, String>;
    fn run(
        &self,
        ctx: &contract::DatasetContext,
        params: &serde_json::Value,
        out_dir: &Path,
    ) -> Result<serde_json::Value, String>;
}

/// The adapter of a [`contract::DatasetStage`].
pub struct DatasetAdapter<S>(PhantomData<fn() -> S>);

impl<S> DatasetAdapter<S> {
    pub const STAGE: DatasetAdapter<S> = DatasetAdapter(PhantomData);
}

impl<S: contract::DatasetStage> DatasetStageDyn for DatasetAdapter<S> {
    fn name(&self) -> &'static str {
        S::NAME
    }
    fn version(&self) -> u32 {
        S::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        S::DEPS
    }
    fn params(&self, manifest: &Manifest) -> Result<serde_json::Value, String> {
        let table = manifest.stages.get(S::NAME).cloned().unwrap_or_default();
        let p = S::params(table).map_err(|e| format!("[stages.{}]: {e}", S::NAME))?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn run(
        &self,
        ctx: &contract::DatasetContext,
        params: &serde_json::Value,
        out_dir: &Path,
    ) -> Result<serde_json::Value, String> {
        let params: S::Params = typed(params)?;
        let inputs = S::inputs(ctx, &params).map_err(|e| e.to_string())?;
        S::run(&inputs, &params, out_dir).map_err(|e| e.to_string())
    }
}

/// A stage over the committed dataset version, as the artefact runner sees it. Implemented once, by
/// [`ArtefactAdapter`].
pub trait ArtefactStageDyn: Sync {
    fn name(&self) -> &'static str;
    fn version(&self) -> u32;
    /// Parses and checks `[stages.<name>]` (which must be there: the stage runs only then).
    fn params(&self, manifest: &Manifest) -> Result<serde_json::Value, String>;
    fn run(&self, dataset_dir: &Path, params: &serde_json::Value, out_dir: &Path) -> Result<serde_json::Value, String>;
}

/// The adapter of a [`contract::ArtefactStage`].
pub struct ArtefactAdapter<S>(PhantomData<fn() -> S>);

impl<S> ArtefactAdapter<S> {
    pub const STAGE: ArtefactAdapter<S> = ArtefactAdapter(PhantomData);
}

impl<S: contract::ArtefactStage> ArtefactStageDyn for ArtefactAdapter<S> {
    fn name(&self) -> &'static str {
        S::NAME
    }
    fn version(&self) -> u32 {
        S::VERSION
    }
    fn params(&self, manifest: &Manifest) -> Result<serde_json::Value, String> {
        let table = manifest.stages.get(S::NAME).cloned().ok_or_else(|| format!("no [stages.{}]", S::NAME))?;
        let p = S::params(table).map_err(|e| format!("[stages.{}]: {e}", S::NAME))?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn run(&self, dataset_dir: &Path, params: &serde_json::Value, out_dir: &Path) -> Result<serde_json::Value, String> {
        let params: S::Params = typed(params)?;
        S::run(dataset_dir, &params, out_dir).map_err(|e| e.to_string())
    }
}

/// Every stage over the dataset version; each runs when the manifest has its table.
pub fn artefacts() -> Vec<&'static dyn ArtefactStageDyn> {
    vec![&ArtefactAdapter::<surgforge_guidance::GuidanceStage>::STAGE]
}

/// The artefact stages the manifest asks for (has a `[stages.<name>]` table of).
pub fn artefacts_of(manifest: &Manifest) -> Vec<&'static dyn ArtefactStageDyn> {
    artefacts().into_iter().filter(|s| manifest.stages.contains_key(s.name())).collect()
}

/// Every per-patient stage, in an order where each comes after its dependencies.
pub fn all() -> Vec<&'static dyn PatientStage> {
    vec![
        &Adapter::<surgforge_ct::stage::CtStage>::STAGE,
        &Adapter::<surgforge_segment::stage::SegmentStage>::STAGE,
        &Adapter::<surgforge_mesh::MeshStage>::STAGE,
        &Adapter::<surgforge_scene::SceneStage>::STAGE,
        &Adapter::<surgforge_expert::ExpertStage>::STAGE,
        &Adapter::<surgforge_demos::DemosStage>::STAGE,
    ]
}

/// The stage that runs once per dataset, after the patients.
pub fn dataset() -> &'static dyn DatasetStageDyn {
    &DatasetAdapter::<surgforge_shard::ShardStage>::STAGE
}

/// `name` and everything it depends on, in run order, out of `stages`.
pub fn closure_of(stages: &[&'static dyn PatientStage], name: &str) -> Option<Vec<&'static dyn PatientStage>> {
    stages.iter().find(|s| s.name() == name)?;
    let mut wanted = vec![name.to_string()];
    let mut i = 0;
    while i < wanted.len() {
        let s = stages.iter().find(|s| s.name() == wanted[i])?;
        for d in s.deps() {
            if !wanted.iter().any(|w| w == d) {
                wanted.push(d.to_string());
            }
        }
        i += 1;
    }
    Some(stages.iter().copied().filter(|s| wanted.iter().any(|w| w == s.name())).collect())
}

/// `name` and everything it depends on among [`all`], in run order.
pub fn closure(name: &str) -> Option<Vec<&'static dyn PatientStage>> {
    closure_of(&all(), name)
}
