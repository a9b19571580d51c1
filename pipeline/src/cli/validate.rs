//! `pipeline validate`: the manifest parses, every stage's parameters hold for every patient, and every
//! input exists and is readable as what it should be. Runs nothing.

use crate::manifest::Manifest;
use crate::stages;
use std::path::Path;

/// Every problem found, one line each, naming the patient, the key or file, and what is wrong.
pub fn validate(manifest: &Manifest) -> Vec<String> {
    let mut problems = Vec::new();
    if let Err(e) = stages::dataset().params(manifest) {
        problems.push(e);
    }
    for patient in &manifest.patients {
        for stage in stages::all() {
            if let Err(e) = stage.params(manifest, patient) {
                problems.push(format!("patient {}: [stages.{}]: {e}", patient.id, stage.name()));
            }
        }
        let mut files = vec![("ct", patient.ct.as_path())];
        if let Some(l) = &patient.labels {
            files.push(("labels", l));
        }
        for (key, path) in files {
            let checked = if path.is_dir() {
                surgforge_ct::dicom::list_series(path).map(|_| ()).map_err(|e| e.problem)
            } else {
                check_nifti(path)
            };
            if let Err(e) = checked {
                problems.push(format!("patient {}: key `{key}`: {}: {e}", patient.id, path.display()));
            }
        }
        for d in &patient.demos {
            if let Err(e) = std::fs::metadata(d) {
                problems.push(format!("patient {}: key `demos`: {}: {e}", patient.id, d.display()));
            }
        }
    }
    problems
}

/// Reads just the header of a NIfTI-1 or NIfTI-2 file (through gzip if need be) and checks it.
fn check_nifti(path: &Path) -> Result<(), String> {
    surgforge_ct::nifti::read_header(path).map(|_| ()).map_err(|e| e.problem)
}

/// `pipeline validate`: exit 0 when nothing is wrong, 2 (a manifest problem) otherwise.
pub fn command(manifest: &Path, json: bool) -> anyhow::Result<std::process::ExitCode> {
    use super::load;
    use std::process::ExitCode;
    let manifest = load(manifest)?;
    let problems = validate(&manifest);
    if json {
        let doc = serde_json::json!({
            "manifest": manifest.path, "patients": manifest.patients.len(), "problems": problems,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else if problems.is_empty() {
        println!("{}: ok, {} patients", manifest.path.display(), manifest.patients.len());
    } else {
        for p in &problems {
            eprintln!("{}: {p}", manifest.path.display());
        }
    }
    Ok(if problems.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(2) })
}
