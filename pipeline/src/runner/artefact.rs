//! The artefact runner: after the dataset stage, each artefact stage ([`crate::stages::artefacts`],
//! `surgforge_contract::ArtefactStage`) whose table `[stages.<name>]` is in the manifest, over the
//! committed dataset version, into `<out>/<name>/<version>/` (its `record.json` inside). Keyed by
//! the stage's name, VERSION, parameters and the dataset version's key, so a rebuilt dataset makes
//! it stale and an unchanged one leaves it up to date. One lock per stage (`<out>/<name>/.lock`); the
//! result is written into a temporary directory and renamed into place, as a patient stage's is.

use crate::manifest::Manifest;
use crate::stages::ArtefactStageDyn;
use crate::store::{Lock, LockOutcome, PatientStore, Record, stage_key};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What an artefact stage did.
pub enum ArtefactOutcome {
    UpToDate { dir: PathBuf, key: String },
    Written { dir: PathBuf, key: String, metrics: serde_json::Value, seconds: f64 },
}

/// The store of an artefact stage: `<out>/<name>/`, one result per dataset version.
fn store(manifest: &Manifest, stage: &dyn ArtefactStageDyn) -> PatientStore {
    PatientStore { dir: manifest.out.join(stage.name()) }
}

/// The directory of the stage's result for the manifest's dataset version.
pub fn result_dir(manifest: &Manifest, stage: &dyn ArtefactStageDyn) -> PathBuf {
    store(manifest, stage).stage_dir(&manifest.dataset.version)
}

/// The stage's key now (from the committed dataset version's key), or why there is none.
pub fn key(
    manifest: &Manifest,
    stage: &dyn ArtefactStageDyn,
) -> Result<(String, serde_json::Value, BTreeMap<String, String>), String> {
    let params = stage.params(manifest)?;
    let dataset = crate::runner::dataset::record(manifest).ok_or_else(|| {
        format!("the dataset version {} has not been built (run `pipeline dataset`)", manifest.dataset.version)
    })?;
    let inputs = BTreeMap::from([("dataset".to_string(), dataset.key)]);
    Ok((stage_key(stage.name(), stage.version(), &params, &inputs), params, inputs))
}

/// The committed record of the stage for the manifest's dataset version, if any.
pub fn record(manifest: &Manifest, stage: &dyn ArtefactStageDyn) -> Option<Record> {
    store(manifest, stage).record(&manifest.dataset.version)
}

/// Runs `stage` over the manifest's committed dataset version unless its result is up to date.
pub fn build(
    manifest: &Manifest,
    stage: &dyn ArtefactStageDyn,
    wait: bool,
    force: bool,
) -> Result<ArtefactOutcome, String> {
    let st = store(manifest, stage);
    let version = &manifest.dataset.version;
    std::fs::create_dir_all(&st.dir).map_err(|e| format!("{}: {e}", st.dir.display()))?;
    let lock_path = st.dir.join(".lock");
    let _lock = match Lock::acquire(&lock_path, wait, |_| {}).map_err(|e| format!("{}: {e}", lock_path.display()))? {
        LockOutcome::Acquired(l) => l,
        LockOutcome::Busy(holder) => {
            return Err(format!("{} is locked by {holder} (use --wait to wait)", st.dir.display()));
        }
    };
    let (key, params, inputs) = key(manifest, stage)?;
    let dir = st.stage_dir(version);
    if !force && st.record(version).is_some_and(|r| r.key == key) {
        return Ok(ArtefactOutcome::UpToDate { dir, key });
    }
    let started = std::time::Instant::now();
    let tmp = st.begin(version).map_err(|e| format!("{}: {e}", st.dir.display()))?;
    let dataset_dir = crate::runner::dataset::version_dir(manifest);
    let metrics = match stage.run(&dataset_dir, &params, &tmp) {
        Ok(m) => m,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            st.fail(version, &key, &e);
            return Err(e);
        }
    };
    let seconds = started.elapsed().as_secs_f64();
    let record = Record {
        stage: stage.name().to_string(),
        key: key.clone(),
        version: stage.version(),
        params,
        inputs,
        metrics: metrics.clone(),
        seconds,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        finished_at: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
    };
    if let Err(e) = st.commit(version, &tmp, &record) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(format!("{}: {e}", dir.display()));
    }
    Ok(ArtefactOutcome::Written { dir, key, metrics, seconds })
}
