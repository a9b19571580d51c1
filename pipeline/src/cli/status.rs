//! `pipeline status`: per patient and stage, whether the store's result is fresh, stale (and why),
//! missing or failed. Reads only; takes no locks.

use crate::manifest::{Manifest, Patient};
use crate::plan::plan_patient;
use crate::runner::dataset::PatientPlans;
use crate::stages::{DatasetStageDyn, PatientStage};
use crate::store::{FingerprintCache, PatientStore, Record};
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct StageStatus {
    pub patient: String,
    pub stage: String,
    /// fresh, stale, missing or failed.
    pub state: &'static str,
    /// Why it is stale or failed; empty when fresh.
    pub reasons: Vec<String>,
    /// The Slurm task of the latest `pipeline submit` that runs this patient (or the dataset job),
    /// with its state from the queue.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub job: Option<crate::runner::slurm::JobState>,
}

/// The rows of `patients`, and each one's plan (what the dataset stage's status plans from).
pub fn status(
    manifest: &Manifest,
    patients: &[&Patient],
    stages: &[&'static dyn PatientStage],
) -> (Vec<StageStatus>, PatientPlans) {
    let mut out = Vec::new();
    let mut plans = PatientPlans::new();
    for patient in patients {
        let store = PatientStore::new(&manifest.out, &patient.id);
        let mut cache = FingerprintCache::load(store.dir.join("fingerprints.json"));
        let row = |stage: &str, state, reasons| StageStatus {
            patient: patient.id.clone(),
            stage: stage.to_string(),
            state,
            reasons,
            job: None,
        };
        let plan = match plan_patient(manifest, patient, stages, &mut cache) {
            Ok(p) => p,
            Err((stage, error)) => {
                plans.insert(patient.id.clone(), Err(format!("{stage}: {error}")));
                out.push(row(&stage, "failed", vec![error]));
                continue;
            }
        };
        for p in &plan {
            let name = p.stage.name();
            let record = store.record(name);
            let failure = store.failure(name).filter(|f| f.key == p.key);
            match (record, failure) {
                (Some(r), _) if r.key == p.key => out.push(row(name, "fresh", vec![])),
                (_, Some(f)) => out.push(row(name, "failed", vec![f.error])),
                (Some(r), None) => out.push(row(name, "stale", why_stale(&r, p.stage.version(), &p.params, &p.inputs))),
                (None, None) => out.push(row(name, "missing", vec![])),
            }
        }
        plans.insert(patient.id.clone(), Ok(plan));
    }
    (out, plans)
}

/// The dataset stage's row (patient `(dataset)`): stale when a patient stage it reads is not fresh in
/// `patient_rows` (its upstream will change), else fresh when its record has the key it would run with
/// now, stale (why) when the record differs, missing when there is none, failed when it cannot plan.
/// `plans` holds every manifest patient's plan, as [`status`] made them.
pub fn dataset_status(
    manifest: &Manifest,
    stage: &dyn DatasetStageDyn,
    patient_rows: &[StageStatus],
    plans: &PatientPlans,
) -> StageStatus {
    let row = |state, reasons| StageStatus {
        patient: "(dataset)".to_string(),
        stage: stage.name().to_string(),
        state,
        reasons,
        job: None,
    };
    let plan = match crate::runner::dataset::plan_from(manifest, stage, plans) {
        Ok(p) => p,
        Err(e) => return row("failed", vec![e]),
    };
    let exists = crate::runner::dataset::version_dir(manifest).join("dataset.json").exists();
    let upstream: Vec<String> = patient_rows
        .iter()
        .filter(|r| r.state != "fresh" && stage.deps().contains(&r.stage.as_str()))
        .map(|r| format!("upstream {} of {} is {}", r.stage, r.patient, r.state))
        .collect();
    if exists && !upstream.is_empty() {
        return row("stale", upstream);
    }
    match crate::runner::dataset::record(manifest) {
        Some(r) if exists && r.key == plan.key => row("fresh", vec![]),
        Some(r) if exists => row("stale", why_stale(&r, stage.version(), &plan.params, &plan.inputs)),
        _ => row("missing", vec![]),
    }
}

/// An artefact stage's row (patient `(dataset)`): stale when the dataset row is not fresh or when its
/// record's key differs from the one it would run with now (why), fresh when they agree, missing
/// without a result, failed when its last run with this key failed or its table is bad.
pub fn artefact_status(
    manifest: &Manifest,
    stage: &dyn crate::stages::ArtefactStageDyn,
    dataset_row: &StageStatus,
) -> StageStatus {
    let row = |state, reasons| StageStatus {
        patient: "(dataset)".to_string(),
        stage: stage.name().to_string(),
        state,
        reasons,
        job: None,
    };
    let record = crate::runner::artefact::record(manifest, stage);
    let key = crate::runner::artefact::key(manifest, stage);
    let failure = PatientStore { dir: manifest.out.join(stage.name()) }
        .failure(&manifest.dataset.version)
        .filter(|f| key.as_ref().is_ok_and(|(k, _, _)| *k == f.key));
    match (record, key) {
        (_, Err(e)) if stage.params(manifest).is_err() => row("failed", vec![e]),
        (_, _) if failure.is_some() => row("failed", vec![failure.map(|f| f.error).unwrap_or_default()]),
        (None, _) => row("missing", vec![]),
        (Some(_), _) if dataset_row.state != "fresh" => {
            row("stale", vec![format!("the dataset stage is {}", dataset_row.state)])
        }
        (Some(r), Ok((k, _, _))) if r.key == k => row("fresh", vec![]),
        (Some(r), Ok((_, params, inputs))) => row("stale", why_stale(&r, stage.version(), &params, &inputs)),
        (Some(_), Err(e)) => row("stale", vec![e]),
    }
}

fn why_stale(
    r: &Record,
    version: u32,
    params: &serde_json::Value,
    inputs: &std::collections::BTreeMap<String, String>,
) -> Vec<String> {
    let mut why = Vec::new();
    if r.version != version {
        why.push(format!("stage version {} → {version}", r.version));
    }
    if let (Some(old), Some(new)) = (r.params.as_object(), params.as_object()) {
        for (k, v) in new {
            if old.get(k) != Some(v) {
                let was = old.get(k).map_or("unset".to_string(), |o| o.to_string());
                why.push(format!("parameter {k}: {was} → {v}"));
            }
        }
    }
    for (name, hash) in inputs {
        match r.inputs.get(name) {
            Some(h) if h == hash => {}
            Some(_) if name.starts_with("stage:") => why.push(format!("upstream {} changed", &name[6..])),
            Some(_) => why.push(format!("input {name} changed")),
            None => why.push(format!("new input {name}")),
        }
    }
    for name in r.inputs.keys().filter(|n| !inputs.contains_key(*n)) {
        why.push(format!("input {name} removed"));
    }
    if why.is_empty() {
        why.push("key changed".into());
    }
    why
}

/// `pipeline status`: one row per patient and stage, then the dataset stage's (unless `--patient`).
pub fn command(manifest: &std::path::Path, patients: &[String], json: bool) -> anyhow::Result<std::process::ExitCode> {
    use super::{load, select};
    use std::process::ExitCode;
    let manifest = load(manifest)?;
    let selected = select(&manifest, patients)?;
    let (mut rows, plans) = status(&manifest, &selected, &crate::stages::all());
    if patients.is_empty() {
        let dataset = dataset_status(&manifest, crate::stages::dataset(), &rows, &plans);
        let artefacts: Vec<StageStatus> =
            crate::stages::artefacts_of(&manifest).iter().map(|a| artefact_status(&manifest, *a, &dataset)).collect();
        rows.push(dataset);
        rows.extend(artefacts);
    }
    let queue_note = annotate_jobs(&manifest, &mut rows);
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        for r in &rows {
            let why = if r.reasons.is_empty() { String::new() } else { format!("  ({})", r.reasons.join("; ")) };
            let job = r.job.as_ref().map_or(String::new(), |j| format!("  [slurm {} {}]", j.id, j.state));
            println!("{:<20} {:<8} {:<8}{why}{job}", r.patient, r.stage, r.state);
        }
    }
    if let Some(note) = queue_note {
        eprintln!("{note}");
    }
    let failed = rows.iter().any(|r| r.state == "failed");
    Ok(if failed { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

/// Adds the latest submission's task states to the rows of the patients (and the dataset) it runs;
/// a note when there is a submission but the queue cannot be asked.
fn annotate_jobs(manifest: &Manifest, rows: &mut [StageStatus]) -> Option<String> {
    let sub = match crate::runner::slurm::latest(&manifest.out) {
        Ok(Some(sub)) => sub,
        Ok(None) => return None,
        Err(e) => return Some(format!("slurm: {e}")),
    };
    let states = match crate::runner::slurm::query(&sub) {
        Ok(s) => s,
        Err(e) => return Some(format!("slurm: the jobs of the last submission are unknown: {e}")),
    };
    for r in rows.iter_mut() {
        if r.patient == "(dataset)" {
            r.job = states.dataset.clone();
        } else if let Some(i) = sub.patients.iter().position(|p| *p == r.patient) {
            r.job = states.tasks.get(&i).cloned();
        }
    }
    None
}
