//! The dataset runner: after the per-patient stages, the dataset stage ([`crate::stages::dataset`])
//! over every patient whose results it reads are committed, under one dataset lock, into
//! `<out>/dataset/<version>/`. Keyed like a patient stage (name, VERSION, parameters, the dataset's
//! description, every included patient's upstream keys); its record is
//! `<out>/dataset/.<version>.record.json`, written after the version directory, so `pipeline status`
//! shows it fresh, stale (why) or missing. Never run by `--patient` runs of the per-patient stages.

use crate::manifest::Manifest;
use crate::plan::{Planned, plan_patient};
use crate::stages::DatasetStageDyn;
use crate::store::{FingerprintCache, Lock, LockOutcome, PatientStore, Record, stage_key, write_atomic};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use surgforge_contract::{CommittedStage, DatasetContext, PatientResults};

/// What the dataset stage did.
pub enum DatasetOutcome {
    UpToDate { dir: PathBuf, key: String },
    Written { summary: serde_json::Value, key: String, warnings: Vec<String> },
}

/// The dataset stage as it would run now: parameters, inputs, key and what it is handed.
pub struct DatasetPlan<'m> {
    pub params: serde_json::Value,
    /// `<patient>:<stage>` → that stage's key; `manifest` → the manifest's hash.
    pub inputs: BTreeMap<String, String>,
    pub key: String,
    pub context: DatasetContext<'m>,
}

fn dataset_root(manifest: &Manifest) -> PathBuf {
    manifest.out.join("dataset")
}

/// The directory of the manifest's dataset version.
pub fn version_dir(manifest: &Manifest) -> PathBuf {
    dataset_root(manifest).join(&manifest.dataset.version)
}

fn record_path(manifest: &Manifest) -> PathBuf {
    dataset_root(manifest).join(format!(".{}.record.json", manifest.dataset.version))
}

/// The committed record of the manifest's dataset version, if any.
pub fn record(manifest: &Manifest) -> Option<Record> {
    let text = std::fs::read(record_path(manifest)).ok()?;
    serde_json::from_slice(&text).ok()
}

/// Each patient's plan of the per-patient stages, or why it cannot be made (`<stage>: <error>`), for
/// callers that planned them already (`pipeline status`), so no patient is planned twice.
pub type PatientPlans = BTreeMap<String, Result<Vec<Planned>, String>>;

/// Plans the dataset stage: which patients it includes (those whose results of every stage it reads
/// are committed and fresh; the others are left out, with why) and its key.
pub fn plan<'m>(manifest: &'m Manifest, stage: &dyn DatasetStageDyn) -> Result<DatasetPlan<'m>, String> {
    let all = crate::stages::all();
    plan_with(manifest, stage, |patient, store| {
        let mut cache = FingerprintCache::load(store.dir.join("fingerprints.json"));
        let plan = plan_patient(manifest, patient, &all, &mut cache).map_err(|(stage, e)| format!("{stage}: {e}"))?;
        Ok(Cow::Owned(plan))
    })
}

/// [`plan`] from patient plans made already (every manifest patient's, in `plans`).
pub fn plan_from<'m>(
    manifest: &'m Manifest,
    stage: &dyn DatasetStageDyn,
    plans: &PatientPlans,
) -> Result<DatasetPlan<'m>, String> {
    plan_with(manifest, stage, |patient, _| match plans.get(&patient.id) {
        Some(Ok(p)) => Ok(Cow::Borrowed(p.as_slice())),
        Some(Err(e)) => Err(e.clone()),
        None => Err("not planned".to_string()),
    })
}

/// [`plan`] with each patient's plan from `plan_of`: made now, or borrowed from plans made already.
fn plan_with<'m, 'p>(
    manifest: &'m Manifest,
    stage: &dyn DatasetStageDyn,
    mut plan_of: impl FnMut(&crate::manifest::Patient, &PatientStore) -> Result<Cow<'p, [Planned]>, String>,
) -> Result<DatasetPlan<'m>, String> {
    let params = stage.params(manifest)?;
    let mut patients = Vec::new();
    let mut left_out = Vec::new();
    let mut inputs = BTreeMap::new();
    for patient in &manifest.patients {
        let store = PatientStore::new(&manifest.out, &patient.id);
        match plan_of(patient, &store).and_then(|plan| fresh_results(&plan, &store, stage.deps())) {
            Ok(stages) => {
                for (dep, committed) in &stages {
                    inputs.insert(format!("{}:{dep}", patient.id), committed.key.clone());
                }
                patients.push(PatientResults { id: patient.id.clone(), stages });
            }
            Err(why) => left_out.push((patient.id.clone(), why)),
        }
    }
    inputs.insert("manifest".into(), manifest.hash.clone());
    let mut stage_versions: BTreeMap<String, u32> =
        crate::stages::all().iter().map(|s| (s.name().to_string(), s.version())).collect();
    stage_versions.insert(stage.name().to_string(), stage.version());
    let d = &manifest.dataset;
    let key_params = serde_json::json!({
        "params": params,
        "dataset": { "name": d.name, "version": d.version, "description": d.description, "license": d.license },
        "stage_versions": stage_versions,
    });
    let key = stage_key(stage.name(), stage.version(), &key_params, &inputs);
    let root = dataset_root(manifest);
    let context = DatasetContext {
        name: &d.name,
        version: &d.version,
        description: &d.description,
        license: &d.license,
        organs: &manifest.labels,
        manifest_hash: &manifest.hash,
        stage_versions,
        patients,
        left_out,
        previous: previous_version(&root, &d.version),
    };
    Ok(DatasetPlan { params, inputs, key, context })
}

/// The committed results of `deps` for a patient whose stages would run as `plan` now, when each is
/// fresh (its key is the planned one), or why the patient is left out: a failed stage with its error,
/// a stale or missing result.
fn fresh_results(
    plan: &[Planned],
    store: &PatientStore,
    deps: &[&str],
) -> Result<BTreeMap<String, CommittedStage>, String> {
    // The earliest stage that is not fresh, up to the last one the dataset reads, names the reason
    // (a failed ct explains a missing scene).
    let last = deps.iter().filter_map(|d| plan.iter().position(|q| q.stage.name() == *d)).max().unwrap_or(0);
    for p in plan.iter().take(last + 1) {
        let name = p.stage.name();
        let record = store.record(name);
        if record.as_ref().is_some_and(|r| r.key == p.key) {
            continue;
        }
        if let Some(f) = store.failure(name).filter(|f| f.key == p.key || f.key.is_empty()) {
            return Err(format!("stage {name} failed: {}", f.error));
        }
        return Err(match record {
            Some(_) => format!("stage {name} is stale"),
            None => format!("stage {name} has not run"),
        });
    }
    let mut out = BTreeMap::new();
    for dep in deps {
        let r = store.record(dep).ok_or_else(|| format!("stage {dep} has not run"))?;
        out.insert(
            dep.to_string(),
            CommittedStage { dir: store.stage_dir(dep), key: r.key, params: r.params, record: store.record_path(dep) },
        );
    }
    Ok(out)
}

/// Builds the dataset version from every manifest patient's committed results.
pub fn build_dataset(
    manifest: &Manifest,
    stage: &dyn DatasetStageDyn,
    wait: bool,
    force: bool,
) -> Result<DatasetOutcome, String> {
    let root = dataset_root(manifest);
    let lock_path = root.join(".lock");
    let _lock = match Lock::acquire(&lock_path, wait, |_| {}).map_err(|e| format!("{}: {e}", lock_path.display()))? {
        LockOutcome::Acquired(l) => l,
        LockOutcome::Busy(holder) => return Err(format!("the dataset is locked by {holder} (use --wait to wait)")),
    };
    let plan = plan(manifest, stage)?;
    let dir = version_dir(manifest);
    if !force && dir.join("dataset.json").exists() && record(manifest).is_some_and(|r| r.key == plan.key) {
        return Ok(DatasetOutcome::UpToDate { dir, key: plan.key });
    }
    let warnings: Vec<String> =
        plan.context.left_out.iter().map(|(p, why)| format!("patient {p}: {why}; left out of the dataset")).collect();
    let started = std::time::Instant::now();
    let summary = stage.run(&plan.context, &plan.params, &dir)?;
    let record = Record {
        stage: stage.name().to_string(),
        key: plan.key.clone(),
        version: stage.version(),
        params: plan.params,
        inputs: plan.inputs,
        metrics: summary.clone(),
        seconds: started.elapsed().as_secs_f64(),
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        finished_at: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
    };
    let path = record_path(manifest);
    let text = serde_json::to_vec_pretty(&record).map_err(|e| e.to_string())?;
    write_atomic(&path, &text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(DatasetOutcome::Written { summary, key: plan.key, warnings })
}

/// The version to reuse files from: the same version when it exists, else the newest older one
/// (semver order, pre-releases before their release).
fn previous_version(root: &Path, version: &str) -> Option<PathBuf> {
    let same = root.join(version);
    if same.join("dataset.json").exists() {
        return Some(same);
    }
    let mine = semver::Version::parse(version).ok()?;
    std::fs::read_dir(root)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let v = semver::Version::parse(&e.file_name().to_string_lossy()).ok()?;
            (v < mine && e.path().join("dataset.json").exists()).then_some((v, e.path()))
        })
        .max()
        .map(|(_, p)| p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn previous_version_orders_pre_releases_before_their_release() {
        let root = tempfile::tempdir().unwrap();
        for v in ["0.9.0", "1.0.0-rc.2", "1.0.0-rc.10", "0.10.0"] {
            let d = root.path().join(v);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("dataset.json"), "{}").unwrap();
        }
        let prev =
            |v: &str| previous_version(root.path(), v).map(|p| p.file_name().unwrap().to_string_lossy().into_owned());
        assert_eq!(prev("1.0.0").as_deref(), Some("1.0.0-rc.10"));
        assert_eq!(prev("1.0.0-rc.5").as_deref(), Some("1.0.0-rc.2"));
        assert_eq!(prev("0.10.1").as_deref(), Some("0.10.0"));
        assert_eq!(prev("0.9.0").as_deref(), Some("0.9.0"));
        assert_eq!(prev("0.1.0"), None);
    }
}
