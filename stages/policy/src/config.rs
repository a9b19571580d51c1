//! What to build and how to train it: one TOML table, every field with the study's default.

use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};

/// The network. Defaults: the study's ViT-B/16 on 224 px RGB-D frames; smaller sizes for CPUs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Frames are resized to `image_size` × `image_size`.
    pub image_size: usize,
    pub patch_size: usize,
    /// Use the depth image as a fourth channel (RGB only otherwise).
    pub use_depth: bool,
    /// Depth in mm is divided by this before entering the network.
    pub depth_scale_mm: f64,
    pub vit_dim: usize,
    pub vit_depth: usize,
    pub vit_heads: usize,
    /// The transformer's feed-forward width, a multiple of `vit_dim`.
    pub vit_mlp_ratio: usize,
    /// The MLP that embeds the previous action: hidden and output widths.
    pub action_hidden: usize,
    pub action_dim: usize,
    pub lstm_hidden: usize,
    pub attention_heads: usize,
    /// Frames per window (the current one and the w − 1 before it).
    pub window: usize,
    /// The head predicts the change from each step's previous action, in units of the training
    /// data's per-frame change (so every value's motion weighs alike in the loss), not the action
    /// z-scored: at 30 Hz the next state is close to the last, so an untrained network starts by
    /// holding still instead of jumping to the dataset's mean, and learning is about the motion.
    pub residual: bool,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        NetworkConfig {
            image_size: 224,
            patch_size: 16,
            use_depth: true,
            depth_scale_mm: 300.0,
            vit_dim: 768,
            vit_depth: 12,
            vit_heads: 12,
            vit_mlp_ratio: 4,
            action_hidden: 128,
            action_dim: 64,
            lstm_hidden: 256,
            attention_heads: 4,
            window: 10,
            residual: true,
        }
    }
}

/// How to train.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch_size: usize,
    /// Adam's initial learning rate.
    pub learning_rate: f64,
    /// Reduce-on-plateau: multiply the rate by `lr_factor` after `lr_patience` epochs without a
    /// better validation loss, never below `min_learning_rate`.
    pub lr_factor: f64,
    pub lr_patience: usize,
    pub min_learning_rate: f64,
    /// Temporal loss: window step k (0 = oldest) weighs `1 + temporal_gain · k / (w − 1)`, the
    /// weights normalised to sum to 1.
    pub temporal_gain: f64,
    /// At most this many training windows per epoch (all when 0), drawn afresh each epoch.
    pub windows_per_epoch: usize,
    /// Use every `stride`-th window of an episode (1: every frame ends one).
    pub stride: usize,
    pub seed: u64,
    /// Gaussian noise added, in training batches only, to the previous actions the network sees,
    /// in units of each value's per-frame change (`step_std`; the targets stay the recorded
    /// actions): without it a network that sees its own last change learns to continue whatever
    /// motion it has, and in closed loop its small errors grow into drift (the copycat problem of
    /// imitation with history). 0 turns it off.
    pub history_noise: f64,
    /// Stop after the epoch during which this many seconds have passed (this run only).
    pub time_limit_s: Option<f64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 50,
            batch_size: 16,
            learning_rate: 1e-5,
            lr_factor: 0.1,
            lr_patience: 5,
            min_learning_rate: 1e-6,
            temporal_gain: 1.0,
            windows_per_epoch: 0,
            stride: 1,
            seed: 0,
            history_noise: 0.5,
            time_limit_s: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    pub network: NetworkConfig,
    pub train: TrainConfig,
}

impl PolicyConfig {
    /// Parses a TOML config; unknown fields are errors.
    pub fn from_toml(text: &str) -> Result<Self> {
        let c: PolicyConfig = toml::from_str(text).map_err(|e| PolicyError::config("(file)", e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<()> {
        let n = &self.network;
        let t = &self.train;
        let bad = |f: &str, p: &str| Err(PolicyError::config(f, p));
        if n.patch_size == 0 || n.image_size < n.patch_size || n.image_size % n.patch_size != 0 {
            return bad("network.image_size", "must be a positive multiple of network.patch_size");
        }
        if n.vit_dim == 0 || n.vit_heads == 0 || n.vit_dim % n.vit_heads != 0 {
            return bad("network.vit_dim", "must be a positive multiple of network.vit_heads");
        }
        if n.lstm_hidden == 0 || n.attention_heads == 0 || n.lstm_hidden % n.attention_heads != 0 {
            return bad("network.lstm_hidden", "must be a positive multiple of network.attention_heads");
        }
        if n.window == 0 {
            return bad("network.window", "must be at least 1");
        }
        if n.vit_depth == 0 || n.vit_mlp_ratio == 0 || n.action_hidden == 0 || n.action_dim == 0 {
            return bad("network", "every width and depth must be at least 1");
        }
        if !(n.depth_scale_mm > 0.0) {
            return bad("network.depth_scale_mm", "must be positive");
        }
        if t.batch_size == 0 || t.stride == 0 {
            return bad("train.batch_size", "batch_size and stride must be at least 1");
        }
        if !(t.learning_rate > 0.0) || !(t.min_learning_rate > 0.0) || !(t.lr_factor > 0.0 && t.lr_factor <= 1.0) {
            return bad("train.learning_rate", "rates must be positive and lr_factor in (0, 1]");
        }
        if !(t.history_noise >= 0.0) {
            return bad("train.history_noise", "must be ≥ 0");
        }
        if !(t.temporal_gain >= 0.0) {
            return bad("train.temporal_gain", "must be ≥ 0");
        }
        Ok(())
    }

    /// The temporal loss's weights, oldest step first, summing to 1.
    pub fn temporal_weights(&self) -> Vec<f32> {
        let w = self.network.window;
        let raw: Vec<f64> = (0..w)
            .map(|k| 1.0 + self.train.temporal_gain * if w > 1 { k as f64 / (w - 1) as f64 } else { 0.0 })
            .collect();
        let sum: f64 = raw.iter().sum();
        raw.iter().map(|r| (r / sum) as f32).collect()
    }

    /// Image channels the network sees.
    pub fn channels(&self) -> usize {
        if self.network.use_depth { 4 } else { 3 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_study_and_round_trip() {
        let c = PolicyConfig::default();
        assert_eq!((c.network.image_size, c.network.patch_size, c.network.window), (224, 16, 10));
        assert_eq!(
            (c.train.epochs, c.train.learning_rate, c.train.min_learning_rate, c.train.lr_patience),
            (50, 1e-5, 1e-6, 5)
        );
        let text = toml::to_string(&c).unwrap();
        assert_eq!(PolicyConfig::from_toml(&text).unwrap(), c);
    }

    #[test]
    fn bad_configs_name_the_field() {
        let e = PolicyConfig::from_toml("[network]\nimage_size = 50\n").unwrap_err().to_string();
        assert!(e.contains("network.image_size"), "{e}");
        let e = PolicyConfig::from_toml("[train]\nbogus = 1\n").unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn temporal_weights_grow_and_sum_to_one() {
        let c = PolicyConfig::default();
        let w = c.temporal_weights();
        assert_eq!(w.len(), 10);
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(w.windows(2).all(|p| p[1] > p[0]));
        assert!((w[9] / w[0] - 2.0).abs() < 1e-5);
    }
}
