//! Training (nnU-Net's recipe, scaled to a CPU): Dice + cross-entropy with deep supervision, patches
//! with one third foreground oversampling, augmentation, AdamW with polynomial learning-rate decay,
//! validation Dice after every epoch, a checkpoint after every epoch, resumable.
//!
//! `out/` receives `model/` (the best model by mean validation Dice, or the last one without
//! validation cases), `checkpoint/` (network, optimiser, [`TrainState`]) and `history.json`.

use crate::architecture::UNetConfig;
use crate::augment::{Augmentation, Rng, TrainingCase, sample_patch};
use crate::error::SegmentError;
use crate::inference::{Kernels, WindowOptions, sliding_window};
use crate::model::{
    LabelSpec, MODEL_FORMAT, MODEL_FORMAT_VERSION, Model, ModelDescription, Normalization, Preparation,
};
use crate::network::UNet;
use crate::preprocess::{self, BODY_THRESHOLD_HU, kji};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, softmax};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use surgforge_ct::{LabelMap, Volume};

/// What and how to train. Axis orders `[D, H, W]` = `[k, j, i]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The model's name in its description.
    pub name: String,
    pub architecture: UNetConfig,
    pub patch_size: [usize; 3],
    /// The voxel size to train at; `None`: the median spacing of the training cases.
    pub spacing_mm: Option<[f64; 3]>,
    /// Output classes, background first (value 0); labels in the cases with other values are errors.
    pub labels: Vec<LabelSpec>,
    pub mirror_axes: Vec<usize>,
    pub epochs: usize,
    pub iterations_per_epoch: usize,
    pub batch_size: usize,
    /// AdamW's initial learning rate, decayed as `(1 - step / steps)^0.9`.
    pub learning_rate: f64,
    pub weight_decay: f64,
    /// Fraction of patches forced to hold foreground (nnU-Net: 1/3).
    pub foreground_oversampling: f64,
    /// The last `validation_cases` cases are held out for validation Dice.
    pub validation_cases: usize,
    /// Validation overlap (0 is fastest).
    pub validation_overlap: f64,
    pub augmentation: Augmentation,
    /// Deep supervision on every decoder stage but the coarsest (weights 1/2^i, normalised).
    pub deep_supervision: bool,
    pub seed: u64,
    /// Continue from `out/checkpoint` when it exists.
    pub resume: bool,
    /// Stop after the epoch during which this many seconds have passed (this run only).
    pub time_limit_s: Option<f64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        let mut architecture = UNetConfig::plain_3d(1, 4, &[8, 16, 32, 64]);
        architecture.strides = vec![[1, 1, 1], [1, 2, 2], [2, 2, 2], [2, 2, 2]];
        architecture.kernel_sizes = vec![[1, 3, 3], [3, 3, 3], [3, 3, 3], [3, 3, 3]];
        TrainConfig {
            name: "unnamed".into(),
            architecture,
            patch_size: [24, 64, 64],
            spacing_mm: None,
            labels: kits_labels(),
            mirror_axes: vec![0, 1, 2],
            epochs: 20,
            iterations_per_epoch: 50,
            batch_size: 2,
            learning_rate: 3e-3,
            weight_decay: 1e-5,
            foreground_oversampling: 1.0 / 3.0,
            validation_cases: 2,
            validation_overlap: 0.25,
            augmentation: Augmentation::default(),
            deep_supervision: true,
            seed: 0,
            resume: true,
            time_limit_s: None,
        }
    }
}

/// Background, kidney 1, tumor 2, cyst 3 (KiTS23; names as manifests spell them).
pub fn kits_labels() -> Vec<LabelSpec> {
    [("background", 0), ("kidney", 1), ("tumor", 2), ("cyst", 3)]
        .into_iter()
        .map(|(n, v)| LabelSpec { name: n.into(), value: v })
        .collect()
}

/// Progress, in the order it happens.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum TrainEvent {
    Prepared { train_cases: usize, validation_cases: usize, spacing_mm: [f64; 3], normalization: Normalization },
    Resumed { epoch: usize },
    Iteration { epoch: usize, iteration: usize, loss: f64 },
    Epoch(EpochRecord),
    Checkpoint { path: PathBuf },
}

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub train_loss: f64,
    /// Per foreground label name, Dice on the validation cases' voxels pooled (model grid, raw argmax).
    pub validation_dice: Vec<(String, f64)>,
    pub learning_rate: f64,
    pub seconds: f64,
}

/// What `out/checkpoint/state.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub config: TrainConfig,
    pub description: ModelDescription,
    /// Epochs finished.
    pub epoch: usize,
    pub rng: Rng,
    pub best_score: f64,
    pub best_epoch: usize,
    pub history: Vec<EpochRecord>,
}

/// How training ended.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    pub model_dir: PathBuf,
    pub epochs: usize,
    pub best_epoch: usize,
    pub best_mean_dice: f64,
    pub history: Vec<EpochRecord>,
}

fn validate_config(cfg: &TrainConfig) -> Result<(), SegmentError> {
    cfg.architecture.validate().map_err(|(f, p)| SegmentError::invalid(format!("architecture.{f}"), p))?;
    if cfg.labels.len() != cfg.architecture.num_classes {
        return Err(SegmentError::invalid(
            "labels",
            format!("{} labels for {} classes", cfg.labels.len(), cfg.architecture.num_classes),
        ));
    }
    if cfg.batch_size == 0 || cfg.iterations_per_epoch == 0 {
        return Err(SegmentError::invalid("batch_size", "batch_size and iterations_per_epoch must be positive"));
    }
    Ok(())
}

/// Preprocesses one labelled case onto the model grid.
fn prepare_case(
    n: usize,
    ct: &Volume<i16>,
    labels: &LabelMap,
    spacing_ijk: [f64; 3],
    norm: &Normalization,
    class_of: &[Option<u8>; 256],
    num_classes: usize,
) -> Result<TrainingCase, SegmentError> {
    let ras = preprocess::to_ras(ct);
    let ras_labels = preprocess::to_ras(labels);
    let crop = preprocess::body_box(&ras, BODY_THRESHOLD_HU, 2)
        .ok_or_else(|| SegmentError::invalid(format!("case {n}"), "the CT holds only air"))?;
    let body = preprocess::crop(&ras, crop);
    let lab = preprocess::crop(&ras_labels, crop);
    let from = body.spacing();
    let image = preprocess::resample_normalise(&body, from, spacing_ijk, norm);
    let values = preprocess::resample_labels(&lab, from, spacing_ijk);
    let mut classes = Vec::with_capacity(values.len());
    for v in values {
        classes.push(class_of[v as usize].ok_or_else(|| {
            SegmentError::invalid(
                format!("case {n} labels"),
                format!("label value {v} is not one of the model's labels"),
            )
        })?);
    }
    Ok(TrainingCase::new(image, classes, num_classes))
}

/// Deep-supervision weights for `n` outputs: 1/2^i, the coarsest 0 (when n > 1), normalised.
pub fn deep_supervision_weights(n: usize) -> Vec<f64> {
    let mut w: Vec<f64> = (0..n).map(|i| 0.5f64.powi(i as i32)).collect();
    if n > 1 {
        w[n - 1] = 0.0;
    }
    let s: f64 = w.iter().sum();
    w.iter().map(|x| x / s).collect()
}

/// Dice + cross-entropy of `logits` `[B, C, D, H, W]` against one-hot `target` of the same shape:
/// nnU-Net's `DC_and_CE_loss` (batch Dice over the foreground classes, smooth 1e-5).
pub fn dice_ce_loss(logits: Tensor<5>, target: Tensor<5>) -> Tensor<1> {
    let [b, c, d, h, w] = logits.dims();
    let voxels = (b * d * h * w) as f64;
    let ce = (log_softmax(logits.clone(), 1) * target.clone()).sum().neg() / voxels;
    let p = softmax(logits, 1);
    // Sum over batch and space: [C].
    let flat = |t: Tensor<5>| t.swap_dims(0, 1).reshape([c as i32, -1]);
    let (p, t) = (flat(p), flat(target));
    let inter = (p.clone() * t.clone()).sum_dim(1);
    let denom = p.sum_dim(1) + t.sum_dim(1);
    let dice = (inter * 2.0 + 1e-5) / (denom + 1e-5);
    let dice_fg = dice.narrow(0, 1, c - 1).mean();
    ce - dice_fg.reshape([1])
}

/// One-hot `[B, C, d, h, w]` of class patches `[B][D·H·W]` subsampled by `scale` (nearest).
fn one_hot(classes: &[Vec<u8>], patch: [usize; 3], scale: [usize; 3], c: usize, device: &Device) -> Tensor<5> {
    let out = [patch[0] / scale[0], patch[1] / scale[1], patch[2] / scale[2]];
    let per = out[0] * out[1] * out[2];
    let mut data = vec![0.0f32; classes.len() * c * per];
    for (b, cls) in classes.iter().enumerate() {
        let mut n = 0;
        for d in 0..out[0] {
            for h in 0..out[1] {
                for w in 0..out[2] {
                    let v = cls[((d * scale[0]) * patch[1] + h * scale[1]) * patch[2] + w * scale[2]] as usize;
                    data[(b * c + v) * per + n] = 1.0;
                    n += 1;
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(data, [classes.len(), c, out[0], out[1], out[2]]), device)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    v[v.len() / 2]
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), SegmentError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SegmentError::io(path, e))?;
    let tmp = path.with_extension("json.partial");
    std::fs::write(&tmp, text + "\n").map_err(|e| SegmentError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| SegmentError::io(path, e))
}

/// Validation Dice per foreground class, voxels of all validation cases pooled.
fn validate(
    net: &UNet,
    cases: &[TrainingCase],
    desc: &ModelDescription,
    overlap: f64,
    device: &Device,
) -> Vec<(String, f64)> {
    let c = desc.architecture.num_classes;
    let mut inter = vec![0usize; c];
    let mut total = vec![0usize; c];
    let opts = WindowOptions {
        patch: desc.patch_size,
        overlap,
        mirror_axes: vec![],
        batch_size: 1,
        kernels: Kernels::Auto,
        half_accumulation: false,
    };
    for case in cases {
        let probs = sliding_window(net, &case.image, c, &opts, device);
        let n = case.classes.len();
        for v in 0..n {
            let best = (0..c).max_by(|&a, &b| probs[a * n + v].total_cmp(&probs[b * n + v])).unwrap_or(0);
            let truth = case.classes[v] as usize;
            total[best] += 1;
            total[truth] += 1;
            if best == truth {
                inter[best] += 1;
            }
        }
    }
    (1..c)
        .map(|k| {
            let d = if total[k] == 0 { 1.0 } else { 2.0 * inter[k] as f64 / total[k] as f64 };
            (desc.labels[k].name.clone(), d)
        })
        .collect()
}

/// Trains a model on `cases` (CT and label map on the same grid) into `out`; see the module doc.
pub fn train(
    cases: &[(Volume<i16>, LabelMap)],
    cfg: &TrainConfig,
    out: &Path,
    mut progress: impl FnMut(TrainEvent),
) -> Result<TrainSummary, SegmentError> {
    validate_config(cfg)?;
    let started = Instant::now();
    if cases.len() <= cfg.validation_cases {
        return Err(SegmentError::invalid(
            "cases",
            format!("{} cases leave none to train on after {} validation cases", cases.len(), cfg.validation_cases),
        ));
    }
    for (n, (ct, lab)) in cases.iter().enumerate() {
        if !ct.same_grid(lab, 1e-3) {
            return Err(SegmentError::invalid(format!("case {n}"), "the label map is not on the CT's grid"));
        }
    }
    let checkpoint = out.join("checkpoint");
    let state_path = checkpoint.join("state.json");
    let resumed: Option<TrainState> = if cfg.resume && state_path.exists() {
        let text = std::fs::read_to_string(&state_path).map_err(|e| SegmentError::io(&state_path, e))?;
        let state: TrainState = serde_json::from_str(&text).map_err(|e| SegmentError::io(&state_path, e))?;
        let same = TrainConfig {
            epochs: cfg.epochs,
            time_limit_s: cfg.time_limit_s,
            resume: cfg.resume,
            ..state.config.clone()
        };
        if &same != cfg {
            return Err(SegmentError::invalid(
                "resume",
                format!(
                    "{} was written with another configuration (only epochs and time_limit_s may change)",
                    state_path.display()
                ),
            ));
        }
        Some(state)
    } else {
        None
    };

    let (train_cases, val_cases) = cases.split_at(cases.len() - cfg.validation_cases);
    let spacing_kji = match (&resumed, cfg.spacing_mm) {
        (Some(s), _) => s.description.spacing_mm,
        (None, Some(s)) => s,
        (None, None) => {
            let sp: Vec<[f64; 3]> = train_cases.iter().map(|(ct, _)| preprocess::to_ras(ct).spacing()).collect();
            kji([0, 1, 2].map(|a| median(sp.iter().map(|s| s[a]).collect())))
        }
    };
    let normalization = match &resumed {
        Some(s) => s.description.normalization.clone(),
        None => preprocess::foreground_normalization(train_cases.iter().map(|(c, l)| (c, l)), [0.5, 99.5])
            .ok_or_else(|| SegmentError::invalid("cases", "no training case has any labelled voxel"))?,
    };
    let description = ModelDescription {
        format: MODEL_FORMAT.into(),
        format_version: MODEL_FORMAT_VERSION,
        name: cfg.name.clone(),
        architecture: cfg.architecture.clone(),
        patch_size: cfg.patch_size,
        spacing_mm: spacing_kji,
        normalization: normalization.clone(),
        labels: cfg.labels.clone(),
        mirror_axes: cfg.mirror_axes.clone(),
        weights: "weights.safetensors".into(),
        ensemble: Vec::new(),
        regions: Vec::new(),
        preparation: Preparation::Surgforge,
        provenance: serde_json::Value::Null,
    };
    description.validate().map_err(|(f, p)| SegmentError::invalid(f, p))?;

    let mut class_of = [None; 256];
    for (c, l) in cfg.labels.iter().enumerate() {
        class_of[l.value as usize] = Some(c as u8);
    }
    let nc = cfg.architecture.num_classes;
    let spacing_ijk = kji(spacing_kji);
    let prep = |set: &[(Volume<i16>, LabelMap)], offset: usize| -> Result<Vec<TrainingCase>, SegmentError> {
        set.iter()
            .enumerate()
            .map(|(n, (ct, l))| prepare_case(n + offset, ct, l, spacing_ijk, &normalization, &class_of, nc))
            .collect()
    };
    let train_set = prep(train_cases, 0)?;
    let val_set = prep(val_cases, train_cases.len())?;
    progress(TrainEvent::Prepared {
        train_cases: train_set.len(),
        validation_cases: val_set.len(),
        spacing_mm: spacing_kji,
        normalization: normalization.clone(),
    });

    let device = Device::flex();
    let ad = device.clone().autodiff();
    let optim_config = AdamWConfig::new().with_weight_decay(cfg.weight_decay as f32);
    let (mut net, mut optim, mut state): (UNet, ModuleOptimizer, TrainState) = match resumed {
        Some(state) => {
            let net_path = checkpoint.join("net.bpk");
            let net = UNet::new(&cfg.architecture, &ad)
                .try_load_file(&net_path)
                .map_err(|e| SegmentError::io(&net_path, format!("{e:?}")))?;
            let opt_path = checkpoint.join("optim.bpk");
            let optim =
                optim_config.init().load(&opt_path).map_err(|e| SegmentError::io(&opt_path, format!("{e:?}")))?;
            progress(TrainEvent::Resumed { epoch: state.epoch });
            (net, optim, state)
        }
        None => {
            ad.seed(cfg.seed);
            let net = UNet::new(&cfg.architecture, &ad);
            let state = TrainState {
                config: cfg.clone(),
                description: description.clone(),
                epoch: 0,
                rng: Rng(cfg.seed ^ 0xA076_1D64_78BD_642F),
                best_score: f64::NEG_INFINITY,
                best_epoch: 0,
                history: Vec::new(),
            };
            (net, optim_config.init(), state)
        }
    };

    let patch = cfg.patch_size;
    let plen = patch[0] * patch[1] * patch[2];
    let scales = cfg.architecture.stage_scales();
    let ds_weights =
        deep_supervision_weights(if cfg.deep_supervision { cfg.architecture.n_stages().max(2) - 1 } else { 1 });
    let total_steps = (cfg.epochs * cfg.iterations_per_epoch).max(1) as f64;
    let model_dir = out.join("model");
    std::fs::create_dir_all(&checkpoint).map_err(|e| SegmentError::io(&checkpoint, e))?;
    let mut rng = state.rng;
    while state.epoch < cfg.epochs {
        let epoch_start = Instant::now();
        let epoch = state.epoch;
        let mut loss_sum = 0.0;
        let mut lr = cfg.learning_rate;
        for it in 0..cfg.iterations_per_epoch {
            let step = (epoch * cfg.iterations_per_epoch + it) as f64;
            lr = cfg.learning_rate * (1.0 - step / total_steps).max(0.0).powf(0.9);
            let mut images = vec![0.0f32; cfg.batch_size * plen];
            let mut classes = vec![vec![0u8; plen]; cfg.batch_size];
            for b in 0..cfg.batch_size {
                let case = &train_set[rng.below(train_set.len())];
                // nnU-Net: the last third of each batch is forced to foreground; with small batches,
                // by chance.
                let force = rng.chance(cfg.foreground_oversampling);
                sample_patch(
                    case,
                    patch,
                    spacing_kji,
                    &cfg.mirror_axes,
                    force,
                    &cfg.augmentation,
                    &mut rng,
                    &mut images[b * plen..(b + 1) * plen],
                    &mut classes[b],
                );
            }
            let x =
                Tensor::<5>::from_data(TensorData::new(images, [cfg.batch_size, 1, patch[0], patch[1], patch[2]]), &ad);
            let outputs = if cfg.deep_supervision { net.forward_deep(x) } else { vec![net.forward(x)] };
            let mut loss: Option<Tensor<1>> = None;
            for (i, (o, &w)) in outputs.into_iter().zip(&ds_weights).enumerate() {
                if w == 0.0 {
                    continue;
                }
                let target = one_hot(&classes, patch, scales[i], nc, &ad);
                let l = dice_ce_loss(o, target) * w;
                loss = Some(match loss {
                    None => l,
                    Some(s) => s + l,
                });
            }
            let loss = loss.expect("the full-resolution output has weight");
            let value = loss.clone().into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(lr, net, grads);
            loss_sum += value;
            progress(TrainEvent::Iteration { epoch, iteration: it, loss: value });
        }
        let valid_net = net.valid();
        let validation_dice = validate(&valid_net, &val_set, &description, cfg.validation_overlap, &device);
        let score = if validation_dice.is_empty() {
            -(loss_sum / cfg.iterations_per_epoch as f64)
        } else {
            validation_dice.iter().map(|(_, d)| d).sum::<f64>() / validation_dice.len() as f64
        };
        let record = EpochRecord {
            epoch,
            train_loss: loss_sum / cfg.iterations_per_epoch as f64,
            validation_dice,
            learning_rate: lr,
            seconds: epoch_start.elapsed().as_secs_f64(),
        };
        state.history.push(record.clone());
        state.epoch += 1;
        if score >= state.best_score {
            state.best_score = score;
            state.best_epoch = epoch;
            let mut desc = description.clone();
            desc.provenance = serde_json::json!({
                "trained_by": "surgforge-segment",
                "epoch": epoch,
                "train_cases": train_set.len(),
                "validation_cases": val_set.len(),
                "validation_dice": record.validation_dice,
                "config": cfg,
            });
            Model { description: desc, net: valid_net, ensemble: Vec::new(), device: device.clone() }
                .save(&model_dir)?;
        }
        progress(TrainEvent::Epoch(record));
        state.rng = rng;
        let net_path = checkpoint.join("net.bpk");
        net.clone().save_file(&net_path).map_err(|e| SegmentError::io(&net_path, format!("{e:?}")))?;
        let opt_path = checkpoint.join("optim.bpk");
        optim.save(&opt_path).map_err(|e| SegmentError::io(&opt_path, format!("{e:?}")))?;
        write_json(&state_path, &state)?;
        write_json(&out.join("history.json"), &state.history)?;
        progress(TrainEvent::Checkpoint { path: checkpoint.clone() });
        if cfg.time_limit_s.is_some_and(|t| started.elapsed().as_secs_f64() >= t) {
            break;
        }
    }
    Ok(TrainSummary {
        model_dir,
        epochs: state.epoch,
        best_epoch: state.best_epoch,
        best_mean_dice: state.best_score,
        history: state.history,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deep_supervision_weights_halve_and_drop_the_coarsest() {
        let w = deep_supervision_weights(4);
        assert!((w[0] - 4.0 / 7.0).abs() < 1e-12);
        assert!((w[1] - 2.0 / 7.0).abs() < 1e-12);
        assert_eq!(w[3], 0.0);
        assert_eq!(deep_supervision_weights(1), vec![1.0]);
    }

    #[test]
    fn perfect_logits_give_a_loss_near_minus_one() {
        let device = Device::flex();
        let classes = vec![vec![0u8, 1, 1, 0, 2, 2, 0, 0]];
        let t = one_hot(&classes, [2, 2, 2], [1, 1, 1], 3, &device);
        let loss = dice_ce_loss(t.clone() * 50.0, t.clone()).into_scalar::<f32>();
        assert!((loss + 1.0).abs() < 1e-3, "{loss}");
        let bad = dice_ce_loss(t.clone() * -50.0, t).into_scalar::<f32>();
        assert!(bad > 1.0, "{bad}");
    }
}
