//! The U-Net outside the stage graph: `pipeline segment` (one CT), `pipeline segmenter train` (on the
//! manifest's labelled patients) and `pipeline segmenter eval` (Dice and HD95 against provided labels).
//!
//! Training and evaluation read the canonical CTs and labels from the ct stage's results, so they run
//! that stage first (cached like any run); their own outputs are not stage results.

use crate::manifest::{Manifest, Patient};
use crate::progress::Reporter;
use crate::runner::{RunOptions, run};
use crate::stages;
use crate::store::PatientStore;
use anyhow::Context;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use surgforge_ct::{LabelMap, Volume, nifti};
use surgforge_segment::stage::{LabelAgreement, agreement};
use surgforge_segment::{InferenceOptions, LabelSpec, Model, SegmentParams, TrainConfig, TrainEvent, cpu_device};

/// `pipeline segment`: segments `ct` with `model` into `out` (written whole, then renamed into place).
pub fn segment_file(ct: &Path, model: &Path, out: &Path, opts: &InferenceOptions) -> anyhow::Result<serde_json::Value> {
    let started = std::time::Instant::now();
    // Refuse an output name that says neither .nii nor .nii.gz before any work is done.
    nifti::is_gzip(out)?;
    let model = Model::load(model, &cpu_device())?;
    let volume = surgforge_ct::stage::read_ct(ct)?;
    let read_s = started.elapsed().as_secs_f64();
    let labels =
        surgforge_segment::segment(&volume, &model, opts).map_err(|e| anyhow::anyhow!("{}: {e}", ct.display()))?;
    let segment_s = started.elapsed().as_secs_f64() - read_s;
    write_labels(out, &labels)?;
    let names: BTreeMap<String, u8> =
        model.description.labels.iter().skip(1).map(|l| (l.name.clone(), l.value)).collect();
    Ok(serde_json::json!({
        "ct": ct,
        "model": model.description.name,
        "out": out,
        "shape": labels.dims,
        "affine": labels.affine,
        "labels": surgforge_ct::stage::label_stats(&labels, &names),
        "seconds": { "read": read_s, "segment": segment_s, "total": started.elapsed().as_secs_f64() },
    }))
}

/// Writes the label map as its name says (`.nii.gz` compressed, `.nii` raw; others refused), through
/// a temporary file renamed into place.
fn write_labels(out: &Path, labels: &LabelMap) -> anyhow::Result<()> {
    nifti::write(out, labels)?;
    Ok(())
}

/// The patients with provided labels, after running the ct stage for them; their canonical CTs and
/// label maps in manifest order. A patient whose ct stage fails is an error naming it. The ct run
/// reports on stderr, so stdout stays the command's own.
pub fn labelled_cases(manifest: &Manifest) -> anyhow::Result<Vec<(String, Volume<i16>, LabelMap)>> {
    let labelled: Vec<&Patient> = manifest.patients.iter().filter(|p| p.labels.is_some()).collect();
    if labelled.is_empty() {
        anyhow::bail!("{}: no patient has `labels`", manifest.path.display());
    }
    let ct_stages = stages::closure(surgforge_ct::stage::NAME).expect("the ct stage exists");
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let opts = RunOptions { stages: ct_stages, jobs, force: false, keep_going: false, wait: true };
    let summary = run(manifest, &labelled, &opts, &Reporter::on_stderr(labelled.len() as u64));
    if let Some(f) = summary.failures.first() {
        anyhow::bail!("patient {}, stage {}: {}", f.patient, f.stage, f.error);
    }
    labelled
        .iter()
        .map(|p| {
            let dir = PatientStore::new(&manifest.out, &p.id).stage_dir(surgforge_ct::stage::NAME);
            let ct = nifti::read_hu(&dir.join(surgforge_ct::stage::CT_FILE))?;
            let labels = surgforge_ct::stage::read_label_map(&dir.join(surgforge_ct::stage::LABELS_FILE))
                .map_err(|e| anyhow::anyhow!("patient {}: {e}", p.id))?;
            Ok((p.id.clone(), ct, labels))
        })
        .collect()
}

/// The training labels a manifest asks for: background, then `[labels]` by value.
pub fn manifest_label_specs(manifest: &Manifest) -> Vec<LabelSpec> {
    let mut named: Vec<(&String, &u8)> = manifest.labels.iter().collect();
    named.sort_by_key(|(_, v)| **v);
    std::iter::once(LabelSpec { name: "background".into(), value: 0 })
        .chain(named.into_iter().map(|(n, &v)| LabelSpec { name: n.clone(), value: v }))
        .collect()
}

/// `pipeline segmenter train`: trains on every labelled patient of the manifest into `out`
/// (`out/model` is the model; `out/checkpoint` makes a rerun resume).
pub fn train(
    manifest: &Manifest,
    mut cfg: TrainConfig,
    out: &Path,
    json: bool,
) -> anyhow::Result<surgforge_segment::TrainSummary> {
    let cases = labelled_cases(manifest)?;
    cfg.labels = manifest_label_specs(manifest);
    cfg.architecture.num_classes = cfg.labels.len();
    if cases.len() <= cfg.validation_cases {
        anyhow::bail!(
            "{}: {} labelled patients leave none to train on after {} validation cases (validation_cases)",
            manifest.path.display(),
            cases.len(),
            cfg.validation_cases
        );
    }
    let pairs: Vec<(Volume<i16>, LabelMap)> = cases.into_iter().map(|(_, c, l)| (c, l)).collect();
    let total = (cfg.epochs * cfg.iterations_per_epoch) as u64;
    let bar = (!json && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} it  eta {eta}  {msg}")
                .expect("a valid template")
                .progress_chars("=> "),
        );
        b
    });
    let iterations = cfg.iterations_per_epoch as u64;
    let summary = surgforge_segment::train(&pairs, &cfg, out, |event| {
        if json {
            println!("{}", serde_json::to_string(&event).unwrap_or_default());
            return;
        }
        match (&event, &bar) {
            (TrainEvent::Iteration { epoch, iteration, loss }, Some(b)) => {
                b.set_position(*epoch as u64 * iterations + *iteration as u64 + 1);
                b.set_message(format!("epoch {epoch} loss {loss:.4}"));
            }
            (TrainEvent::Iteration { .. }, None) => {}
            (other, Some(b)) => b.println(serde_json::to_string(other).unwrap_or_default()),
            (other, None) => eprintln!("{}", serde_json::to_string(other).unwrap_or_default()),
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(summary)
}

/// One patient's row of `pipeline segmenter eval`.
#[derive(Debug, Clone, Serialize)]
pub struct EvalRow {
    pub patient: String,
    pub labels: BTreeMap<String, LabelAgreement>,
    pub seconds: f64,
}

/// The whole evaluation: per patient, and per label the mean Dice and mean HD95 (over the patients
/// where both maps hold the label).
#[derive(Debug, Clone, Serialize)]
pub struct EvalTable {
    pub model: String,
    pub model_path: PathBuf,
    pub rows: Vec<EvalRow>,
    pub mean_dice: BTreeMap<String, f64>,
    pub mean_hd95_mm: BTreeMap<String, Option<f64>>,
}

/// The model `pipeline segmenter eval` uses: `--model`, else `[stages.segment] model`.
pub fn eval_model(manifest: &Manifest, model: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(m) = model {
        return Ok(m.to_path_buf());
    }
    let table = manifest.stages.get(surgforge_segment::stage::NAME).cloned().unwrap_or_default();
    let params: SegmentParams =
        table.try_into().map_err(|e| anyhow::anyhow!("{}: [stages.segment]: {e}", manifest.path.display()))?;
    params
        .model
        .map(|m| manifest.base_dir().join(m))
        .ok_or_else(|| anyhow::anyhow!("{}: no model: give --model or [stages.segment] model", manifest.path.display()))
}

/// `pipeline segmenter eval`: segments every labelled patient and compares with the provided labels.
pub fn evaluate(manifest: &Manifest, model_path: &Path, opts: &InferenceOptions) -> anyhow::Result<EvalTable> {
    let model = Model::load(model_path, &cpu_device())?;
    model.check_labels(&manifest.labels).map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
    let mut rows = Vec::new();
    for (patient, ct, provided) in labelled_cases(manifest)? {
        let started = std::time::Instant::now();
        let predicted =
            surgforge_segment::segment(&ct, &model, opts).map_err(|e| anyhow::anyhow!("patient {patient}: {e}"))?;
        let labels = agreement(&predicted, &provided, &manifest.labels);
        rows.push(EvalRow { patient, labels, seconds: started.elapsed().as_secs_f64() });
    }
    let mut mean_dice = BTreeMap::new();
    let mut mean_hd95_mm = BTreeMap::new();
    for name in manifest.labels.keys() {
        let dices: Vec<f64> = rows.iter().map(|r| r.labels[name].dice).collect();
        mean_dice.insert(name.clone(), dices.iter().sum::<f64>() / dices.len() as f64);
        let hds: Vec<f64> = rows.iter().filter_map(|r| r.labels[name].hd95_mm).collect();
        mean_hd95_mm.insert(name.clone(), (!hds.is_empty()).then(|| hds.iter().sum::<f64>() / hds.len() as f64));
    }
    Ok(EvalTable {
        model: model.description.name.clone(),
        model_path: model_path.to_path_buf(),
        rows,
        mean_dice,
        mean_hd95_mm,
    })
}

/// `pipeline segmenter train | eval | import-nnunet`.
pub fn command(command: super::SegmenterCommand) -> anyhow::Result<ExitCode> {
    match command {
        super::SegmenterCommand::ImportNnunet { dir, configuration, folds, checkpoint, out, json } => {
            let opts = surgforge_segment::nnunet::ImportOptions { configuration, folds, checkpoint };
            match surgforge_segment::nnunet::import_nnunet(&dir, &opts, &out) {
                Ok(imported) => {
                    if json {
                        println!("{}", serde_json::to_string_pretty(&imported)?);
                    } else {
                        let labels: Vec<String> =
                            imported.labels.iter().map(|l| format!("{} = {}", l.name, l.value)).collect();
                        println!(
                            "imported {} ({}, trainer {}, configuration {}, folds {}; {} parameters per fold) -> {}",
                            dir.display(),
                            imported.network_class_name.rsplit('.').next().unwrap_or(""),
                            imported.trainer,
                            imported.configuration,
                            imported.folds.join(","),
                            imported.parameters,
                            imported.model.display()
                        );
                        let kind = if imported.regions.is_empty() { "labels" } else { "labels (from regions)" };
                        println!("{kind}: {}", labels.join(", "));
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    if json {
                        println!("{}", serde_json::json!({ "error": e.to_string() }));
                    } else {
                        eprintln!("error: {e}");
                    }
                    Ok(ExitCode::from(1))
                }
            }
        }
        super::SegmenterCommand::Train {
            manifest,
            out,
            config,
            name,
            epochs,
            iterations_per_epoch,
            time_limit_s,
            json,
        } => {
            let manifest = super::load(&manifest)?;
            let mut cfg: TrainConfig = match &config {
                Some(path) => {
                    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
                }
                None => TrainConfig::default(),
            };
            if let Some(n) = name {
                cfg.name = n;
            }
            if let Some(e) = epochs {
                cfg.epochs = e;
            }
            if let Some(i) = iterations_per_epoch {
                cfg.iterations_per_epoch = i;
            }
            cfg.time_limit_s = time_limit_s.or(cfg.time_limit_s);
            let out = out.unwrap_or_else(|| manifest.out.join("segmenter").join(&cfg.name));
            match train(&manifest, cfg, &out, json) {
                Ok(summary) => {
                    if json {
                        println!("{}", serde_json::json!({ "event": "finished", "summary": summary }));
                    } else {
                        println!("{}", serde_json::to_string_pretty(&summary)?);
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    Ok(ExitCode::from(1))
                }
            }
        }
        super::SegmenterCommand::Eval { manifest, model, inference, json } => {
            let manifest = super::load(&manifest)?;
            let model = eval_model(&manifest, model.as_deref())?;
            let opts = inference.options()?;
            let table = match evaluate(&manifest, &model, &opts) {
                Ok(t) => t,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    return Ok(ExitCode::from(1));
                }
            };
            if json {
                println!("{}", serde_json::to_string_pretty(&table)?);
                return Ok(ExitCode::SUCCESS);
            }
            let names: Vec<&String> = manifest.labels.keys().collect();
            let head: Vec<String> = names.iter().map(|n| format!("{n} Dice  HD95 mm")).collect();
            println!("model {} ({})", table.model, table.model_path.display());
            println!("{:<16} {}", "patient", head.join("  "));
            let cell =
                |d: f64, h: Option<f64>| format!("{d:>6.4} {:>8}", h.map_or("-".to_string(), |h| format!("{h:.2}")));
            for r in &table.rows {
                let cells: Vec<String> = names.iter().map(|n| cell(r.labels[*n].dice, r.labels[*n].hd95_mm)).collect();
                println!("{:<16} {}", r.patient, cells.join("  "));
            }
            let means: Vec<String> = names.iter().map(|n| cell(table.mean_dice[*n], table.mean_hd95_mm[*n])).collect();
            println!("{:<16} {}", "mean", means.join("  "));
            Ok(ExitCode::SUCCESS)
        }
    }
}
