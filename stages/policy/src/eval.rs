//! Offline evaluation: every frame of the chosen episodes ends a window; the network's last-step
//! prediction is compared with the dataset's action there, in the dataset's units.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::{self, INPUT_LEN, Normalizer, PolicyData, STATE_LEN, WindowRef};
use crate::model::Policy;

/// Errors of predicted against recorded actions, averaged over frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineMetrics {
    pub frames: usize,
    pub episodes: usize,
    /// Mean absolute error of the tip position, cm, over x, y and z (the study's figure), per tool.
    pub cauter_position_mae_cm: f64,
    pub grasper_position_mae_cm: f64,
    /// Mean Euclidean distance of the tip position, cm.
    pub cauter_position_error_cm: f64,
    pub grasper_position_error_cm: f64,
    /// Mean angle between predicted (normalised) and recorded orientation, degrees.
    pub cauter_orientation_error_deg: f64,
    pub grasper_orientation_error_deg: f64,
    /// Mean absolute jaw-opening error, degrees.
    pub grasper_jaw_error_deg: f64,
    /// Fraction of frames whose cutting flag (> 0.5) is right.
    pub cutting_accuracy: f64,
}

fn quat_angle_deg(a: &[f32], b: &[f32]) -> f64 {
    let na = a.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
    let nb = b.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        return 180.0;
    }
    let dot: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum::<f64>() / (na * nb);
    2.0 * dot.abs().min(1.0).acos().to_degrees()
}

/// The metrics of `pred` against `truth` (16-value states, mm and rad).
pub fn metrics(pred: &[[f32; STATE_LEN]], truth: &[[f32; STATE_LEN]], episodes: usize) -> OfflineMetrics {
    let n = pred.len().max(1) as f64;
    let mut m = OfflineMetrics {
        frames: pred.len(),
        episodes,
        cauter_position_mae_cm: 0.0,
        grasper_position_mae_cm: 0.0,
        cauter_position_error_cm: 0.0,
        grasper_position_error_cm: 0.0,
        cauter_orientation_error_deg: 0.0,
        grasper_orientation_error_deg: 0.0,
        grasper_jaw_error_deg: 0.0,
        cutting_accuracy: 0.0,
    };
    for (p, t) in pred.iter().zip(truth) {
        let err = |o: usize| -> (f64, f64) {
            let d: Vec<f64> = (o..o + 3).map(|i| (p[i] - t[i]) as f64).collect();
            (d.iter().map(|v| v.abs()).sum::<f64>() / 3.0, d.iter().map(|v| v * v).sum::<f64>().sqrt())
        };
        let (ca, ce) = err(0);
        let (ga, ge) = err(7);
        m.cauter_position_mae_cm += ca / 10.0;
        m.cauter_position_error_cm += ce / 10.0;
        m.grasper_position_mae_cm += ga / 10.0;
        m.grasper_position_error_cm += ge / 10.0;
        m.cauter_orientation_error_deg += quat_angle_deg(&p[3..7], &t[3..7]);
        m.grasper_orientation_error_deg += quat_angle_deg(&p[10..14], &t[10..14]);
        m.grasper_jaw_error_deg += ((p[15] - t[15]) as f64).abs().to_degrees();
        m.cutting_accuracy += ((p[14] > 0.5) == (t[14] > 0.5)) as u8 as f64;
    }
    for v in [
        &mut m.cauter_position_mae_cm,
        &mut m.grasper_position_mae_cm,
        &mut m.cauter_position_error_cm,
        &mut m.grasper_position_error_cm,
        &mut m.cauter_orientation_error_deg,
        &mut m.grasper_orientation_error_deg,
        &mut m.grasper_jaw_error_deg,
        &mut m.cutting_accuracy,
    ] {
        *v /= n;
    }
    m
}

impl OfflineMetrics {
    /// Both tools' position MAE, cm (the study's 0.5 cm figure is of this kind).
    pub fn position_mae_cm(&self) -> f64 {
        (self.cauter_position_mae_cm + self.grasper_position_mae_cm) / 2.0
    }
}

/// The last-step predictions (denormalised) of `refs`, batch by batch, with the model's `norm`;
/// also the summed temporal loss.
#[allow(clippy::too_many_arguments)]
pub fn predict(
    net: &Policy,
    norm: &Normalizer,
    data: &PolicyData,
    refs: &[WindowRef],
    window: usize,
    residual: bool,
    batch_size: usize,
    weights: &[f32],
    device: &Device,
) -> (Vec<[f32; STATE_LEN]>, f64) {
    let mut out = Vec::with_capacity(refs.len());
    let mut loss_sum = 0.0;
    for chunk in refs.chunks(batch_size.max(1)) {
        let b = data::batch(data, chunk, window, norm, residual, None);
        let (pred, loss) = forward_batch(net, &b, window, weights, device);
        loss_sum += loss.into_scalar::<f32>() as f64 * chunk.len() as f64;
        let v: Vec<f32> = pred.into_data().try_to_vec::<f32>().unwrap_or_default();
        for s in 0..chunk.len() {
            let o = (s * window + window - 1) * STATE_LEN;
            out.push(norm.action(&v[o..o + STATE_LEN], &b.last_prev[s], residual));
        }
    }
    (out, loss_sum)
}

/// The network on a batch: outputs `[B, w, 16]` and the temporal loss (mean over the batch).
pub fn forward_batch(
    net: &Policy,
    b: &data::Batch,
    window: usize,
    weights: &[f32],
    device: &Device,
) -> (Tensor<3>, Tensor<1>) {
    let frame_len = b.images.len() / (b.size * window).max(1);
    let side = ((frame_len / channels_of(net)) as f64).sqrt() as usize;
    let images = Tensor::<4>::from_data(
        TensorData::new(b.images.clone(), [b.size * window, channels_of(net), side, side]),
        device,
    );
    let prev = Tensor::<3>::from_data(TensorData::new(b.prev_actions.clone(), [b.size, window, INPUT_LEN]), device);
    let target = Tensor::<3>::from_data(TensorData::new(b.targets.clone(), [b.size, window, STATE_LEN]), device);
    let pred = net.forward(images, prev);
    let w = Tensor::<3>::from_data(TensorData::new(weights.to_vec(), [1, window, 1]), device);
    let loss = ((pred.clone() - target).powi_scalar(2).mean_dim(2) * w).sum_dim(1).mean();
    (pred, loss)
}

fn channels_of(net: &Policy) -> usize {
    net.vit.patch_embed.weight.dims()[1]
}
