//! `pipeline release`, `verify` and `diff`: a dataset version as a user receives it.

use super::{load, print_plain};
use crate::runner::dataset as dataset_runner;
use std::path::Path;
use std::process::ExitCode;

/// `pipeline release`: packages the manifest's current dataset version.
pub fn release(manifest: &Path, allow_missing: bool, json: bool) -> anyhow::Result<ExitCode> {
    let manifest = load(manifest)?;
    let dir = dataset_runner::version_dir(&manifest);
    if !dir.join("dataset.json").exists() {
        eprintln!(
            "error: {}: no dataset version {} yet; run `pipeline run` first",
            dir.display(),
            manifest.dataset.version
        );
        return Ok(ExitCode::from(1));
    }
    if let Err(e) = manifest.release.lerobot.validate() {
        eprintln!("error: {}: [release.lerobot]: {e}", manifest.path.display());
        return Ok(ExitCode::from(2));
    }
    let lerobot = surgforge_export::LeRobotRelease { params: manifest.release.lerobot.clone() };
    let formats: Vec<&dyn surgforge_shard::ReleaseFormat> = manifest
        .release
        .formats
        .iter()
        .map(|f| match f {
            crate::manifest::ReleaseFormatName::Lerobot => &lerobot as &dyn surgforge_shard::ReleaseFormat,
        })
        .collect();
    match surgforge_shard::release(&dir, &manifest.out.join("releases"), allow_missing, &formats) {
        Ok(summary) => {
            if json {
                println!("{}", serde_json::to_string_pretty(&summary)?);
            } else {
                print_plain(&serde_json::to_value(&summary)?, "");
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(1))
        }
    }
}

/// `pipeline verify`: every checksum, schema, row count and cross-reference of a dataset or release.
pub fn verify(dir: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let problems = surgforge_shard::verify(dir);
    if json {
        let list: Vec<_> = problems.iter().map(|p| serde_json::json!({"path": p.path, "what": p.what})).collect();
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "dir": dir, "problems": list }))?);
    } else if problems.is_empty() {
        println!("{}: ok", dir.display());
    } else {
        for p in &problems {
            eprintln!("{}: {p}", dir.display());
        }
    }
    Ok(if problems.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// `pipeline diff`: what changed between two dataset versions (or releases).
pub fn diff(a: &Path, b: &Path, json: bool) -> anyhow::Result<ExitCode> {
    match surgforge_shard::diff(a, b) {
        Ok(d) => {
            if json {
                println!("{}", serde_json::to_string_pretty(&d)?);
            } else {
                println!("{} → {}", d.a_version, d.b_version);
                for (what, list) in [
                    ("episode added", &d.episodes_added),
                    ("episode removed", &d.episodes_removed),
                    ("episode changed", &d.episodes_changed),
                    ("file added", &d.files_added),
                    ("file removed", &d.files_removed),
                    ("file changed", &d.files_changed),
                ] {
                    for x in list {
                        println!("  {what}: {x}");
                    }
                }
                println!("  {} episodes and {} files unchanged", d.episodes_unchanged, d.files_unchanged);
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(1))
        }
    }
}
