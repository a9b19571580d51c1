//! The training data: a dataset version's episodes, their frames decoded and resized once (in
//! parallel), states and actions normalised with the dataset's statistics, and windows of `w`
//! frames that never cross an episode.
//!
//! A window ending at frame t holds frames t − w + 1 … t (before an episode's first frame, its first
//! frame again), the previous action of each (the action of the frame before; before the first frame,
//! the first state, which is where the tools start), and as targets each frame's action (the dataset's
//! action t is the state at frame t + 1).

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::PolicyConfig;
use crate::error::{PolicyError, Result};

pub const STATE_LEN: usize = 16;
/// The cutting flag's place in the 16 values (0 or 1: never a change, always predicted as is).
pub const CUTTING: usize = 14;

/// Per-value z-scores from the dataset's `action` statistics (std below `1e-3` is taken as `1e-3`,
/// so constant values stay finite), and the spread of one frame's change of each value (`step_std`,
/// measured on the loaded episodes): a residual network predicts the change in those units, and
/// sees the last change in them too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    pub mean: [f32; STATE_LEN],
    pub std: [f32; STATE_LEN],
    /// Standard deviation of `action[t] − previous action` per value (floored at `1e-3 · std`).
    pub step_std: [f32; STATE_LEN],
}

/// The values the network sees for one window step: the previous action z-scored, its change from
/// the step before in `step_std` units (both 0 in the cutting flag's places), and the frame's time
/// in the episode (frames / [`TIME_SCALE`]).
pub const INPUT_LEN: usize = 2 * STATE_LEN + 1;
/// Frames per unit of the time input (10 s at 30 Hz).
pub const TIME_SCALE: f32 = 300.0;

impl Normalizer {
    pub fn from_dataset(m: &surgforge_shard::DatasetManifest, path: &Path) -> Result<Self> {
        let s = m.stats.get("action").ok_or_else(|| PolicyError::Dataset {
            path: path.to_path_buf(),
            reason: "dataset.json has no `action` statistics".into(),
        })?;
        if s.mean.len() != STATE_LEN || s.std.len() != STATE_LEN {
            return Err(PolicyError::Dataset {
                path: path.to_path_buf(),
                reason: format!("`action` statistics have {} values, not {STATE_LEN}", s.mean.len()),
            });
        }
        let std: [f32; STATE_LEN] = std::array::from_fn(|i| (s.std[i] as f32).max(1e-3));
        Ok(Normalizer { mean: std::array::from_fn(|i| s.mean[i] as f32), std, step_std: std })
    }

    /// `self` with `step_std` measured on `episodes` (every frame's change from its previous action).
    pub fn with_steps(mut self, episodes: &[EpisodeData]) -> Self {
        let mut sum = [0f64; STATE_LEN];
        let mut sq = [0f64; STATE_LEN];
        let mut n = 0usize;
        for e in episodes {
            for t in 0..e.len() {
                let d = step_change(e, t);
                for i in 0..STATE_LEN {
                    sum[i] += d[i] as f64;
                    sq[i] += (d[i] as f64).powi(2);
                }
                n += 1;
            }
        }
        if n > 0 {
            self.step_std = std::array::from_fn(|i| {
                let mean = sum[i] / n as f64;
                let var = (sq[i] / n as f64 - mean * mean).max(0.0);
                (var.sqrt() as f32).max(1e-3 * self.std[i])
            });
        }
        self
    }

    pub fn normalize(&self, v: &[f32; STATE_LEN]) -> [f32; STATE_LEN] {
        std::array::from_fn(|i| (v[i] - self.mean[i]) / self.std[i])
    }

    pub fn denormalize(&self, v: &[f32]) -> [f32; STATE_LEN] {
        std::array::from_fn(|i| v[i] * self.std[i] + self.mean[i])
    }

    /// The network's input for frame `frame` of an episode, whose previous action is `prev` and
    /// whose step before had `prev_before`.
    pub fn input(&self, prev: &[f32; STATE_LEN], prev_before: &[f32; STATE_LEN], frame: usize) -> [f32; INPUT_LEN] {
        let z = self.normalize(prev);
        std::array::from_fn(|i| {
            if i == CUTTING || i == STATE_LEN + CUTTING {
                // Not the previous cutting flag: it equals the next one at 99 % of frames, so a
                // network that sees it copies it and never switches; whether to cut is to be read
                // off the camera and the tools' poses.
                0.0
            } else if i < STATE_LEN {
                z[i]
            } else if i < 2 * STATE_LEN {
                let j = i - STATE_LEN;
                (prev[j] - prev_before[j]) / self.step_std[j]
            } else {
                frame as f32 / TIME_SCALE
            }
        })
    }

    /// The training target for `action` after `prev`: its change in `step_std` units
    /// (`residual`) or the action z-scored. The cutting flag is always z-scored: it switches in
    /// one frame, and a change could only be learnt as a rare spike that rounding would miss.
    pub fn target(&self, action: &[f32; STATE_LEN], prev: &[f32; STATE_LEN], residual: bool) -> [f32; STATE_LEN] {
        let z = self.normalize(action);
        if residual {
            std::array::from_fn(|i| if i == CUTTING { z[i] } else { (action[i] - prev[i]) / self.step_std[i] })
        } else {
            z
        }
    }

    /// The action a network output `out` means after `prev` (the inverse of [`Self::target`]).
    pub fn action(&self, out: &[f32], prev: &[f32; STATE_LEN], residual: bool) -> [f32; STATE_LEN] {
        let abs = self.denormalize(out);
        if residual {
            std::array::from_fn(|i| if i == CUTTING { abs[i] } else { prev[i] + out[i] * self.step_std[i] })
        } else {
            abs
        }
    }
}

/// The previous action of frame `f` of `e` (before the first frame: the first state).
pub fn previous(e: &EpisodeData, f: usize) -> [f32; STATE_LEN] {
    if f == 0 { e.states[0] } else { e.actions[f - 1] }
}

/// Frame `t`'s change: its action minus its previous action.
fn step_change(e: &EpisodeData, t: usize) -> [f32; STATE_LEN] {
    let (a, p) = (e.actions[t], previous(e, t));
    std::array::from_fn(|i| a[i] - p[i])
}

/// One episode, ready for the network.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// `<patient>/<episode>`.
    pub key: String,
    pub patient_id: String,
    pub scene_id: String,
    pub split: String,
    pub states: Vec<[f32; STATE_LEN]>,
    pub actions: Vec<[f32; STATE_LEN]>,
    /// Frames, each `channels × size × size` values already scaled for the network (f32 as half the
    /// memory would cost a conversion per use: a frame is read once per window it is in).
    pub frames: Vec<Vec<f32>>,
    /// The recorded frames' width and height, px.
    pub frame_size: (u32, u32),
}

impl EpisodeData {
    /// An episode read from the shards, with its decoded `frames` (or none).
    fn from_rows(r: surgforge_export::EpisodeRows, frames: Vec<Vec<f32>>, frame_size: (u32, u32)) -> Self {
        EpisodeData {
            key: r.entry.key.clone(),
            patient_id: r.entry.patient_id.clone(),
            scene_id: r.entry.scene_id.clone(),
            split: r.entry.split.clone(),
            states: r.state,
            actions: r.action,
            frames,
            frame_size,
        }
    }
    pub fn len(&self) -> usize {
        self.states.len()
    }
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }
}

/// A dataset version as the policy sees it.
pub struct PolicyData {
    pub episodes: Vec<EpisodeData>,
    pub normalizer: Normalizer,
    /// dataset.json's name and version, for the model's provenance.
    pub dataset: String,
}

/// Decodes a colour PNG and its depth PNG into one network frame ([`frame_from_pixels`]); also
/// returns the recorded size.
pub fn decode_frame(
    color: &[u8],
    depth: Option<&[u8]>,
    cfg: &PolicyConfig,
) -> std::result::Result<(Vec<f32>, (u32, u32)), String> {
    let rgb = image::load_from_memory_with_format(color, image::ImageFormat::Png)
        .map_err(|e| format!("colour image: {e}"))?
        .to_rgb8();
    let depth = match (cfg.network.use_depth, depth) {
        (true, Some(d)) => Some(
            image::load_from_memory_with_format(d, image::ImageFormat::Png)
                .map_err(|e| format!("depth image: {e}"))?
                .to_luma16(),
        ),
        _ => None,
    };
    if let Some(d) = &depth
        && d.dimensions() != rgb.dimensions()
    {
        return Err(format!("depth image is {:?}, colour image {:?}", d.dimensions(), rgb.dimensions()));
    }
    let size = rgb.dimensions();
    Ok((frame_from_images(rgb, depth, cfg), size))
}

/// One `channels × size × size` network frame from raw pixels (`rgb`: RGB8 rows, `depth_mm`: one
/// u16 per pixel), as the environment renders them: RGB / 255 − 0.5, depth mm / `depth_scale_mm`
/// (0 where there is none), resized with a triangle (bilinear) filter.
pub fn frame_from_pixels(
    width: u32,
    height: u32,
    rgb: &[u8],
    depth_mm: Option<&[u16]>,
    cfg: &PolicyConfig,
) -> std::result::Result<Vec<f32>, String> {
    let rgb = image::RgbImage::from_raw(width, height, rgb.to_vec())
        .ok_or_else(|| format!("{} colour bytes for {width} × {height}", rgb.len()))?;
    let depth = match (cfg.network.use_depth, depth_mm) {
        (true, Some(d)) => Some(
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(width, height, d.to_vec())
                .ok_or_else(|| format!("{} depth values for {width} × {height}", d.len()))?,
        ),
        _ => None,
    };
    Ok(frame_from_images(rgb, depth, cfg))
}

fn frame_from_images(
    rgb: image::RgbImage,
    depth: Option<image::ImageBuffer<image::Luma<u16>, Vec<u16>>>,
    cfg: &PolicyConfig,
) -> Vec<f32> {
    use image::imageops::{FilterType, resize};
    let s = cfg.network.image_size as u32;
    let rgb = if rgb.dimensions() == (s, s) { rgb } else { resize(&rgb, s, s, FilterType::Triangle) };
    let n = (s * s) as usize;
    let mut out = vec![0f32; cfg.channels() * n];
    for (i, p) in rgb.pixels().enumerate() {
        for c in 0..3 {
            out[c * n + i] = p.0[c] as f32 / 255.0 - 0.5;
        }
    }
    if let Some(img) = depth {
        let img = if img.dimensions() == (s, s) { img } else { resize(&img, s, s, FilterType::Triangle) };
        let scale = cfg.network.depth_scale_mm as f32;
        for (i, p) in img.pixels().enumerate() {
            out[3 * n + i] = p.0[0] as f32 / scale;
        }
    }
    out
}

/// dataset.json of the version in `dataset_dir`, its path, and the keys of the episodes of `splits`
/// (every split when empty; none is an error).
fn select(
    dataset_dir: &Path,
    splits: &[&str],
) -> Result<(surgforge_shard::DatasetManifest, std::path::PathBuf, Vec<String>)> {
    let dj = dataset_dir.join("dataset.json");
    let bytes = std::fs::read(&dj).map_err(|e| PolicyError::io(&dj, e))?;
    let m: surgforge_shard::DatasetManifest = serde_json::from_slice(&bytes)
        .map_err(|e| PolicyError::Dataset { path: dj.clone(), reason: format!("not a surgforge dataset.json: {e}") })?;
    let keys: Vec<String> = m
        .episodes
        .iter()
        .filter(|e| splits.is_empty() || splits.contains(&e.split.as_str()))
        .map(|e| e.key.clone())
        .collect();
    if keys.is_empty() {
        return Err(PolicyError::Dataset { path: dj, reason: format!("no episode in split(s) {}", splits.join(", ")) });
    }
    Ok((m, dj, keys))
}

/// The states and actions of the episodes of `splits`, without their frames (`frames` empty,
/// `frame_size` 0 × 0): what the mean trajectory is fitted on, with no image read or decoded.
pub fn load_trajectories(dataset_dir: &Path, splits: &[&str]) -> Result<Vec<EpisodeData>> {
    let (_, _, keys) = select(dataset_dir, splits)?;
    let rows = surgforge_export::read_episodes(dataset_dir, &keys)
        .map_err(|e| PolicyError::Dataset { path: dataset_dir.to_path_buf(), reason: e.to_string() })?;
    Ok(rows.into_iter().map(|r| EpisodeData::from_rows(r, Vec::new(), (0, 0))).collect())
}

/// Reads the episodes of `splits` (every split when empty) of the version in `dataset_dir`, each
/// shard checked against dataset.json's sha256, and decodes their frames in parallel.
pub fn load(dataset_dir: &Path, splits: &[&str], cfg: &PolicyConfig) -> Result<PolicyData> {
    let (m, dj, keys) = select(dataset_dir, splits)?;
    let normalizer = Normalizer::from_dataset(&m, &dj)?;
    let frame_bytes = cfg.channels() * cfg.network.image_size * cfg.network.image_size * 4;
    let rows = surgforge_export::read_episodes_with_images(dataset_dir, &keys)
        .map_err(|e| PolicyError::Dataset { path: dataset_dir.to_path_buf(), reason: e.to_string() })?;
    let total: usize = rows.iter().map(|r| r.state.len()).sum();
    let limit = 8usize << 30;
    if total.saturating_mul(frame_bytes) > limit {
        return Err(PolicyError::config(
            "network.image_size",
            format!(
                "{total} frames of {frame_bytes} bytes exceed the 8 GiB the decoded frames may take: use smaller frames or fewer episodes"
            ),
        ));
    }
    let episodes = rows
        .into_iter()
        .map(|r| {
            let key = r.entry.key.clone();
            let decoded: Vec<(Vec<f32>, (u32, u32))> = r
                .color
                .par_iter()
                .enumerate()
                .map(|(i, c)| {
                    let d = r.depth.get(i).and_then(|d| d.as_deref());
                    decode_frame(c, d, cfg).map_err(|reason| PolicyError::Frame { key: key.clone(), frame: i, reason })
                })
                .collect::<Result<_>>()?;
            let frame_size = decoded.first().map(|d| d.1).unwrap_or((0, 0));
            let frames: Vec<Vec<f32>> = decoded.into_iter().map(|d| d.0).collect();
            if frames.len() != r.state.len() {
                return Err(PolicyError::Frame {
                    key,
                    frame: frames.len(),
                    reason: format!("{} frames for {} states", frames.len(), r.state.len()),
                });
            }
            Ok(EpisodeData::from_rows(r, frames, frame_size))
        })
        .collect::<Result<Vec<_>>>()?;
    let normalizer = normalizer.with_steps(&episodes);
    Ok(PolicyData { episodes, normalizer, dataset: format!("{} {}", m.name, m.version) })
}

/// A window: its episode and the frame it ends at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowRef {
    pub episode: usize,
    pub end: usize,
}

/// Every `stride`-th window of every episode (each episode's last frame always ends one).
pub fn windows(episodes: &[EpisodeData], stride: usize) -> Vec<WindowRef> {
    let mut out = Vec::new();
    for (e, ep) in episodes.iter().enumerate() {
        let n = ep.len();
        let mut t = 0;
        while t < n {
            out.push(WindowRef { episode: e, end: t });
            t += stride;
        }
        if n > 0 && (n - 1) % stride != 0 {
            out.push(WindowRef { episode: e, end: n - 1 });
        }
    }
    out
}

/// A batch's values, flat: images `[B·w, C, S, S]`, inputs `[B, w, 32]` ([`Normalizer::input`])
/// and targets `[B, w, 16]` ([`Normalizer::target`]); also each sample's last previous action.
pub struct Batch {
    pub size: usize,
    pub images: Vec<f32>,
    pub prev_actions: Vec<f32>,
    pub targets: Vec<f32>,
    pub last_prev: Vec<[f32; STATE_LEN]>,
}

/// The frame index of window step `k` (0 = oldest) of a window of `w` ending at `end`.
pub fn step_frame(end: usize, w: usize, k: usize) -> Option<usize> {
    (end + k + 1).checked_sub(w)
}

/// Assembles `refs` into a batch (frames copied in parallel), inputs and targets made with `norm`
/// (the model's: a trained policy keeps the statistics of the data it was trained on). Window steps
/// before an episode's first frame repeat the first frame's input and target. With `noise`
/// (training: a seeded generator and σ in `step_std` units), Gaussian noise is added to the
/// previous actions the inputs are made of; the targets stay those of the recorded actions.
pub fn batch(
    data: &PolicyData,
    refs: &[WindowRef],
    w: usize,
    norm: &Normalizer,
    residual: bool,
    mut noise: Option<(&mut Rng, f64)>,
) -> Batch {
    let frame_len = data.episodes.first().and_then(|e| e.frames.first()).map(|f| f.len()).unwrap_or(0);
    let mut images = vec![0f32; refs.len() * w * frame_len];
    images.par_chunks_mut(frame_len.max(1)).enumerate().for_each(|(i, dst)| {
        let (b, k) = (i / w, i % w);
        let r = refs[b];
        let ep = &data.episodes[r.episode];
        let f = step_frame(r.end, w, k).unwrap_or(0);
        dst.copy_from_slice(&ep.frames[f]);
    });
    let mut prev_actions = Vec::with_capacity(refs.len() * w * INPUT_LEN);
    let mut targets = Vec::with_capacity(refs.len() * w * STATE_LEN);
    let mut last_prev = Vec::with_capacity(refs.len());
    for r in refs {
        let ep = &data.episodes[r.episode];
        // The noisy previous actions of this window, by frame (a frame repeated by padding keeps
        // its noise, as the repeated frame keeps its input in closed loop).
        let mut noisy: Vec<(usize, [f32; STATE_LEN])> = Vec::with_capacity(w + 1);
        let mut seen = |f: usize| -> [f32; STATE_LEN] {
            if let Some((_, v)) = noisy.iter().find(|(g, _)| *g == f) {
                return *v;
            }
            let mut v = previous(ep, f);
            if let Some((rng, sigma)) = noise.as_mut() {
                for (i, x) in v.iter_mut().enumerate() {
                    if i != CUTTING {
                        *x += (rng.normal() * *sigma) as f32 * norm.step_std[i];
                    }
                }
            }
            noisy.push((f, v));
            v
        };
        for k in 0..w {
            let f = step_frame(r.end, w, k).unwrap_or(0);
            let prev_seen = seen(f);
            let before_seen = if f == 0 { prev_seen } else { seen(f - 1) };
            prev_actions.extend_from_slice(&norm.input(&prev_seen, &before_seen, f));
            targets.extend_from_slice(&norm.target(&ep.actions[f], &previous(ep, f), residual));
        }
        last_prev.push(previous(ep, r.end));
    }
    Batch { size: refs.len(), images, prev_actions, targets, last_prev }
}

/// A deterministic generator for shuffling and the history noise: surgforge's SplitMix64 stream
/// (`surgforge_contract::SplitMix64`), its state the one number a checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        let mut g = surgforge_contract::SplitMix64(self.0);
        let v = g.next_u64();
        self.0 = g.0;
        v
    }
    /// A standard normal value (Box–Muller; not `SplitMix64::gaussian`'s clamping of the first
    /// draw but a half-step offset, the stream the shipped policy was trained with).
    pub fn normal(&mut self) -> f64 {
        let u1 = ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u2 = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(n: usize) -> EpisodeData {
        EpisodeData {
            key: "p/e".into(),
            patient_id: "p".into(),
            scene_id: "p".into(),
            split: "train".into(),
            states: (0..n).map(|i| [i as f32; 16]).collect(),
            actions: (0..n).map(|i| [i as f32 + 1.0; 16]).collect(),
            frames: (0..n).map(|i| vec![i as f32; 2]).collect(),
            frame_size: (1, 1),
        }
    }

    #[test]
    fn windows_stay_in_their_episode_and_pad_with_the_first_frame() {
        let data = PolicyData {
            episodes: vec![ep(5), ep(3)],
            normalizer: Normalizer { mean: [0.0; 16], std: [1.0; 16], step_std: [0.5; 16] },
            dataset: String::new(),
        };
        let w = windows(&data.episodes, 2);
        assert_eq!(
            w.iter().map(|r| (r.episode, r.end)).collect::<Vec<_>>(),
            vec![(0, 0), (0, 2), (0, 4), (1, 0), (1, 2)]
        );
        let b = batch(&data, &[WindowRef { episode: 1, end: 1 }], 3, &data.normalizer, false, None);
        // Frames 0, 0, 1 of episode 1; previous actions: the first state, the first state, action 0;
        // their changes (in step_std units of 0.5): none, none, 1 / 0.5.
        assert_eq!(b.images, vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
        assert_eq!(b.prev_actions.iter().step_by(INPUT_LEN).copied().collect::<Vec<_>>(), vec![0.0, 0.0, 1.0]);
        assert_eq!(b.prev_actions.iter().skip(16).step_by(INPUT_LEN).copied().collect::<Vec<_>>(), vec![0.0, 0.0, 2.0]);
        // Not the previous cutting flag, nor its change.
        assert!(b.prev_actions.chunks(INPUT_LEN).all(|c| c[CUTTING] == 0.0 && c[STATE_LEN + CUTTING] == 0.0));
        assert_eq!(b.prev_actions[2 * INPUT_LEN + CUTTING - 1], 1.0);
        // The time input: frames 0, 0, 1.
        assert_eq!(
            b.prev_actions.iter().skip(32).step_by(INPUT_LEN).copied().collect::<Vec<_>>(),
            vec![0.0, 0.0, 1.0 / TIME_SCALE]
        );
        assert_eq!(b.targets.iter().step_by(16).copied().collect::<Vec<_>>(), vec![1.0, 1.0, 2.0]);
        assert_eq!(b.last_prev, vec![[1.0; 16]]);
        // Residual: each target is the change from the previous action, in step_std units, but for
        // the cutting flag's, which is the flag z-scored.
        let r = batch(&data, &[WindowRef { episode: 1, end: 1 }], 3, &data.normalizer, true, None);
        // Noise moves the inputs (a padded frame's as its original's), never the targets, and is
        // the same for the same generator.
        let mut rng = Rng(5);
        let noisy = batch(&data, &[WindowRef { episode: 1, end: 1 }], 3, &data.normalizer, true, Some((&mut rng, 0.5)));
        assert_eq!(noisy.targets, r.targets);
        assert_ne!(noisy.prev_actions, r.prev_actions);
        assert_eq!(noisy.prev_actions[..INPUT_LEN], noisy.prev_actions[INPUT_LEN..2 * INPUT_LEN]);
        let again =
            batch(&data, &[WindowRef { episode: 1, end: 1 }], 3, &data.normalizer, true, Some((&mut Rng(5), 0.5)));
        assert_eq!(again.prev_actions, noisy.prev_actions);
        assert_eq!(r.targets.iter().step_by(16).copied().collect::<Vec<_>>(), vec![2.0, 2.0, 2.0]);
        assert_eq!(r.targets.iter().skip(CUTTING).step_by(16).copied().collect::<Vec<_>>(), vec![1.0, 1.0, 2.0]);
        let n = &data.normalizer;
        let a = n.action(&n.target(&[3.0; 16], &[1.0; 16], true), &[1.0; 16], true);
        assert_eq!(a, [3.0; 16]);
    }

    #[test]
    fn step_spread_is_measured_on_the_episodes() {
        // Every change is +1 except at each episode's first frame (action 0 − state 0 = 1 too).
        let n = Normalizer { mean: [0.0; 16], std: [1.0; 16], step_std: [1.0; 16] }.with_steps(&[ep(5)]);
        assert!(n.step_std.iter().all(|s| (*s - 1e-3).abs() < 1e-9), "{:?}", n.step_std);
    }

    #[test]
    fn shuffles_are_deterministic() {
        let mut a: Vec<usize> = (0..50).collect();
        let mut b = a.clone();
        Rng(7).shuffle(&mut a);
        Rng(7).shuffle(&mut b);
        assert_eq!(a, b);
        assert_ne!(a, (0..50).collect::<Vec<_>>());
    }
}
