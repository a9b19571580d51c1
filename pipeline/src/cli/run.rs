//! `pipeline run`: the per-patient stages for the selected patients, then the dataset stage.

use super::{load, select};
use crate::manifest::Manifest;
use crate::progress::Reporter;
use crate::runner::artefact::ArtefactOutcome;
use crate::runner::dataset::{self as dataset_runner, DatasetOutcome};
use crate::runner::{RunOptions, run as run_patients};
use crate::stages::{self, PatientStage};
use std::path::Path;
use std::process::ExitCode;

/// `pipeline run`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    manifest: &Path,
    patients: &[String],
    stage: Option<&str>,
    jobs: Option<usize>,
    force: bool,
    keep_going: bool,
    wait: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    let manifest = load(manifest)?;
    let selected = select(&manifest, patients)?;
    // Per-patient runs (`--patient`, a cluster's array tasks) never touch the dataset.
    let dataset_too = patients.is_empty() && (stage.is_none() || stage == Some(surgforge_shard::NAME));
    let stages: Vec<&'static dyn PatientStage> = match stage {
        None | Some(surgforge_shard::NAME) => stages::all(),
        Some(s) => stages::closure(s).ok_or_else(|| {
            let mut known: Vec<_> = stages::all().iter().map(|s| s.name()).collect();
            known.push(surgforge_shard::NAME);
            anyhow::anyhow!("--stage {s:?}: no such stage (known: {})", known.join(", "))
        })?,
    };
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let reporter = Reporter::new(json, (selected.len() * stages.len()) as u64);
    let opts = RunOptions { stages, jobs, force, keep_going, wait };
    if dataset_too {
        // Checked before any patient runs: a bad [stages.shard] is a manifest error.
        check_dataset_params(&manifest)?;
    }
    let summary = run_patients(&manifest, &selected, &opts, &reporter);
    if !patients.is_empty() && stage.is_none() && !json {
        eprintln!(
            "the dataset is not rebuilt by a per-patient run; `pipeline dataset --manifest {}` builds it",
            manifest.path.display()
        );
    }
    if summary.failures.is_empty() {
        if dataset_too {
            return Ok(run_dataset(&manifest, wait, force, json));
        }
        return Ok(ExitCode::SUCCESS);
    }
    if dataset_too && keep_going {
        // The dataset from the patients that succeeded; the others are listed in it as left out.
        let _ = run_dataset(&manifest, wait, force, json);
    }
    if !json {
        eprintln!("{} patients failed:", summary.failures.len());
        for f in &summary.failures {
            eprintln!("  patient {}, stage {}: {}", f.patient, f.stage, f.error);
        }
        if summary.not_started > 0 {
            eprintln!("{} patients were not started (use --keep-going to go on after a failure)", summary.not_started);
        }
    }
    Ok(ExitCode::from(1))
}

/// `[stages.shard]` and the artefact stages' tables parsed and checked: a bad one is a manifest
/// error (exit 2).
pub fn check_dataset_params(manifest: &Manifest) -> anyhow::Result<()> {
    let bad = |e: String| anyhow::anyhow!("{}: {e}", manifest.path.display());
    stages::dataset().params(manifest).map_err(bad)?;
    for a in stages::artefacts_of(manifest) {
        a.params(manifest).map_err(bad)?;
    }
    Ok(())
}

/// The artefact stages the manifest asks for, over the committed dataset version; exit 0 when each
/// is written or up to date, 1 when one fails (the others still run).
fn run_artefacts(manifest: &Manifest, wait: bool, force: bool, json: bool) -> ExitCode {
    let mut code = ExitCode::SUCCESS;
    for stage in stages::artefacts_of(manifest) {
        let name = stage.name();
        match crate::runner::artefact::build(manifest, stage, wait, force) {
            Ok(ArtefactOutcome::UpToDate { dir, key }) => {
                if json {
                    println!("{}", serde_json::json!({"event": "cached", "stage": name, "dir": dir, "key": key}));
                } else {
                    println!("{name} {}: up to date", dir.display());
                }
            }
            Ok(ArtefactOutcome::Written { dir, key, metrics, seconds }) => {
                if json {
                    println!(
                        "{}",
                        serde_json::json!({"event": "done", "stage": name, "dir": dir, "key": key, "seconds": seconds, "summary": metrics})
                    );
                } else {
                    let held = &metrics["held_out"];
                    let eval = if held.is_object() {
                        format!(
                            "; {} camera error {:.2} mm mean, {:.2} mm median (mean-camera baseline {:.2} mm)",
                            held["split"].as_str().unwrap_or("held-out"),
                            held["camera_error_mm_mean"].as_f64().unwrap_or(f64::NAN),
                            held["camera_error_mm_median"].as_f64().unwrap_or(f64::NAN),
                            held["baseline_error_mm"].as_f64().unwrap_or(f64::NAN),
                        )
                    } else {
                        String::new()
                    };
                    println!(
                        "{name} {}: N = {} on {} samples of {} episodes{eval} ({seconds:.2} s)",
                        dir.display(),
                        metrics["n_components"],
                        metrics["n_samples"],
                        metrics["fit_episodes"],
                    );
                }
            }
            Err(e) => {
                if json {
                    println!("{}", serde_json::json!({"event": "failed", "stage": name, "error": e}));
                } else {
                    eprintln!("{name} stage failed: {e}");
                }
                code = ExitCode::from(1);
            }
        }
    }
    code
}

/// The dataset stage (after the per-patient stages, or alone as `pipeline dataset`); exit 0 when it
/// is written or up to date, 1 when it fails.
pub fn run_dataset(manifest: &Manifest, wait: bool, force: bool, json: bool) -> ExitCode {
    if run_dataset_stage(manifest, wait, force, json) != ExitCode::SUCCESS {
        return ExitCode::from(1);
    }
    run_artefacts(manifest, wait, force, json)
}

fn run_dataset_stage(manifest: &Manifest, wait: bool, force: bool, json: bool) -> ExitCode {
    let started = std::time::Instant::now();
    match dataset_runner::build_dataset(manifest, stages::dataset(), wait, force) {
        Ok(DatasetOutcome::UpToDate { dir, key }) => {
            if json {
                println!("{}", serde_json::json!({"event": "cached", "stage": "shard", "dir": dir, "key": key}));
            } else {
                println!("dataset {}: up to date", dir.display());
            }
            ExitCode::SUCCESS
        }
        Ok(DatasetOutcome::Written { summary, key, warnings }) => {
            let seconds = started.elapsed().as_secs_f64();
            if json {
                for w in &warnings {
                    println!("{}", serde_json::json!({"event": "warning", "stage": "shard", "message": w}));
                }
                println!(
                    "{}",
                    serde_json::json!({"event": "done", "stage": "shard", "key": key, "seconds": seconds, "summary": summary})
                );
            } else {
                for w in &warnings {
                    println!("dataset: warning: {w}");
                }
                println!(
                    "dataset {}: {} episodes, {} frames; {} files written, {} reused ({seconds:.2} s)",
                    summary["dir"].as_str().unwrap_or(""),
                    summary["episodes"],
                    summary["frames"],
                    summary["written"].as_array().map_or(0, |a| a.len()),
                    summary["reused"].as_array().map_or(0, |a| a.len()),
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            if json {
                println!("{}", serde_json::json!({"event": "failed", "stage": "shard", "error": e}));
            } else {
                eprintln!("dataset stage failed: {e}");
            }
            ExitCode::from(1)
        }
    }
}
