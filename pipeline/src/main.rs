//! The `pipeline` command line.

use anyhow::Context;
use clap::{Parser, Subcommand};
use pipeline::manifest::{Manifest, Patient};
use pipeline::progress::Reporter;
use pipeline::runner::{RunOptions, run};
use pipeline::stages::{self, Stage};
use std::path::PathBuf;
use std::process::ExitCode;
use surgforge_segment::{SegmentParams, TrainConfig};

/// surgforge: imitation-learning datasets for surgical robots from patients' CT scans.
#[derive(Parser)]
#[command(name = "pipeline", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build every stage that is not up to date for the manifest's patients.
    Run {
        #[arg(long)]
        manifest: PathBuf,
        /// Only this patient (repeatable).
        #[arg(long = "patient", value_name = "ID")]
        patients: Vec<String>,
        /// Run only up to this stage (and the stages it needs).
        #[arg(long)]
        stage: Option<String>,
        /// Patients processed at once (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Re-run stages even when their results are up to date.
        #[arg(long)]
        force: bool,
        /// After a patient fails, go on with the others (exit code 1 at the end).
        #[arg(long)]
        keep_going: bool,
        /// Wait for patients locked by another run instead of skipping them as failed.
        #[arg(long)]
        wait: bool,
        /// Print JSON events, one per line.
        #[arg(long)]
        json: bool,
    },
    /// Package the manifest's current dataset version as releases/<name>-<version>/ (data, dataset.json,
    /// dataset card, croissant.json, SHA256SUMS); refuses to overwrite a different release of that version.
    Release {
        #[arg(long)]
        manifest: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Check a dataset version or a release: every checksum, schema, row count and cross-reference.
    Verify {
        dir: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// What changed between two dataset versions (or releases): episodes and files added, removed, changed.
    Diff {
        a: PathBuf,
        b: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Per patient and stage: fresh, stale (and why), missing or failed.
    Status {
        #[arg(long)]
        manifest: PathBuf,
        #[arg(long = "patient", value_name = "ID")]
        patients: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Check the manifest and that every input exists and is readable, without running anything.
    Validate {
        #[arg(long)]
        manifest: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Describe a file: a NIfTI image (header as stored, affine as nibabel reports it, value statistics),
    /// a DICOM series folder (the volume it makes), or a ROS bag (.mcap, .bag, rosbag2 folder: profile,
    /// per topic its type, message count, first and last log time).
    Inspect {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Mesh one organ of a label map into one file, the mesh stage on a single file; prints the QA record
    /// and the seconds of each step.
    Mesh {
        /// A label map (.nii or .nii.gz); it is reoriented to RAS+ first, as the ct stage does.
        #[arg(long)]
        labels: PathBuf,
        /// The label value to mesh.
        #[arg(long)]
        label: u8,
        /// Output file; its extension picks the format: .ply, .obj, .stl or .glb.
        #[arg(long)]
        out: PathBuf,
        /// A `[stages.mesh]` parameter as KEY=VALUE in TOML syntax (repeatable), e.g.
        /// `--set decimate_ratio=0.2 --set smoothing='"taubin"'`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Scripted-expert demonstrations of every patient's scene as ROS 2 bags (rosbag2 folders) in
    /// OUT/<patient>/; run `pipeline run --stage scene` first. `[stages.expert]` sets how they move.
    SynthDemos {
        #[arg(long)]
        manifest: PathBuf,
        /// Where the bags go (default: <dataset out>/synth-demos).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long = "patient", value_name = "ID")]
        patients: Vec<String>,
        /// Episodes per patient.
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
    /// Segment one CT (NIfTI file or DICOM folder) with a U-Net model into a label map on the CT's grid.
    Segment {
        #[arg(long)]
        ct: PathBuf,
        /// A model directory (model.json + weights) or its model.json.
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Sliding-window overlap in [0, 1).
        #[arg(long, default_value_t = 0.5)]
        overlap: f64,
        /// Mirroring test-time augmentation (8 passes in 3D).
        #[arg(long)]
        mirroring: bool,
        #[arg(long)]
        json: bool,
    },
    /// Train the U-Net on the manifest's labelled patients, or evaluate a model against their labels.
    Segmenter {
        #[command(subcommand)]
        command: SegmenterCommand,
    },
    /// Write phantom abdominal CTs with labels in the KiTS23 case layout.
    SynthCt {
        /// Directory that receives case_NNNNN/ folders.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 4)]
        cases: usize,
        /// Number of the first case.
        #[arg(long, default_value_t = 0)]
        first: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Voxels along x,y,z.
        #[arg(long, value_delimiter = ',', default_value = "512,512,128")]
        shape: Vec<usize>,
        /// Voxel size along x,y,z in mm.
        #[arg(long, value_delimiter = ',', default_value = "0.8,0.8,2.5")]
        spacing: Vec<f64>,
        /// Add a cyst (label 3).
        #[arg(long)]
        cyst: bool,
        /// Noise standard deviation in HU.
        #[arg(long, default_value_t = 20.0)]
        noise: f64,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum SegmenterCommand {
    /// Train on every patient with `labels` (the last `validation_cases` validate each epoch); a rerun
    /// with the same configuration resumes from OUT/checkpoint. The model is written to OUT/model.
    Train {
        #[arg(long)]
        manifest: PathBuf,
        /// Output directory (default: <dataset out>/segmenter/<name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// A TOML file with training settings (architecture, patch_size, spacing_mm, epochs,
        /// iterations_per_epoch, batch_size, learning_rate, augmentation, …); labels come from the manifest.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        name: Option<String>,
        #[arg(long)]
        epochs: Option<usize>,
        #[arg(long)]
        iterations_per_epoch: Option<usize>,
        /// Stop after the epoch during which this many seconds have passed.
        #[arg(long)]
        time_limit_s: Option<f64>,
        /// Print the training events as JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Segment every patient with `labels` and print Dice and HD95 per label, per patient and on average.
    Eval {
        #[arg(long)]
        manifest: PathBuf,
        /// The model (default: [stages.segment] model).
        #[arg(long)]
        model: Option<PathBuf>,
        #[arg(long, default_value_t = 0.5)]
        overlap: f64,
        #[arg(long)]
        mirroring: bool,
        #[arg(long)]
        json: bool,
    },
}

/// Exit codes: 0 all done, 1 some patients failed, 2 bad usage or manifest.
fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `KEY=VALUE` pairs (values in TOML syntax; a bare word counts as a string) as a table.
fn parse_sets(sets: &[String]) -> anyhow::Result<toml::Table> {
    let mut table = toml::Table::new();
    for kv in sets {
        let (k, v) = kv.split_once('=').ok_or_else(|| anyhow::anyhow!("--set {kv:?}: expected KEY=VALUE"))?;
        let doc: toml::Table = toml::from_str(&format!("v = {v}"))
            .or_else(|_| toml::from_str(&format!("v = {}", toml::Value::String(v.to_string()))))
            .map_err(|e| anyhow::anyhow!("--set {kv:?}: {e}"))?;
        table.insert(k.trim().to_string(), doc["v"].clone());
    }
    Ok(table)
}

fn mesh_one(
    labels: &std::path::Path,
    label: u8,
    out: &std::path::Path,
    set: &[String],
    json: bool,
) -> anyhow::Result<ExitCode> {
    let params: surgforge_mesh::MeshParams =
        parse_sets(set)?.try_into().map_err(|e| anyhow::anyhow!("[stages.mesh] parameters: {e}"))?;
    params.validate()?;
    let format = surgforge_mesh::MeshFormat::from_path(out)
        .ok_or_else(|| anyhow::anyhow!("{}: the extension must be .ply, .obj, .stl or .glb", out.display()))?;
    let read = std::time::Instant::now();
    let map = match surgforge_ct::nifti::read(labels).and_then(|img| {
        img.to_labels().map_err(|problem| surgforge_ct::nifti::NiftiError { path: labels.to_path_buf(), problem })
    }) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(1));
        }
    };
    let map = surgforge_ct::orient::reorient(&map, surgforge_ct::orient::reorientation_to_ras(&map.affine));
    let read_s = read.elapsed().as_secs_f64();
    let organ = match surgforge_mesh::mesh_organ(&map, label, &params) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {}: {e}", labels.display());
            return Ok(ExitCode::from(1));
        }
    };
    let write = std::time::Instant::now();
    surgforge_mesh::write_mesh(out, &organ.mesh, format)?;
    let mut report = serde_json::to_value(&organ.report)?;
    report["seconds"]["read"] = serde_json::json!(read_s);
    report["seconds"]["write"] = serde_json::json!(write.elapsed().as_secs_f64());
    report["file"] = serde_json::json!(out);
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let qa = &organ.report.qa;
        println!(
            "{}: {} vertices, {} triangles, watertight {}, genus {}, {:.2} mL (mask {:.2} mL), mean distance {:.3} mm, {:.3} s",
            out.display(),
            qa.vertices,
            qa.triangles,
            qa.watertight,
            qa.genus,
            qa.volume_ml,
            qa.mask_volume_ml,
            qa.mean_distance_mm,
            organ.report.seconds.total
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// A single-file command's outcome: its report on stdout (`--json`, or plain lines) and exit 0, or
/// `error: ...` on stderr and exit 1.
fn single_file_report(report: Result<serde_json::Value, String>, json: bool) -> anyhow::Result<ExitCode> {
    match report {
        Ok(v) => {
            if json {
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                print_plain(&v, "");
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(1))
        }
    }
}

/// A JSON report as indented `key: value` lines.
fn print_plain(v: &serde_json::Value, indent: &str) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                match v {
                    serde_json::Value::Object(_) => {
                        println!("{indent}{k}:");
                        print_plain(v, &format!("{indent}  "));
                    }
                    _ => println!("{indent}{k}: {v}"),
                }
            }
        }
        other => println!("{indent}{other}"),
    }
}

/// The dataset stage after a successful per-patient run.
fn run_dataset(manifest: &Manifest, wait: bool, force: bool, json: bool) -> ExitCode {
    let started = std::time::Instant::now();
    match pipeline::dataset::build_dataset(manifest, wait, force) {
        Ok(pipeline::dataset::DatasetOutcome::UpToDate { dir, key }) => {
            if json {
                println!("{}", serde_json::json!({"event": "cached", "stage": "shard", "dir": dir, "key": key}));
            } else {
                println!("dataset {}: up to date", dir.display());
            }
            ExitCode::SUCCESS
        }
        Ok(pipeline::dataset::DatasetOutcome::Written { summary, key, warnings }) => {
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

fn load(path: &std::path::Path) -> anyhow::Result<Manifest> {
    Ok(Manifest::load(path)?)
}

fn select<'m>(manifest: &'m Manifest, ids: &[String]) -> anyhow::Result<Vec<&'m Patient>> {
    if ids.is_empty() {
        return Ok(manifest.patients.iter().collect());
    }
    ids.iter()
        .map(|id| {
            manifest
                .patients
                .iter()
                .find(|p| &p.id == id)
                .ok_or_else(|| anyhow::anyhow!("{}: no patient {id:?} in the manifest", manifest.path.display()))
        })
        .collect()
}

fn segmenter(command: SegmenterCommand) -> anyhow::Result<ExitCode> {
    match command {
        SegmenterCommand::Train { manifest, out, config, name, epochs, iterations_per_epoch, time_limit_s, json } => {
            let manifest = load(&manifest)?;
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
            match pipeline::segmenter::train(&manifest, cfg, &out, json) {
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
        SegmenterCommand::Eval { manifest, model, overlap, mirroring, json } => {
            let manifest = load(&manifest)?;
            let model = pipeline::segmenter::eval_model(&manifest, model.as_deref())?;
            let opts = SegmentParams { overlap, mirroring, ..SegmentParams::default() }.inference_options()?;
            let table = match pipeline::segmenter::evaluate(&manifest, &model, &opts) {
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

fn dispatch(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Run { manifest, patients, stage, jobs, force, keep_going, wait, json } => {
            let manifest = load(&manifest)?;
            let selected = select(&manifest, &patients)?;
            let dataset_too = stage.is_none() || stage.as_deref() == Some(surgforge_shard::STAGE);
            let stages: Vec<&'static dyn Stage> = match stage.as_deref() {
                None | Some(surgforge_shard::STAGE) => stages::all(),
                Some(s) => stages::closure(s).ok_or_else(|| {
                    let mut known: Vec<_> = stages::all().iter().map(|s| s.name()).collect();
                    known.push(surgforge_shard::STAGE);
                    anyhow::anyhow!("--stage {s:?}: no such stage (known: {})", known.join(", "))
                })?,
            };
            let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let reporter = Reporter::new(json, (selected.len() * stages.len()) as u64);
            let opts = RunOptions { stages, jobs, force, keep_going, wait };
            if dataset_too {
                // Checked before any patient runs: a bad [stages.shard] is a manifest error.
                pipeline::dataset::shard_params(&manifest)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", manifest.path.display()))?;
            }
            let summary = run(&manifest, &selected, &opts, &reporter);
            if summary.failures.is_empty() {
                if dataset_too {
                    return Ok(run_dataset(&manifest, wait, force, json));
                }
                return Ok(ExitCode::SUCCESS);
            }
            if !json {
                eprintln!("{} patients failed:", summary.failures.len());
                for f in &summary.failures {
                    eprintln!("  patient {}, stage {}: {}", f.patient, f.stage, f.error);
                }
                if summary.not_started > 0 {
                    eprintln!(
                        "{} patients were not started (use --keep-going to go on after a failure)",
                        summary.not_started
                    );
                }
            }
            Ok(ExitCode::from(1))
        }
        Command::Release { manifest, json } => {
            let manifest = load(&manifest)?;
            let dir = pipeline::dataset::version_dir(&manifest);
            if !dir.join("dataset.json").exists() {
                eprintln!(
                    "error: {}: no dataset version {} yet; run `pipeline run` first",
                    dir.display(),
                    manifest.dataset.version
                );
                return Ok(ExitCode::from(1));
            }
            match surgforge_shard::release(&dir, &manifest.out.join("releases")) {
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
        Command::Verify { dir, json } => {
            let problems = surgforge_shard::verify(&dir);
            if json {
                let list: Vec<_> =
                    problems.iter().map(|p| serde_json::json!({"path": p.path, "what": p.what})).collect();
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
        Command::Diff { a, b, json } => match surgforge_shard::diff(&a, &b) {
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
        },
        Command::Status { manifest, patients, json } => {
            let manifest = load(&manifest)?;
            let selected = select(&manifest, &patients)?;
            let rows = pipeline::status::status(&manifest, &selected, &stages::all());
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                for r in &rows {
                    let why =
                        if r.reasons.is_empty() { String::new() } else { format!("  ({})", r.reasons.join("; ")) };
                    println!("{:<20} {:<8} {:<8}{why}", r.patient, r.stage, r.state);
                }
            }
            let failed = rows.iter().any(|r| r.state == "failed");
            Ok(if failed { ExitCode::from(1) } else { ExitCode::SUCCESS })
        }
        Command::Validate { manifest, json } => {
            let manifest = load(&manifest)?;
            let problems = pipeline::validate::validate(&manifest);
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
        Command::Inspect { file, json } => single_file_report(pipeline::inspect::inspect(&file), json),
        Command::SynthDemos { manifest, out, patients, episodes, seed, json } => {
            let manifest = load(&manifest)?;
            let selected = select(&manifest, &patients)?;
            let table = manifest.stages.get("expert").cloned().unwrap_or_default();
            let params: surgforge_expert::ExpertParams =
                table.try_into().map_err(|e| anyhow::anyhow!("{}: [stages.expert]: {e}", manifest.path.display()))?;
            let out = out.unwrap_or_else(|| manifest.out.join("synth-demos"));
            let mut failed = 0;
            for p in selected {
                let scene = pipeline::store::PatientStore::new(&manifest.out, &p.id).stage_dir("scene");
                if !scene.join("scene.json").exists() {
                    eprintln!(
                        "patient {}: no scene at {}; run `pipeline run --stage scene` first",
                        p.id,
                        scene.display()
                    );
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
                                    serde_json::json!({"patient": p.id, "episode": e.id, "dir": e.dir, "frames": e.frames, "bytes": e.bytes})
                                );
                            } else {
                                println!(
                                    "{} {}: {} frames, {} bytes in {}",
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
        Command::Segment { ct, model, out, overlap, mirroring, json } => {
            let opts = SegmentParams { overlap, mirroring, ..SegmentParams::default() }.inference_options()?;
            let report = pipeline::segmenter::segment_file(&ct, &model, &out, &opts).map_err(|e| format!("{e:#}"));
            single_file_report(report, json)
        }
        Command::Segmenter { command } => segmenter(command),
        Command::Mesh { labels, label, out, set, json } => mesh_one(&labels, label, &out, &set, json),
        Command::SynthCt { out, cases, first, seed, shape, spacing, cyst, noise, json } => {
            let shape: [usize; 3] = shape.try_into().map_err(|_| anyhow::anyhow!("--shape needs three numbers"))?;
            let spacing: [f64; 3] = spacing.try_into().map_err(|_| anyhow::anyhow!("--spacing needs three numbers"))?;
            let params = surgforge_ct::phantom::PhantomParams { shape, spacing, seed, cyst, noise_hu: noise };
            let made = pipeline::synth::synth_ct(&out, cases, first, &params)
                .with_context(|| format!("writing phantoms into {}", out.display()))?;
            if json {
                println!("{}", serde_json::json!({ "out": out, "cases": made }));
            } else {
                println!("wrote {} phantom cases into {}", made.len(), out.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
