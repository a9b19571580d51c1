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
        /// Print progress events and the summary as JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate a trained policy offline on a split of a dataset version: every frame ends a window
    /// and the predicted next state is compared with the recorded one.
    Eval {
        /// A policy directory (OUT/model of `pipeline policy train`).
        #[arg(long, value_name = "DIR")]
        model: PathBuf,
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// The split to evaluate (train, validation or test).
        #[arg(long, default_value = "test")]
        split: String,
        /// Print the metrics as JSON.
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
    resume: bool,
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
    let summary = surgforge_policy::train(&train, &validation, cfg, out, resume, |event| {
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

fn eval(model: &Path, dataset: &Path, split: &str) -> anyhow::Result<serde_json::Value> {
    let device = surgforge_segment::cpu_device();
    let policy = SavedPolicy::load(model, &device)?;
    let data = surgforge_policy::load(dataset, &[split], &policy.description.config)?;
    let m = surgforge_policy::evaluate(&policy, &data, policy.description.config.train.batch_size);
    Ok(serde_json::json!({
        "model": model,
        "dataset": data.dataset,
        "split": split,
        "position_mae_cm": m.position_mae_cm(),
        "metrics": m,
    }))
}

pub fn command(cmd: PolicyCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        PolicyCommand::Train { dataset, config, out, epochs, resume, json } => {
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
            match train(&dataset, &cfg, &out, resume, json) {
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
        PolicyCommand::Eval { model, dataset, split, json } => match eval(&model, &dataset, &split) {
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
                        "  position MAE   cauter {:.3} cm   grasper {:.3} cm",
                        m["cauter_position_mae_cm"].as_f64().unwrap_or(f64::NAN),
                        m["grasper_position_mae_cm"].as_f64().unwrap_or(f64::NAN)
                    );
                    println!(
                        "  position error cauter {:.3} cm   grasper {:.3} cm",
                        m["cauter_position_error_cm"].as_f64().unwrap_or(f64::NAN),
                        m["grasper_position_error_cm"].as_f64().unwrap_or(f64::NAN)
                    );
                    println!(
                        "  orientation    cauter {:.2} deg  grasper {:.2} deg",
                        m["cauter_orientation_error_deg"].as_f64().unwrap_or(f64::NAN),
                        m["grasper_orientation_error_deg"].as_f64().unwrap_or(f64::NAN)
                    );
                    println!(
                        "  jaw {:.2} deg   cutting flag accuracy {:.1} %",
                        m["grasper_jaw_error_deg"].as_f64().unwrap_or(f64::NAN),
                        100.0 * m["cutting_accuracy"].as_f64().unwrap_or(f64::NAN)
                    );
                }
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                eprintln!("error: {e:#}");
                Ok(ExitCode::from(1))
            }
        },
    }
}
