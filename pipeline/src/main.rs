//! The `pipeline` command line.

use anyhow::Context;
use clap::{Parser, Subcommand};
use pipeline::manifest::{Manifest, Patient};
use pipeline::progress::Reporter;
use pipeline::runner::{RunOptions, run};
use pipeline::stages::{self, Stage};
use std::path::PathBuf;
use std::process::ExitCode;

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

fn load(path: &PathBuf) -> anyhow::Result<Manifest> {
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

fn dispatch(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Run { manifest, patients, stage, jobs, force, keep_going, wait, json } => {
            let manifest = load(&manifest)?;
            let selected = select(&manifest, &patients)?;
            let stages: Vec<&'static dyn Stage> = match &stage {
                None => stages::all(),
                Some(s) => stages::closure(s).ok_or_else(|| {
                    let known: Vec<_> = stages::all().iter().map(|s| s.name()).collect();
                    anyhow::anyhow!("--stage {s:?}: no such stage (known: {})", known.join(", "))
                })?,
            };
            let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let reporter = Reporter::new(json, (selected.len() * stages.len()) as u64);
            let opts = RunOptions { stages, jobs, force, keep_going, wait };
            let summary = run(&manifest, &selected, &opts, &reporter);
            if summary.failures.is_empty() {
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
