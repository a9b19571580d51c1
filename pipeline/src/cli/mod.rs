//! The `pipeline` command line: the clap definitions and the dispatch to one module per command
//! family. `main.rs` only parses and exits with the code this returns.
//!
//! Exit codes: 0 all done, 1 some patients (or the one file) failed, 2 bad usage or manifest.

pub mod dataset;
pub mod export;
pub mod guidance;
mod guidance_bag;
pub mod init;
pub mod inspect;
pub mod mesh;
pub mod policy;
pub mod run;
pub mod segmenter;
pub mod sim;
pub mod status;
pub mod submit;
pub mod synth;
pub mod validate;

use crate::manifest::{Manifest, Patient};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use surgforge_segment::SegmentParams;

/// surgforge: imitation-learning datasets for surgical robots from patients' CT scans.
#[derive(Parser)]
#[command(name = "pipeline", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Build every stage that is not up to date for the manifest's patients, then the dataset. With
    /// `--patient` only those patients' stages run and the dataset is left alone (`pipeline dataset`
    /// builds it); so array tasks on a cluster never contend for it.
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
        /// After a patient fails, go on with the others and build the dataset from those that
        /// succeeded (exit code 1 at the end).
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
        /// Release a version that leaves out some of the manifest's patients (dataset.json `left_out`).
        #[arg(long)]
        allow_missing: bool,
        #[arg(long)]
        json: bool,
    },
    /// Build the dataset version from every patient whose per-patient stages are fresh, leaving out
    /// (and listing, with why) the others: the job a cluster runs after its per-patient array.
    Dataset {
        #[arg(long)]
        manifest: PathBuf,
        /// Rebuild even when the dataset's key is unchanged.
        #[arg(long)]
        force: bool,
        /// Wait for another run holding the dataset lock instead of failing.
        #[arg(long)]
        wait: bool,
        #[arg(long)]
        json: bool,
    },
    /// Submit the patients that are not up to date to Slurm as one job array (each task runs
    /// `pipeline run --patient <id>`), and a dependent job (`afterany`) that runs `pipeline dataset`.
    /// Scripts go to <out>/slurm/, job logs to <out>/logs/; `pipeline status` then shows each task's
    /// state. Submits nothing when everything is up to date or still queued.
    Submit {
        #[arg(long)]
        manifest: PathBuf,
        /// Slurm partition for both jobs.
        #[arg(long)]
        partition: Option<String>,
        /// Time limit of each array task and of the dataset job, in Slurm's syntax (e.g. 2:00:00).
        #[arg(long)]
        time: Option<String>,
        /// At most this many array tasks at once.
        #[arg(long, value_name = "N")]
        array_parallel: Option<usize>,
        /// CPUs of each array task.
        #[arg(long, value_name = "N")]
        cpus_per_task: Option<usize>,
        /// Write the scripts and say what would be submitted, without calling sbatch.
        #[arg(long)]
        dry_run: bool,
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
        #[command(flatten)]
        inference: InferenceArgs,
        #[arg(long)]
        json: bool,
    },
    /// Train the U-Net on the manifest's labelled patients, or evaluate a model against their labels.
    Segmenter {
        #[command(subcommand)]
        command: SegmenterCommand,
    },
    /// Write a manifest over a folder of KiTS-style cases (KiTS23 `dataset/case_*`, KiTS19 `data/case_*`,
    /// or `case_*` directly): one patient set with labels, synthetic demonstrations per case, and what
    /// to do with cases that have no labels.
    Init {
        /// The KiTS checkout (or a folder of case_NNNNN/ folders).
        #[arg(long, value_name = "DIR")]
        kits: PathBuf,
        /// The manifest to write.
        #[arg(long)]
        out: PathBuf,
        /// Dataset name (default: the folder's name).
        #[arg(long)]
        name: Option<String>,
        #[arg(long, default_value = "0.1.0")]
        version: String,
        /// Cases without segmentation.nii.gz: skip (leave them out) or unet (segment them with --model).
        #[arg(long, default_value = "skip", value_parser = ["skip", "unet"])]
        without_labels: String,
        /// The U-Net model for `[stages.segment]`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Scripted-expert episodes per case.
        #[arg(long, default_value_t = 1)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Replace an existing manifest.
        #[arg(long)]
        force: bool,
        #[arg(long)]
        json: bool,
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
    /// Camera guidance from demonstrations: synthetic study .mat files, a Gaussian mixture fitted to
    /// their 9-D tuples (tools and camera, mm), the camera predicted from the tools by Gaussian
    /// mixture regression, and its error on held-out recordings.
    Guidance {
        #[command(subcommand)]
        command: guidance::GuidanceCommand,
    },
    /// Export a dataset version to another format: LeRobot v3.0 (parquet images or MP4 video, depth
    /// included).
    Export {
        #[command(subcommand)]
        command: export::ExportCommand,
    },
    /// The steppable tumour-removal environment: replay recorded episodes through it (success or
    /// the failure's reason, path coverage, healthy tissue cut, penetration), or render the scripted
    /// expert's run in a scene as PNG frames.
    Sim {
        #[command(subcommand)]
        command: sim::SimCommand,
    },
    /// The source study's ViT-LSTM policy on a dataset version: train it (resumable), or evaluate a
    /// trained one offline on the held-out patients (position MAE per tool in cm, orientation and
    /// jaw errors in degrees, cutting-flag accuracy).
    Policy {
        #[command(subcommand)]
        command: policy::PolicyCommand,
    },
}

#[derive(Subcommand)]
pub enum SegmenterCommand {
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
        #[command(flatten)]
        inference: InferenceArgs,
        #[arg(long)]
        json: bool,
    },
    /// Import an nnU-Net v2 result folder (plans.json, dataset.json, fold_*/checkpoint_final.pth)
    /// as a model: PlainConvUNet or ResidualEncoderUNet, the folds as an ensemble, labels or regions,
    /// inference as nnU-Net's predictor does it (stages/segment/README.md, "nnU-Net models").
    ImportNnunet {
        /// The result folder, e.g. nnUNet_results/Dataset220_KiTS2023/nnUNetTrainer__nnUNetPlans__3d_fullres.
        dir: PathBuf,
        /// The plans' configuration the folder was trained as.
        #[arg(long, default_value = "3d_fullres")]
        configuration: String,
        /// Folds to ensemble, comma-separated (default: every fold_* folder with the checkpoint).
        #[arg(long, value_delimiter = ',')]
        folds: Option<Vec<String>>,
        /// The checkpoint file in each fold folder.
        #[arg(long, default_value = "checkpoint_final.pth")]
        checkpoint: String,
        /// The model directory to write (replaced whole when it exists).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

/// How the U-Net segments (`pipeline segment`, `pipeline segmenter eval`); the defaults are
/// `[stages.segment]`'s.
#[derive(clap::Args, Debug, Clone)]
pub struct InferenceArgs {
    /// Sliding-window overlap in [0, 1).
    #[arg(long, default_value_t = SegmentParams::default().overlap)]
    pub overlap: f64,
    /// Mirroring test-time augmentation (8 passes in 3D).
    #[arg(long, default_value_t = SegmentParams::default().mirroring)]
    pub mirroring: bool,
}

impl InferenceArgs {
    /// The inference options these arguments ask for, on top of `[stages.segment]`'s defaults.
    pub fn options(&self) -> anyhow::Result<surgforge_segment::InferenceOptions> {
        Ok(SegmentParams { overlap: self.overlap, mirroring: self.mirroring, ..SegmentParams::default() }
            .inference_options()?)
    }
}

/// Runs one command.
pub fn dispatch(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Run { manifest, patients, stage, jobs, force, keep_going, wait, json } => {
            run::run(&manifest, &patients, stage.as_deref(), jobs, force, keep_going, wait, json)
        }
        Command::Release { manifest, allow_missing, json } => dataset::release(&manifest, allow_missing, json),
        Command::Dataset { manifest, force, wait, json } => {
            let manifest = load(&manifest)?;
            run::check_dataset_params(&manifest)?;
            Ok(run::run_dataset(&manifest, wait, force, json))
        }
        Command::Submit { manifest, partition, time, array_parallel, cpus_per_task, dry_run, json } => {
            let opts = crate::runner::slurm::SubmitOptions { partition, time, array_parallel, cpus_per_task, dry_run };
            submit::command(&manifest, &opts, json)
        }
        Command::Verify { dir, json } => dataset::verify(&dir, json),
        Command::Diff { a, b, json } => dataset::diff(&a, &b, json),
        Command::Status { manifest, patients, json } => status::command(&manifest, &patients, json),
        Command::Validate { manifest, json } => validate::command(&manifest, json),
        Command::Inspect { file, json } => single_file_report(inspect::inspect(&file), json),
        Command::SynthDemos { manifest, out, patients, episodes, seed, json } => {
            synth::synth_demos(&manifest, out, &patients, episodes, seed, json)
        }
        Command::Segment { ct, model, out, inference, json } => {
            let report =
                segmenter::segment_file(&ct, &model, &out, &inference.options()?).map_err(|e| format!("{e:#}"));
            single_file_report(report, json)
        }
        Command::Segmenter { command } => segmenter::command(command),
        Command::Policy { command } => policy::command(command),
        Command::Mesh { labels, label, out, set, json } => mesh::mesh_one(&labels, label, &out, &set, json),
        Command::Init { kits, out, name, version, without_labels, model, episodes, seed, force, json } => {
            let opts = init::InitOptions { kits, out, name, version, without_labels, model, episodes, seed, force };
            init::command(&opts, json)
        }
        Command::SynthCt { out, cases, first, seed, shape, spacing, cyst, noise, json } => {
            synth::synth_ct_command(&out, cases, first, seed, shape, spacing, cyst, noise, json)
        }
        Command::Guidance { command } => guidance::command(command),
        Command::Export { command } => export::command(command),
        Command::Sim { command } => sim::command(command),
    }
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

pub fn load(path: &std::path::Path) -> anyhow::Result<Manifest> {
    Ok(Manifest::load(path)?)
}

pub fn select<'m>(manifest: &'m Manifest, ids: &[String]) -> anyhow::Result<Vec<&'m Patient>> {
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
