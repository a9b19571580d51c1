//! `pipeline policy`: the ViT-LSTM policy (`surgforge-policy`) on a dataset version — training it on
//! the train split (validating on the validation split each epoch) and evaluating it offline on a
//! held-out split.
//!
//! Exit codes: 0 done; 1 a dataset, config or model that cannot be used (`error: …` names it);
//! 2 bad usage.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;
use surgforge_policy::{PolicyConfig, SavedPolicy, TrainEvent};

/// `--device`, shared by the policy commands.
#[derive(clap::Args)]
pub struct DeviceArg {
    /// Where the network computes: cpu (every build), wgpu[:N] or cuda[:N] (builds with the
    /// `wgpu` / `cuda` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Subcommand)]
pub enum PolicyCommand {
    /// Train on the dataset's train split, validating on its validation split after every epoch;
    /// the best model (by validation loss) is OUT/model, OUT/checkpoint makes `--resume` continue
    /// and OUT/history.json has every epoch's losses and validation MAE.
    Train {
        /// A dataset version directory (<out>/dataset/<version>/) or a release.
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// A TOML file: [network] and [train] tables (every field defaults to the study's setting;
        /// see stages/policy/README.md).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Override train.epochs.
        #[arg(long)]
        epochs: Option<usize>,
        /// Continue from OUT/checkpoint (its config must be this one but for epochs and the time limit).
        #[arg(long)]
        resume: bool,
        #[command(flatten)]
        device: DeviceArg,
        /// Start the ViT from a pretrained checkpoint (safetensors, timm or Hugging Face transformers
        /// names; an RGB one is widened to RGB-D, other position grids resampled) instead of random
        /// weights. Its width, depth, patch and MLP sizes and heads must be the config's.
        #[arg(long, value_name = "FILE")]
        vit_weights: Option<PathBuf>,
        /// Print progress events and the summary as JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate a trained policy offline on a split of a dataset version: every frame ends a window
    /// and the predicted next state is compared with the recorded one. Beside it, in the same
    /// report: the mean-trajectory baseline (the train split's actions averaged frame by frame),
    /// holding the last action (what copying the input scores at 30 Hz) and any --baseline models
    /// (e.g. the same network trained with window = 1).
    Eval {
        /// A policy directory (OUT/model of `pipeline policy train`).
        #[arg(long, value_name = "DIR")]
        model: PathBuf,
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// The split to evaluate (train, validation or test).
        #[arg(long, default_value = "test")]
        split: String,
        /// More trained policies to report beside it.
        #[arg(long, value_name = "DIR")]
        baseline: Vec<PathBuf>,
        #[command(flatten)]
        device: DeviceArg,
        /// Print the metrics as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Run a trained policy in closed loop in the environment of each held-out scene (the scenes a
    /// dataset version holds for its split's episodes), each prediction fed back as the next step's
    /// previous action, until the episode succeeds or fails; prints the success rate and each
    /// failure's reason, per environment, with the mean-trajectory baseline beside it.
    Rollout {
        #[arg(long, value_name = "DIR")]
        model: PathBuf,
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        #[arg(long, default_value = "test")]
        split: String,
        /// At most this many environments (all of the split's by default).
        #[arg(long)]
        environments: Option<usize>,
        /// The environment's parameters (TOML, surgforge-sim's SimParams); the rendered size is the
        /// recorded frames' unless the file sets it. Give the camera's fov_y_deg here when the
        /// demonstrations were recorded with another than the scene camera's.
        #[arg(long, value_name = "FILE")]
        params: Option<PathBuf>,
        /// Seed of the environment's randomisation (off unless the parameters turn it on).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write every rollout's actions here, one JSON file per environment and controller
        /// (`<patient>__<scene>__<controller>.json`: the 16-value action of every step).
        #[arg(long, value_name = "DIR")]
        trajectories: Option<PathBuf>,
        /// Leave out the baselines (the mean trajectory, and the scene's recorded demonstration
        /// replayed).
        #[arg(long)]
        no_baseline: bool,
        #[command(flatten)]
        device: DeviceArg,
        #[arg(long)]
        json: bool,
    },
}

fn read_config(path: Option<&Path>) -> anyhow::Result<PolicyConfig> {
    match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            PolicyConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
        }
        None => Ok(PolicyConfig::default()),
    }
}

fn train(
    dataset: &Path,
    cfg: &PolicyConfig,
    out: &Path,
    opts: &surgforge_policy::TrainOptions,
    json: bool,
) -> anyhow::Result<serde_json::Value> {
    let train = surgforge_policy::load(dataset, &["train"], cfg)?;
    let validation = match surgforge_policy::load(dataset, &["validation"], cfg) {
        Ok(v) => v,
        Err(surgforge_policy::PolicyError::Dataset { reason, .. }) if reason.starts_with("no episode") => {
            surgforge_policy::PolicyData {
                episodes: Vec::new(),
                normalizer: train.normalizer.clone(),
                dataset: train.dataset.clone(),
            }
        }
        Err(e) => return Err(e.into()),
    };
    let bar = (!json && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  eta {eta}  {msg}")
                .expect("a valid template")
                .progress_chars("=> "),
        );
        b
    });
    let summary = surgforge_policy::train_with(&train, &validation, cfg, out, opts, |event| {
        if json {
            println!("{}", serde_json::to_string(&event).unwrap_or_default());
            return;
        }
        match (&event, &bar) {
            (TrainEvent::Step { epoch, step, steps, loss }, Some(b)) => {
                b.set_length(*steps as u64);
                b.set_position(*step as u64 + 1);
                b.set_message(format!("epoch {epoch} loss {loss:.4}"));
            }
            (TrainEvent::Step { .. }, None) => {}
            (TrainEvent::Epoch { record }, b) => {
                let mae = record
                    .validation
                    .as_ref()
                    .map(|m| {
                        format!(
                            "validation MAE cauter {:.2} cm, grasper {:.2} cm",
                            m.cauter_position_mae_cm, m.grasper_position_mae_cm
                        )
                    })
                    .unwrap_or_else(|| "no validation split".into());
                let line = format!(
                    "epoch {} loss {:.4} validation loss {} {mae} lr {:.1e} {:.0} samples/s",
                    record.epoch,
                    record.train_loss,
                    record.validation_loss.map(|l| format!("{l:.4}")).unwrap_or_else(|| "-".into()),
                    record.learning_rate,
                    record.samples_per_s
                );
                match b {
                    Some(b) => b.println(line),
                    None => eprintln!("{line}"),
                }
            }
            (other, Some(b)) => b.println(serde_json::to_string(other).unwrap_or_default()),
            (other, None) => eprintln!("{}", serde_json::to_string(other).unwrap_or_default()),
        }
    })?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(serde_json::json!({ "event": "finished", "model": out.join("model"), "summary": summary }))
}

fn metrics_row(name: &str, m: &surgforge_policy::OfflineMetrics) -> serde_json::Value {
    serde_json::json!({ "name": name, "position_mae_cm": m.position_mae_cm(), "metrics": m })
}

fn eval(
    model: &Path,
    dataset: &Path,
    split: &str,
    baselines: &[PathBuf],
    device: &str,
) -> anyhow::Result<serde_json::Value> {
    let device = surgforge_policy::device(device)?;
    let policy = SavedPolicy::load(model, &device)?;
    let cfg = &policy.description.config;
    let data = surgforge_policy::load(dataset, &[split], cfg)?;
    let m = surgforge_policy::evaluate(&policy, &data, cfg.train.batch_size);
    let mut rows = vec![metrics_row(&format!("policy (w = {})", cfg.network.window), &m)];
    for b in baselines {
        let other = SavedPolicy::load(b, &device)?;
        let (n, o) = (&cfg.network, &other.description.config.network);
        // The split's frames are decoded again only for a model that sees them otherwise.
        let reloaded;
        let d = if (n.image_size, n.use_depth, n.depth_scale_mm) == (o.image_size, o.use_depth, o.depth_scale_mm) {
            &data
        } else {
            reloaded = surgforge_policy::load(dataset, &[split], &other.description.config)?;
            &reloaded
        };
        let bm = surgforge_policy::evaluate(&other, d, other.description.config.train.batch_size);
        rows.push(metrics_row(&format!("{} (w = {})", b.display(), other.description.config.network.window), &bm));
    }
    let mean = surgforge_policy::MeanTrajectory::fit(&surgforge_policy::load_trajectories(dataset, &["train"])?);
    rows.push(metrics_row("mean trajectory", &surgforge_policy::evaluate_mean_trajectory(&mean, &data)));
    rows.push(metrics_row("hold the last action", &surgforge_policy::evaluate_hold(&data)));
    Ok(serde_json::json!({
        "model": model,
        "dataset": data.dataset,
        "split": split,
        "position_mae_cm": m.position_mae_cm(),
        "metrics": m,
        "rows": rows,
    }))
}

struct RolloutArgs<'a> {
    model: &'a Path,
    dataset: &'a Path,
    split: &'a str,
    environments: Option<usize>,
    params: Option<&'a Path>,
    seed: u64,
    baseline: bool,
    trajectories: Option<&'a Path>,
    device: &'a str,
    json: bool,
}

/// `dir/<patient>__<scene>__<controller>.json`: the rollout's outcome and every action stepped.
fn write_trajectory(dir: &Path, r: &surgforge_policy::Rollout, control_hz: f64) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let tidy = |s: &str| {
        s.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect::<String>()
    };
    let name = format!("{}__{}.json", r.environment.replace('/', "__"), r.controller);
    let path = dir.join(tidy(&name));
    let v = serde_json::json!({
        "environment": r.environment,
        "controller": r.controller,
        "success": r.success,
        "failure": r.failure,
        "control_hz": control_hz,
        "actions": r.actions,
    });
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string(&v)? + "\n").map_err(|e| anyhow::anyhow!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

fn rollouts(a: &RolloutArgs) -> anyhow::Result<serde_json::Value> {
    use surgforge_policy::{Controller, MeanTrajectory, PolicyController, Replay};
    let device = surgforge_policy::device(a.device)?;
    let policy = SavedPolicy::load(a.model, &device)?;
    let cfg = &policy.description.config;
    let data = surgforge_policy::load(a.dataset, &[a.split], cfg)?;
    let mut envs = surgforge_policy::environments(a.dataset, &data);
    envs.truncate(a.environments.unwrap_or(usize::MAX));
    // `set`: which of width and height the file sets (the recorded frames' size otherwise).
    let (file_params, set) = super::sim::read_params_and_keys(a.params).map_err(|e| anyhow::anyhow!(e))?;
    let mean = if a.baseline {
        Some(MeanTrajectory::fit(&surgforge_policy::load_trajectories(a.dataset, &["train"])?))
    } else {
        None
    };
    let mut results = Vec::new();
    for e in &envs {
        let mut params = file_params.clone();
        if !set.contains("width") {
            params.width = e.frame_size.0;
        }
        if !set.contains("height") {
            params.height = e.frame_size.1;
        }
        let hz = params.control_hz;
        let mut env =
            surgforge_sim::Env::load(&e.dir, params).map_err(|err| anyhow::anyhow!("{}: {err}", e.dir.display()))?;
        let mut controllers: Vec<Box<dyn Controller + '_>> = vec![Box::new(PolicyController::new(&policy))];
        if let Some(m) = &mean {
            controllers.push(Box::new(m.clone()));
            controllers.push(Box::new(Replay { actions: data.episodes[e.episode].actions.clone() }));
        }
        for c in controllers.iter_mut() {
            let r = surgforge_policy::rollout(&mut env, c.as_mut(), &e.name, &e.start, a.seed)?;
            if let Some(dir) = a.trajectories {
                write_trajectory(dir, &r, hz)?;
            }
            if !a.json {
                eprintln!(
                    "{:<40} {:<22} {:<20} coverage {:>5.1} %  {:>5.1} s",
                    r.environment,
                    r.controller,
                    r.failure.clone().unwrap_or_else(|| "success".into()),
                    100.0 * r.metrics.path_coverage,
                    r.metrics.duration_s
                );
            }
            results.push(r);
        }
    }
    let mut summary = std::collections::BTreeMap::new();
    for r in &results {
        let e = summary.entry(r.controller.clone()).or_insert((
            0usize,
            0usize,
            std::collections::BTreeMap::<String, usize>::new(),
        ));
        e.0 += 1;
        if r.success {
            e.1 += 1;
        } else {
            *e.2.entry(r.failure.clone().unwrap_or_default()).or_default() += 1;
        }
    }
    let summary: Vec<serde_json::Value> = summary
        .into_iter()
        .map(|(c, (n, ok, fails))| {
            serde_json::json!({ "controller": c, "environments": n, "successes": ok, "success_rate": ok as f64 / n.max(1) as f64, "failures": fails })
        })
        .collect();
    Ok(
        serde_json::json!({ "model": a.model, "dataset": data.dataset, "split": a.split, "summary": summary, "rollouts": results }),
    )
}

pub fn command(cmd: PolicyCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        PolicyCommand::Train { dataset, config, out, epochs, resume, device, vit_weights, json } => {
            let mut cfg = match read_config(config.as_deref()) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    return Ok(ExitCode::from(1));
                }
            };
            if let Some(e) = epochs {
                cfg.train.epochs = e;
            }
            let opts = match surgforge_policy::device(&device.device) {
                Ok(device) => surgforge_policy::TrainOptions { resume, vit_weights: vit_weights.as_deref(), device },
                Err(e) => {
                    eprintln!("error: {e:#}");
                    return Ok(ExitCode::from(1));
                }
            };
            match train(&dataset, &cfg, &out, &opts, json) {
                Ok(v) => {
                    if json {
                        println!("{v}");
                    } else {
                        println!("{}", serde_json::to_string_pretty(&v["summary"])?);
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    Ok(ExitCode::from(1))
                }
            }
        }
        PolicyCommand::Eval { model, dataset, split, baseline, device, json } => {
            match eval(&model, &dataset, &split, &baseline, &device.device) {
                Ok(v) => {
                    if json {
                        println!("{}", serde_json::to_string_pretty(&v)?);
                    } else {
                        let m = &v["metrics"];
                        println!(
                            "{} on {} ({} split, {} frames of {} episodes)",
                            model.display(),
                            v["dataset"],
                            split,
                            m["frames"],
                            m["episodes"]
                        );
                        println!(
                            "{:<36} {:>10} {:>10} {:>10} {:>10} {:>8} {:>8}",
                            "MAE / error", "cauter cm", "grasper cm", "cauter deg", "grasp deg", "jaw deg", "cutting"
                        );
                        let f = |r: &serde_json::Value, k: &str| r["metrics"][k].as_f64().unwrap_or(f64::NAN);
                        for r in v["rows"].as_array().into_iter().flatten() {
                            println!(
                                "{:<36} {:>10.3} {:>10.3} {:>10.2} {:>10.2} {:>8.2} {:>7.1}%",
                                r["name"].as_str().unwrap_or(""),
                                f(r, "cauter_position_mae_cm"),
                                f(r, "grasper_position_mae_cm"),
                                f(r, "cauter_orientation_error_deg"),
                                f(r, "grasper_orientation_error_deg"),
                                f(r, "grasper_jaw_error_deg"),
                                100.0 * f(r, "cutting_accuracy")
                            );
                        }
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    Ok(ExitCode::from(1))
                }
            }
        }
        PolicyCommand::Rollout {
            model,
            dataset,
            split,
            environments,
            params,
            seed,
            trajectories,
            no_baseline,
            device,
            json,
        } => {
            let args = RolloutArgs {
                model: &model,
                dataset: &dataset,
                split: &split,
                environments,
                params: params.as_deref(),
                seed,
                baseline: !no_baseline,
                trajectories: trajectories.as_deref(),
                device: &device.device,
                json,
            };
            match rollouts(&args) {
                Ok(v) => {
                    if json {
                        println!("{}", serde_json::to_string_pretty(&v)?);
                    } else {
                        for s in v["summary"].as_array().into_iter().flatten() {
                            println!(
                                "{:<24} {} of {} environments succeeded ({:.0} %); failures: {}",
                                s["controller"].as_str().unwrap_or(""),
                                s["successes"],
                                s["environments"],
                                100.0 * s["success_rate"].as_f64().unwrap_or(0.0),
                                s["failures"]
                            );
                        }
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    Ok(ExitCode::from(1))
                }
            }
        }
    }
}
