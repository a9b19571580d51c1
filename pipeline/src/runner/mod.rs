//! The runner: for each selected patient (in parallel, `--jobs` at a time) take the patient's lock,
//! plan its stages, and run the ones whose key has no committed result. [`dataset`] runs the dataset
//! stage after them.

pub mod artefact;
pub mod dataset;
pub mod slurm;

use crate::manifest::{Manifest, Patient};
use crate::plan::{Planned, plan_patient};
use crate::progress::{Event, Reporter};
use crate::stages::{PatientStage, StageContext};
use crate::store::{FingerprintCache, Lock, LockOutcome, PatientStore, Record};
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// How a run was asked for.
pub struct RunOptions {
    pub stages: Vec<&'static dyn PatientStage>,
    pub jobs: usize,
    pub force: bool,
    pub keep_going: bool,
    pub wait: bool,
}

/// One patient's failure, for the list printed at the end.
#[derive(Debug, Clone)]
pub struct PatientFailure {
    pub patient: String,
    pub stage: String,
    pub error: String,
}

/// What a run did.
#[derive(Debug, Default)]
pub struct RunSummary {
    pub ran: usize,
    pub cached: usize,
    pub failures: Vec<PatientFailure>,
    /// Patients not started because an earlier one failed (no `--keep-going`).
    pub not_started: usize,
}

pub fn run(manifest: &Manifest, patients: &[&Patient], opts: &RunOptions, reporter: &Reporter) -> RunSummary {
    let started = Instant::now();
    reporter.emit(&Event::Start {
        patients: patients.len(),
        stages: opts.stages.iter().map(|s| s.name().to_string()).collect(),
        out: manifest.out.display().to_string(),
    });
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let ran = AtomicUsize::new(0);
    let cached = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let not_started = AtomicUsize::new(0);
    let workers = opts.jobs.max(1).min(patients.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let n = next.fetch_add(1, Ordering::Relaxed);
                    let Some(patient) = patients.get(n) else { break };
                    if stop.load(Ordering::Relaxed) {
                        not_started.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    let outcome = run_patient(manifest, patient, opts, reporter);
                    ran.fetch_add(outcome.ran, Ordering::Relaxed);
                    cached.fetch_add(outcome.cached, Ordering::Relaxed);
                    if let Some(f) = outcome.failure {
                        if !opts.keep_going {
                            stop.store(true, Ordering::Relaxed);
                        }
                        failures.lock().unwrap_or_else(|e| e.into_inner()).push(f);
                    }
                }
            });
        }
    });
    let mut failures = failures.into_inner().unwrap_or_else(|e| e.into_inner());
    failures.sort_by(|a, b| a.patient.cmp(&b.patient));
    let summary = RunSummary {
        ran: ran.into_inner(),
        cached: cached.into_inner(),
        failures,
        not_started: not_started.into_inner(),
    };
    reporter.emit(&Event::Finished {
        ran: summary.ran,
        cached: summary.cached,
        failed: summary.failures.len(),
        seconds: started.elapsed().as_secs_f64(),
    });
    summary
}

struct PatientOutcome {
    ran: usize,
    cached: usize,
    failure: Option<PatientFailure>,
}

fn run_patient(manifest: &Manifest, patient: &Patient, opts: &RunOptions, reporter: &Reporter) -> PatientOutcome {
    let mut outcome = PatientOutcome { ran: 0, cached: 0, failure: None };
    let fail = |stage: &str, error: String| {
        reporter.emit(&Event::Failed { patient: patient.id.clone(), stage: stage.to_string(), error: error.clone() });
        Some(PatientFailure { patient: patient.id.clone(), stage: stage.to_string(), error })
    };
    let store = PatientStore::new(&manifest.out, &patient.id);
    let lock_path = store.dir.join(".lock");
    let _lock = match Lock::acquire(&lock_path, opts.wait, |holder| {
        reporter.emit(&Event::Waiting { patient: patient.id.clone(), holder: holder.to_string() })
    }) {
        Ok(LockOutcome::Acquired(lock)) => lock,
        Ok(LockOutcome::Busy(holder)) => {
            reporter.emit(&Event::Locked { patient: patient.id.clone(), holder: holder.clone() });
            let error = format!("locked by {holder} (use --wait to wait for it)");
            outcome.failure = Some(PatientFailure { patient: patient.id.clone(), stage: "lock".into(), error });
            return outcome;
        }
        Err(e) => {
            outcome.failure = fail("lock", format!("{}: cannot take the lock: {e}", lock_path.display()));
            return outcome;
        }
    };
    store.collect_garbage();
    let mut cache = FingerprintCache::load(store.dir.join("fingerprints.json"));
    let plan = plan_patient(manifest, patient, &opts.stages, &mut cache);
    let _ = cache.save();
    let plan = match plan {
        Ok(plan) => plan,
        Err((stage, error)) => {
            store.fail(&stage, "", &error);
            outcome.failure = fail(&stage, error);
            return outcome;
        }
    };
    for planned in &plan {
        let name = planned.stage.name();
        if !opts.force && store.record(name).is_some_and(|r| r.key == planned.key) {
            outcome.cached += 1;
            reporter.emit(&Event::Cached { patient: patient.id.clone(), stage: name.into(), key: planned.key.clone() });
            continue;
        }
        match run_stage(manifest, patient, &store, planned) {
            Ok((seconds, warnings)) => {
                for message in warnings {
                    reporter.emit(&Event::Warning { patient: patient.id.clone(), stage: name.into(), message });
                }
                outcome.ran += 1;
                reporter.emit(&Event::Done {
                    patient: patient.id.clone(),
                    stage: name.into(),
                    key: planned.key.clone(),
                    seconds,
                });
            }
            Err(error) => {
                store.fail(name, &planned.key, &error);
                outcome.failure = fail(name, error);
                return outcome;
            }
        }
    }
    outcome
}

/// Runs and commits one stage; gives its seconds and the warnings its metrics list (`warnings`, at the
/// top level or under any first-level entry, as the mesh stage's per-organ reports have them).
fn run_stage(
    manifest: &Manifest,
    patient: &Patient,
    store: &PatientStore,
    planned: &Planned,
) -> Result<(f64, Vec<String>), String> {
    let name = planned.stage.name();
    let _span = tracing::info_span!("stage", patient = %patient.id, stage = name).entered();
    let started = Instant::now();
    let tmp = store.begin(name).map_err(|e| format!("{}: cannot create: {e}", store.dir.display()))?;
    let upstream: BTreeMap<&'static str, std::path::PathBuf> =
        planned.stage.deps().iter().map(|d| (*d, store.stage_dir(d))).collect();
    let ctx = StageContext { manifest, patient, params: &planned.params, upstream, out_dir: &tmp };
    let result = planned.stage.run(&ctx);
    let metrics = match result {
        Ok(m) => m,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    let seconds = started.elapsed().as_secs_f64();
    let record = Record {
        stage: name.to_string(),
        key: planned.key.clone(),
        version: planned.stage.version(),
        params: planned.params.clone(),
        inputs: planned.inputs.clone(),
        metrics,
        seconds,
        tool_version: env!("CARGO_PKG_VERSION").to_string(),
        finished_at: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs()),
    };
    store.commit(name, &tmp, &record).map_err(|e| {
        let _ = std::fs::remove_dir_all(&tmp);
        format!("{}: cannot commit the result: {e}", store.stage_dir(name).display())
    })?;
    tracing::info!(seconds, "committed");
    Ok((seconds, warnings_of(&record.metrics)))
}

fn warnings_of(metrics: &serde_json::Value) -> Vec<String> {
    let list = |v: &serde_json::Value, prefix: &str| -> Vec<String> {
        v.get("warnings")
            .and_then(|w| w.as_array())
            .map(|w| w.iter().filter_map(|m| m.as_str()).map(|m| format!("{prefix}{m}")).collect())
            .unwrap_or_default()
    };
    let mut out = list(metrics, "");
    if let Some(map) = metrics.as_object() {
        for (k, v) in map {
            if let Some(inner) = v.as_object() {
                for (name, entry) in inner {
                    out.extend(list(entry, &format!("{k}.{name}: ")));
                }
            }
        }
    }
    out
}
