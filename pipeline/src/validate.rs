//! `pipeline validate`: the manifest parses, every stage's parameters hold for every patient, and every
//! input exists and is readable as what it should be. Runs nothing.

use crate::manifest::Manifest;
use crate::stages;
use std::path::Path;

/// Every problem found, one line each, naming the patient, the key or file, and what is wrong.
pub fn validate(manifest: &Manifest) -> Vec<String> {
    let mut problems = Vec::new();
    for patient in &manifest.patients {
        for stage in stages::all() {
            if let Err(e) = stage.params(&manifest.stage_table(stage.name(), patient), patient) {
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
