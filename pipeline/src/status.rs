//! `pipeline status`: per patient and stage, whether the store's result is fresh, stale (and why),
//! missing or failed. Reads only; takes no locks.

use crate::manifest::{Manifest, Patient};
use crate::plan::plan_patient;
use crate::stages::Stage;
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
}

pub fn status(manifest: &Manifest, patients: &[&Patient], stages: &[&'static dyn Stage]) -> Vec<StageStatus> {
    let mut out = Vec::new();
    for patient in patients {
        let store = PatientStore::new(&manifest.out, &patient.id);
        let mut cache = FingerprintCache::load(store.dir.join("fingerprints.json"));
        let row = |stage: &str, state, reasons| StageStatus {
            patient: patient.id.clone(),
            stage: stage.to_string(),
            state,
            reasons,
        };
        let plan = match plan_patient(manifest, patient, stages, &mut cache) {
            Ok(p) => p,
            Err((stage, error)) => {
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
    }
    out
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
