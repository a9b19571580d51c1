//! `pipeline submit`: the manifest's patients that are not up to date as one Slurm job array, and
//! the dataset job after it ([`crate::runner::slurm`]).

use super::{load, status};
use crate::runner::slurm::{self, SubmitOptions};
use std::path::Path;
use std::process::ExitCode;

pub fn command(manifest_path: &Path, opts: &SubmitOptions, json: bool) -> anyhow::Result<ExitCode> {
    let manifest = load(manifest_path)?;
    super::run::check_dataset_params(&manifest)?;
    let patients: Vec<_> = manifest.patients.iter().collect();
    let (rows, plans) = status::status(&manifest, &patients, &crate::stages::all());
    let dataset = status::dataset_status(&manifest, crate::stages::dataset(), &rows, &plans);
    // Manifest order, each patient once.
    let mut seen = std::collections::BTreeSet::new();
    let to_run: Vec<String> =
        rows.iter().filter(|r| r.state != "fresh" && seen.insert(&r.patient)).map(|r| r.patient.clone()).collect();
    std::fs::create_dir_all(&manifest.out)?;
    let outcome = match slurm::submit(
        &manifest.path,
        &manifest.dataset.name,
        &manifest.out,
        &to_run,
        dataset.state == "fresh",
        opts,
    ) {
        Ok(o) => o,
        Err(e) => {
            if json {
                println!("{}", serde_json::json!({"event": "failed", "error": e}));
            } else {
                eprintln!("error: {e}");
            }
            return Ok(ExitCode::from(1));
        }
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
        return Ok(ExitCode::SUCCESS);
    }
    if !outcome.queued.is_empty() {
        println!(
            "{} patients still queued or running from the last submission: {}",
            outcome.queued.len(),
            outcome.queued.join(", ")
        );
    }
    match &outcome.submission {
        None => println!("nothing to submit: every patient and the dataset are up to date or queued"),
        Some(s) => {
            let verb = if outcome.dry_run { "would submit" } else { "submitted" };
            match &s.array_job {
                Some(id) => {
                    println!("{verb} job array {id}: {} patients ({})", s.patients.len(), s.patients.join(", "))
                }
                None => println!("every patient is up to date: no job array"),
            }
            println!("{verb} dataset job {} (after the array)", s.dataset_job);
            println!("scripts in {}; logs in {}", s.scripts.display(), manifest.out.join("logs").display());
            if !outcome.dry_run {
                println!("`pipeline status --manifest {}` shows each task's state", manifest.path.display());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
