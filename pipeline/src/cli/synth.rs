//! `pipeline synth-ct` (phantom patients in the KiTS23 case layout) and `pipeline synth-demos`
//! (scripted-expert bags of every patient's scene).

use std::path::Path;
use surgforge_ct::nifti;
use surgforge_ct::phantom::{PhantomParams, make_phantom};

/// Writes `cases` phantoms as `<out>/case_NNNNN/{imaging,segmentation}.nii.gz` plus `phantom.json`
/// (where the tumour was put), seeds `seed`, `seed + 1`, …. Returns the case directories.
pub fn synth_ct(out: &Path, cases: usize, first: usize, base: &PhantomParams) -> anyhow::Result<Vec<String>> {
    std::fs::create_dir_all(out)?;
    let mut made = Vec::new();
    for n in 0..cases {
        let case = format!("case_{:05}", first + n);
        let dir = out.join(&case);
        std::fs::create_dir_all(&dir)?;
        let params = PhantomParams { seed: base.seed + n as u64, ..base.clone() };
        let ph = make_phantom(&params);
        nifti::write(&dir.join("imaging.nii.gz"), &ph.ct)?;
        nifti::write(&dir.join("segmentation.nii.gz"), &ph.labels)?;
        let truth = serde_json::json!({ "params": params, "truth": ph.truth });
        crate::store::write_atomic(&dir.join("phantom.json"), serde_json::to_string_pretty(&truth)?.as_bytes())?;
        made.push(case);
    }
    Ok(made)
}

/// `pipeline synth-ct`.
#[allow(clippy::too_many_arguments)]
pub fn synth_ct_command(
    out: &Path,
    cases: usize,
    first: usize,
    seed: u64,
    shape: Vec<usize>,
    spacing: Vec<f64>,
    cyst: bool,
    noise: f64,
    json: bool,
) -> anyhow::Result<std::process::ExitCode> {
    use anyhow::Context;
    use std::process::ExitCode;
    let shape: [usize; 3] = shape.try_into().map_err(|_| anyhow::anyhow!("--shape needs three numbers"))?;
    let spacing: [f64; 3] = spacing.try_into().map_err(|_| anyhow::anyhow!("--spacing needs three numbers"))?;
    let params = surgforge_ct::phantom::PhantomParams { shape, spacing, seed, cyst, noise_hu: noise };
    let made =
        synth_ct(out, cases, first, &params).with_context(|| format!("writing phantoms into {}", out.display()))?;
    if json {
        println!("{}", serde_json::json!({ "out": out, "cases": made }));
    } else {
        println!("wrote {} phantom cases into {}", made.len(), out.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `pipeline synth-demos`.
pub fn synth_demos(
    manifest: &Path,
    out: Option<std::path::PathBuf>,
    patients: &[String],
    episodes: usize,
    seed: u64,
    json: bool,
) -> anyhow::Result<std::process::ExitCode> {
    use super::{load, select};
    use std::process::ExitCode;
    let manifest = load(manifest)?;
    let selected = select(&manifest, patients)?;
    let table = manifest.stages.get("expert").cloned().unwrap_or_default();
    let params: surgforge_expert::ExpertParams =
        table.try_into().map_err(|e| anyhow::anyhow!("{}: [stages.expert]: {e}", manifest.path.display()))?;
    let out = out.unwrap_or_else(|| manifest.out.join("synth-demos"));
    let mut failed = 0;
    for p in selected {
        let scene = crate::store::PatientStore::new(&manifest.out, &p.id).stage_dir("scene");
        if !scene.join("scene.json").exists() {
            eprintln!("patient {}: no scene at {}; run `pipeline run --stage scene` first", p.id, scene.display());
            failed += 1;
            continue;
        }
        let dir = out.join(&p.id);
        std::fs::create_dir_all(&dir)?;
        match surgforge_expert::synth_demos(&scene, episodes, seed, &params, &dir) {
            Ok(made) => {
                for e in made {
                    if json {
                        println!(
                            "{}",
                            serde_json::json!({"patient": p.id, "episode": e.id, "dir": e.dir, "frames": e.frames, "bytes": e.bytes, "sim": e.sim})
                        );
                    } else {
                        let outcome = if e.sim.success {
                            "succeeded in the environment".to_string()
                        } else {
                            format!("FAILED in the environment ({})", e.sim.failure.map_or("not done", |f| f.as_str()))
                        };
                        println!(
                            "{} {}: {} frames, {} bytes in {}; {outcome}",
                            p.id,
                            e.id,
                            e.frames,
                            e.bytes,
                            e.dir.display()
                        );
                    }
                }
            }
            Err(e) => {
                eprintln!("patient {}: {e}", p.id);
                failed += 1;
            }
        }
    }
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
