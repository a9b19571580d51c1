//! Training: the temporal loss, Adam, the learning rate reduced on a validation plateau, a
//! checkpoint after every epoch (network, optimiser, state), resumable, the best model by
//! validation loss kept in `out/model/`.
//!
//! `out/` receives `model/` (a [`SavedPolicy`]), `checkpoint/` (`net.bpk`, `optim.bpk`,
//! `state.json`) and `history.json` (one record per epoch).

use std::path::Path;
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::PolicyConfig;
use crate::data::{self, PolicyData, Rng};
use crate::error::{PolicyError, Result};
use crate::eval::{self, OfflineMetrics};
use crate::model::Policy;
use crate::saved::{FORMAT, FORMAT_VERSION, PolicyDescription, SavedPolicy};
use crate::vit_import::{VitImport, import_vit};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub train_loss: f64,
    /// Temporal loss and offline metrics on the validation split (absent without one).
    pub validation_loss: Option<f64>,
    pub validation: Option<OfflineMetrics>,
    pub learning_rate: f64,
    pub windows: usize,
    pub seconds: f64,
    pub samples_per_s: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    config: PolicyConfig,
    epoch: usize,
    rng: Rng,
    learning_rate: f64,
    best_loss: f64,
    best_epoch: usize,
    epochs_without_better: usize,
    history: Vec<EpochRecord>,
    /// The pretrained ViT the run started from (`--vit-weights`), if any.
    #[serde(default)]
    vit_init: Option<VitImport>,
}

/// Progress, in the order it happens.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum TrainEvent {
    Prepared {
        train_windows: usize,
        validation_windows: usize,
        parameters: usize,
    },
    Resumed {
        epoch: usize,
    },
    /// The ViT's weights came from a pretrained checkpoint.
    VitImported {
        import: VitImport,
    },
    Step {
        epoch: usize,
        step: usize,
        steps: usize,
        loss: f64,
    },
    Epoch {
        record: EpochRecord,
    },
    Checkpoint,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    pub epochs: usize,
    pub best_epoch: usize,
    pub best_validation_loss: f64,
    pub history: Vec<EpochRecord>,
}

/// Writes `bytes` to `path` through `<path>.tmp` and a rename.
fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| PolicyError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| PolicyError::io(path, e))
}

fn write_json(path: &Path, v: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|e| PolicyError::io(path, e))?;
    write_file(path, (text + "\n").as_bytes())
}

/// Trains on `train` (validating on `validation`, which may be empty) into `out`; with `resume`,
/// continues from `out/checkpoint` (whose config must equal `cfg` but for `train.epochs` and
/// `train.time_limit_s`).
pub fn train(
    train: &PolicyData,
    validation: &PolicyData,
    cfg: &PolicyConfig,
    out: &Path,
    resume: bool,
    progress: impl FnMut(TrainEvent),
) -> Result<TrainSummary> {
    train_with(train, validation, cfg, out, &TrainOptions { resume, ..TrainOptions::default() }, progress)
}

/// How [`train_with`] runs.
#[derive(Debug, Clone)]
pub struct TrainOptions<'a> {
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// Start the ViT from this pretrained checkpoint (see [`crate::vit_import`]) instead of a
    /// random initialisation. A resumed run keeps the weights of its checkpoint; this must then be
    /// the file it started from (or absent).
    pub vit_weights: Option<&'a Path>,
    /// Where the network computes ([`crate::device`]); batches are assembled on the CPU.
    pub device: Device,
}

impl Default for TrainOptions<'_> {
    fn default() -> Self {
        TrainOptions { resume: false, vit_weights: None, device: Device::flex() }
    }
}

/// [`train`] with [`TrainOptions`].
pub fn train_with(
    train: &PolicyData,
    validation: &PolicyData,
    cfg: &PolicyConfig,
    out: &Path,
    opts: &TrainOptions,
    mut progress: impl FnMut(TrainEvent),
) -> Result<TrainSummary> {
    let (resume, vit_weights) = (opts.resume, opts.vit_weights);
    cfg.validate()?;
    let started = Instant::now();
    let w = cfg.network.window;
    let t = &cfg.train;
    let checkpoint = out.join("checkpoint");
    let state_path = checkpoint.join("state.json");
    let device = opts.device.clone();
    let ad = device.clone().autodiff();
    let optim_config = AdamConfig::new();
    let resumed: Option<TrainState> = if resume && state_path.exists() {
        let text = std::fs::read_to_string(&state_path).map_err(|e| PolicyError::io(&state_path, e))?;
        let s: TrainState = serde_json::from_str(&text).map_err(|e| PolicyError::io(&state_path, e))?;
        let mut same = s.config.clone();
        same.train.epochs = t.epochs;
        same.train.time_limit_s = t.time_limit_s;
        if &same != cfg {
            return Err(PolicyError::config(
                "(resume)",
                format!(
                    "{} was written with another config (only train.epochs and train.time_limit_s may change)",
                    state_path.display()
                ),
            ));
        }
        Some(s)
    } else {
        None
    };
    let (mut net, mut optim, mut state): (Policy, ModuleOptimizer, TrainState) = match resumed {
        Some(s) => {
            let net_path = checkpoint.join("net.bpk");
            let net = Policy::new(cfg, &ad)
                .try_load_file(&net_path)
                .map_err(|e| PolicyError::io(&net_path, format!("{e:?}")))?;
            let opt_path = checkpoint.join("optim.bpk");
            let optim =
                optim_config.init().load(&opt_path).map_err(|e| PolicyError::io(&opt_path, format!("{e:?}")))?;
            if let Some(v) = vit_weights {
                let bytes = std::fs::read(v).map_err(|e| PolicyError::io(v, e))?;
                let sha = crate::vit_import::sha256_hex(&bytes);
                if s.vit_init.as_ref().map(|i| i.sha256.as_str()) != Some(sha.as_str()) {
                    return Err(PolicyError::config(
                        "(resume)",
                        format!("{} was not started from the ViT checkpoint {}", state_path.display(), v.display()),
                    ));
                }
            }
            progress(TrainEvent::Resumed { epoch: s.epoch });
            (net, optim, s)
        }
        None => {
            ad.seed(t.seed);
            let mut net = Policy::new(cfg, &ad);
            let vit_init = match vit_weights {
                Some(v) => {
                    let import = import_vit(&mut net.vit, v, cfg, &ad)?;
                    progress(TrainEvent::VitImported { import: import.clone() });
                    Some(import)
                }
                None => None,
            };
            let s = TrainState {
                config: cfg.clone(),
                epoch: 0,
                rng: Rng(t.seed ^ 0x5DEE_CE66_D1CE_4E5B),
                learning_rate: t.learning_rate,
                best_loss: f64::INFINITY,
                best_epoch: 0,
                epochs_without_better: 0,
                history: Vec::new(),
                vit_init,
            };
            (net, optim_config.init(), s)
        }
    };
    let all_train = data::windows(&train.episodes, t.stride);
    if all_train.is_empty() {
        return Err(PolicyError::config("(data)", "the training split has no frames"));
    }
    let val_refs = data::windows(&validation.episodes, 1);
    let hold = (!val_refs.is_empty()).then(|| crate::evaluate_hold(validation));
    let weights = cfg.temporal_weights();
    progress(TrainEvent::Prepared {
        train_windows: all_train.len(),
        validation_windows: val_refs.len(),
        parameters: net.parameter_count(),
    });
    std::fs::create_dir_all(&checkpoint).map_err(|e| PolicyError::io(&checkpoint, e))?;
    let model_dir = out.join("model");
    let mut rng = state.rng;
    while state.epoch < t.epochs {
        let epoch_start = Instant::now();
        let epoch = state.epoch;
        let mut refs = all_train.clone();
        rng.shuffle(&mut refs);
        if t.windows_per_epoch > 0 {
            refs.truncate(t.windows_per_epoch);
        }
        let steps = refs.len().div_ceil(t.batch_size);
        let mut loss_sum = 0.0;
        for (step, chunk) in refs.chunks(t.batch_size).enumerate() {
            // The history noise of this step, from a generator of (seed, epoch, step): the same on resume.
            let mut noise_rng = Rng(t.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (step as u64) << 32);
            let noise = (t.history_noise > 0.0).then_some((&mut noise_rng, t.history_noise));
            let b = data::batch(train, chunk, w, &train.normalizer, cfg.network.residual, noise);
            let (_, loss) = eval::forward_batch(&net, &b, w, &weights, &ad);
            let value = loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(state.learning_rate, net, grads);
            loss_sum += value * chunk.len() as f64;
            progress(TrainEvent::Step { epoch, step, steps, loss: value });
        }
        let train_seconds = epoch_start.elapsed().as_secs_f64();
        let train_loss = loss_sum / refs.len() as f64;
        let valid_net = net.valid();
        let (validation_loss, val_metrics) = if val_refs.is_empty() {
            (None, None)
        } else {
            let (pred, loss) = eval::predict(
                &valid_net,
                &train.normalizer,
                validation,
                &val_refs,
                w,
                cfg.network.residual,
                t.batch_size,
                &weights,
                &device,
            );
            let truth: Vec<[f32; 16]> =
                val_refs.iter().map(|r| validation.episodes[r.episode].actions[r.end]).collect();
            (Some(loss / val_refs.len() as f64), Some(eval::metrics(&pred, &truth, validation.episodes.len())))
        };
        let score = validation_loss.unwrap_or(train_loss);
        let record = EpochRecord {
            epoch,
            train_loss,
            validation_loss,
            validation: val_metrics,
            learning_rate: state.learning_rate,
            windows: refs.len(),
            seconds: epoch_start.elapsed().as_secs_f64(),
            samples_per_s: refs.len() as f64 / train_seconds.max(1e-9),
        };
        state.history.push(record.clone());
        state.epoch += 1;
        if score < state.best_loss {
            state.best_loss = score;
            state.best_epoch = epoch;
            state.epochs_without_better = 0;
            let description = PolicyDescription {
                format: FORMAT.into(),
                format_version: FORMAT_VERSION,
                config: cfg.clone(),
                normalizer: train.normalizer.clone(),
                provenance: serde_json::json!({
                    "trained_by": "surgforge-policy",
                    "dataset": train.dataset,
                    "epoch": epoch,
                    "train_episodes": train.episodes.len(),
                    "validation_episodes": validation.episodes.len(),
                    "validation": record.validation,
                    "validation_loss": record.validation_loss,
                    "vit_init": state.vit_init,
                }),
            };
            SavedPolicy { description, net: valid_net, device: device.clone() }.save(&model_dir)?;
        } else {
            state.epochs_without_better += 1;
            if state.epochs_without_better >= t.lr_patience {
                state.learning_rate = (state.learning_rate * t.lr_factor).max(t.min_learning_rate);
                state.epochs_without_better = 0;
            }
        }
        progress(TrainEvent::Epoch { record });
        state.rng = rng;
        let net_path = checkpoint.join("net.bpk");
        net.clone().save_file(&net_path).map_err(|e| PolicyError::io(&net_path, format!("{e:?}")))?;
        let opt_path = checkpoint.join("optim.bpk");
        optim.save(&opt_path).map_err(|e| PolicyError::io(&opt_path, format!("{e:?}")))?;
        write_json(&state_path, &state)?;
        write_json(&out.join("history.json"), &state.history)?;
        write_file(&out.join("curves.svg"), crate::plot::curves_svg(&state.history, hold.as_ref()).as_bytes())?;
        progress(TrainEvent::Checkpoint);
        if t.time_limit_s.is_some_and(|l| started.elapsed().as_secs_f64() >= l) {
            break;
        }
    }
    Ok(TrainSummary {
        epochs: state.epoch,
        best_epoch: state.best_epoch,
        best_validation_loss: state.best_loss,
        history: state.history,
    })
}
