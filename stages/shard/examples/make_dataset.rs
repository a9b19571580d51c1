//! Makes, releases, verifies and diffs small synthetic datasets (used by tests/python/test_shard_pyarrow.py).
//!
//! ```text
//! make_dataset write   --out DIR [--patients 3] [--episodes 2] [--frames 6] [--size 32]
//!                      [--version 1.0.0] [--change PATIENT] [--prev DIR] [--validation 0.0] [--no-depth PATIENT]
//! make_dataset release --dataset DIR --out RELEASES_DIR
//! make_dataset verify  DIR
//! make_dataset diff    A B
//! ```
//! Prints JSON on stdout; exit 1 when verify finds problems or a step fails.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use surgforge_shard::synthetic::{synthetic_episode, synthetic_inputs, synthetic_scene};
use surgforge_shard::{DatasetInfo, DatasetInputs, EpisodeInput, FrameImages, Provenance, ShardParams};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn num(args: &[String], name: &str, default: usize) -> usize {
    arg(args, name).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn run(args: &[String]) -> Result<i32, String> {
    match args.first().map(String::as_str) {
        Some("write") => {
            let out = PathBuf::from(arg(args, "--out").ok_or("--out DIR")?);
            let (p, e, f, s) = (
                num(args, "--patients", 3),
                num(args, "--episodes", 2),
                num(args, "--frames", 6),
                num(args, "--size", 32),
            );
            let mut episodes = synthetic_inputs(p, e, f, s as u32);
            if let Some(changed) = arg(args, "--change") {
                let scene = Arc::new(synthetic_scene());
                for ep in episodes.iter_mut().filter(|x| x.patient_id == changed) {
                    let new = synthetic_episode(&ep.episode_id, f + 2, s as u32, 1000);
                    let mut input = EpisodeInput::from_episode(&changed, &changed, &new).map_err(|e| e.to_string())?;
                    input.scene = Some(scene.clone());
                    *ep = input;
                }
            }
            if let Some(nd) = arg(args, "--no-depth") {
                for ep in episodes.iter_mut().filter(|x| x.patient_id == nd) {
                    if let FrameImages::Memory { depth_png, .. } = &mut ep.images {
                        *depth_png = None;
                    }
                }
            }
            let validation: f64 = arg(args, "--validation").and_then(|v| v.parse().ok()).unwrap_or(0.0);
            let params = ShardParams {
                row_group_rows: 4,
                validation_fraction: validation,
                train_fraction: 0.85 - validation,
                ..Default::default()
            };
            let version = arg(args, "--version").unwrap_or_else(|| "1.0.0".into());
            let mut stage_parameters = BTreeMap::new();
            stage_parameters.insert("shard".to_string(), serde_json::to_value(&params).map_err(|e| e.to_string())?);
            let inputs = DatasetInputs {
                info: DatasetInfo {
                    name: "synthetic-kidney".into(),
                    version,
                    description: "Synthetic test dataset".into(),
                    license: "CC-BY-4.0".into(),
                    creators: vec!["surgforge tests".into()],
                    url: Some("https://example.invalid/synthetic-kidney".into()),
                },
                provenance: Provenance {
                    manifest_hash: "0".repeat(64),
                    code_version: format!("surgforge-shard {}", env!("CARGO_PKG_VERSION")),
                    stage_versions: [("shard".to_string(), surgforge_shard::VERSION)].into_iter().collect(),
                    stage_parameters,
                },
                patients: surgforge_shard::PatientEpisodes::group(episodes),
                extra_files: vec![],
                left_out: Vec::new(),
            };
            let prev = arg(args, "--prev").map(PathBuf::from);
            let summary =
                surgforge_shard::write_dataset(&inputs, &params, prev.as_deref(), &out).map_err(|e| e.to_string())?;
            println!("{}", serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?);
            Ok(0)
        }
        Some("release") => {
            let ds = PathBuf::from(arg(args, "--dataset").ok_or("--dataset DIR")?);
            let out = PathBuf::from(arg(args, "--out").ok_or("--out DIR")?);
            let r = surgforge_shard::release(&ds, &out, false, &[]).map_err(|e| e.to_string())?;
            println!("{}", serde_json::to_string_pretty(&r).map_err(|e| e.to_string())?);
            Ok(0)
        }
        Some("verify") => {
            let dir = PathBuf::from(args.get(1).ok_or("verify DIR")?);
            let problems = surgforge_shard::verify(&dir);
            println!("{}", serde_json::to_string_pretty(&problems).map_err(|e| e.to_string())?);
            Ok(if problems.is_empty() { 0 } else { 1 })
        }
        Some("diff") => {
            let (a, b) = (args.get(1).ok_or("diff A B")?, args.get(2).ok_or("diff A B")?);
            let d = surgforge_shard::diff(a.as_ref(), b.as_ref()).map_err(|e| e.to_string())?;
            println!("{}", serde_json::to_string_pretty(&d).map_err(|e| e.to_string())?);
            Ok(0)
        }
        _ => Err("usage: make_dataset write|release|verify|diff …".into()),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("make_dataset: {e}");
            std::process::exit(1);
        }
    }
}
