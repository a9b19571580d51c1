//! Closed loop: a controller acts in the environment (`surgforge-sim`) from what the camera shows,
//! each action stepped for one control period and fed back as the next step's previous action, as
//! the study evaluates its policy; the episode runs until the environment says it is done (success
//! or a failure with its reason, the time limit included).
//!
//! Controllers: the trained policy (each new frame encoded once, its features kept for the window),
//! the mean-trajectory baseline (the training episodes' actions averaged frame by frame, replayed
//! open loop in the scene frame — what the data give without looking), and the scene's recorded
//! demonstration replayed (what the data's own expert scores there).

use std::collections::VecDeque;
use std::time::Instant;

use burn::prelude::*;
use serde::{Deserialize, Serialize};
use surgforge_contract::ToolState;
use surgforge_sim::{Env, EpisodeMetrics};

use crate::data::{self, EpisodeData, INPUT_LEN, STATE_LEN};
use crate::error::{PolicyError, Result};
use crate::saved::SavedPolicy;

/// What chooses the next action.
pub trait Controller {
    fn name(&self) -> String;
    /// Forget the previous episode; `start` is the tools' state at the first frame.
    fn reset(&mut self, start: &[f32; STATE_LEN]);
    /// The action for frame `t` (what the camera shows now).
    fn act(&mut self, t: usize, frame: &surgforge_sim::RgbdFrame) -> Result<[f32; STATE_LEN]>;
}

/// The policy in closed loop: the last `w` frames' features and previous actions.
pub struct PolicyController<'a> {
    policy: &'a SavedPolicy,
    features: VecDeque<Tensor<2>>,
    inputs: VecDeque<[f32; INPUT_LEN]>,
    /// The previous action (what the next step's input is made of) and the one before it.
    next_prev: [f32; STATE_LEN],
    before: [f32; STATE_LEN],
}

impl<'a> PolicyController<'a> {
    pub fn new(policy: &'a SavedPolicy) -> Self {
        PolicyController {
            policy,
            features: VecDeque::new(),
            inputs: VecDeque::new(),
            next_prev: [0.0; STATE_LEN],
            before: [0.0; STATE_LEN],
        }
    }
}

/// Unit quaternions (a zero one is left for the environment to refuse) and a 0/1 cutting flag.
fn tidy(mut a: [f32; STATE_LEN]) -> [f32; STATE_LEN] {
    for q in [3, 10] {
        let n = a[q..q + 4].iter().map(|v| v * v).sum::<f32>().sqrt();
        if n > 1e-6 {
            a[q..q + 4].iter_mut().for_each(|v| *v /= n);
        }
    }
    a[data::CUTTING] = if a[data::CUTTING] > 0.5 { 1.0 } else { 0.0 };
    a
}

impl Controller for PolicyController<'_> {
    fn name(&self) -> String {
        format!("policy (w = {})", self.policy.description.config.network.window)
    }

    fn reset(&mut self, start: &[f32; STATE_LEN]) {
        self.features.clear();
        self.inputs.clear();
        self.next_prev = *start;
        self.before = *start;
    }

    fn act(&mut self, t: usize, frame: &surgforge_sim::RgbdFrame) -> Result<[f32; STATE_LEN]> {
        let cfg = &self.policy.description.config;
        let w = cfg.network.window;
        let device = &self.policy.device;
        let x = data::frame_from_pixels(frame.width, frame.height, &frame.rgb, Some(&frame.depth_mm), cfg)
            .map_err(|e| PolicyError::config("(rollout)", e))?;
        let s = cfg.network.image_size;
        let f = self.policy.net.encode(Tensor::<4>::from_data(TensorData::new(x, [1, cfg.channels(), s, s]), device));
        let norm = &self.policy.description.normalizer;
        let input = norm.input(&self.next_prev, &self.before, t);
        // Before the first frame, the window repeats it (as training pads).
        if self.features.is_empty() {
            for _ in 1..w {
                self.features.push_back(f.clone());
                self.inputs.push_back(input);
            }
        }
        self.features.push_back(f);
        self.inputs.push_back(input);
        while self.features.len() > w {
            self.features.pop_front();
            self.inputs.pop_front();
        }
        let feats = Tensor::cat(self.features.iter().cloned().collect(), 0).unsqueeze_dim::<3>(0);
        let p: Vec<f32> = self.inputs.iter().flatten().copied().collect();
        let prev_t = Tensor::<3>::from_data(TensorData::new(p, [1, w, INPUT_LEN]), device);
        let out: Vec<f32> = self.policy.net.decode(feats, prev_t).into_data().try_to_vec::<f32>().unwrap_or_default();
        let out = &out[(w - 1) * STATE_LEN..w * STATE_LEN];
        let a = tidy(norm.action(out, &self.next_prev, cfg.network.residual));
        self.before = self.next_prev;
        self.next_prev = a;
        Ok(a)
    }
}

/// Action `t` of an open-loop sequence; past its end, its last (zeros when it is empty).
fn action_at(actions: &[[f32; STATE_LEN]], t: usize) -> [f32; STATE_LEN] {
    actions.get(t).or(actions.last()).copied().unwrap_or([0.0; STATE_LEN])
}

/// The mean-trajectory baseline: frame t's action averaged over the training episodes that are
/// that long (quaternions brought into one hemisphere, averaged and normalised; the flag by
/// majority); past the longest, its last action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeanTrajectory {
    pub actions: Vec<[f32; STATE_LEN]>,
}

impl MeanTrajectory {
    pub fn fit(episodes: &[EpisodeData]) -> Self {
        let longest = episodes.iter().map(|e| e.len()).max().unwrap_or(0);
        let actions = (0..longest)
            .map(|t| {
                let mut sum = [0f64; STATE_LEN];
                let mut n = 0usize;
                let mut reference: Option<[f32; STATE_LEN]> = None;
                for e in episodes.iter().filter(|e| e.len() > t) {
                    let mut a = e.actions[t];
                    // q and −q are one rotation: each quaternion joins the first one's hemisphere.
                    let r = *reference.get_or_insert(a);
                    for q in [3, 10] {
                        if (q..q + 4).map(|i| a[i] * r[i]).sum::<f32>() < 0.0 {
                            a[q..q + 4].iter_mut().for_each(|v| *v = -*v);
                        }
                    }
                    for (s, v) in sum.iter_mut().zip(&a) {
                        *s += *v as f64;
                    }
                    n += 1;
                }
                tidy(std::array::from_fn(|i| (sum[i] / n.max(1) as f64) as f32))
            })
            .collect();
        MeanTrajectory { actions }
    }

    pub fn at(&self, t: usize) -> [f32; STATE_LEN] {
        action_at(&self.actions, t)
    }
}

impl Controller for MeanTrajectory {
    fn name(&self) -> String {
        "mean trajectory".into()
    }
    fn reset(&mut self, _start: &[f32; STATE_LEN]) {}
    fn act(&mut self, t: usize, _frame: &surgforge_sim::RgbdFrame) -> Result<[f32; STATE_LEN]> {
        Ok(self.at(t))
    }
}

/// A recorded demonstration replayed open loop, action by action (past its end, its last action):
/// what the data's own expert scores in the environment — the bar for imitation, and a check that
/// recorder and environment agree.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    pub actions: Vec<[f32; STATE_LEN]>,
}

impl Controller for Replay {
    fn name(&self) -> String {
        "recorded demonstration".into()
    }
    fn reset(&mut self, _start: &[f32; STATE_LEN]) {}
    fn act(&mut self, t: usize, _frame: &surgforge_sim::RgbdFrame) -> Result<[f32; STATE_LEN]> {
        Ok(action_at(&self.actions, t))
    }
}

/// One closed-loop episode's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Rollout {
    pub controller: String,
    pub environment: String,
    pub success: bool,
    /// The failure's reason (`penetration`, `healthy_tissue_cut`, `tumour_dropped`,
    /// `left_workspace`, `timeout`), absent on success.
    pub failure: Option<String>,
    pub metrics: EpisodeMetrics,
    pub seconds: f64,
    /// Every action stepped, in order (not in the report; `pipeline policy rollout --trajectories`
    /// writes them).
    #[serde(skip)]
    pub actions: Vec<[f32; STATE_LEN]>,
}

/// Runs `controller` in `env` from `start` until the episode is done.
pub fn rollout(
    env: &mut Env,
    controller: &mut dyn Controller,
    environment: &str,
    start: &[f32; STATE_LEN],
    seed: u64,
) -> Result<Rollout> {
    let started = Instant::now();
    env.reset_to(seed, &ToolState(*start));
    controller.reset(start);
    let mut t = 0;
    let mut actions = Vec::new();
    env.render();
    while !env.done() {
        let action = controller.act(t, env.frame())?;
        env.step(&ToolState(action));
        actions.push(action);
        t += 1;
    }
    let metrics = env.metrics();
    Ok(Rollout {
        controller: controller.name(),
        environment: environment.into(),
        success: metrics.success,
        failure: metrics.failure.map(|f| f.as_str().to_string()),
        metrics,
        seconds: started.elapsed().as_secs_f64(),
        actions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(q: [f32; 4], cutting: f32) -> EpisodeData {
        let mut a = [0f32; STATE_LEN];
        a[3..7].copy_from_slice(&q);
        a[10..14].copy_from_slice(&q);
        a[14] = cutting;
        EpisodeData {
            key: "p/e".into(),
            patient_id: "p".into(),
            scene_id: "p".into(),
            split: "train".into(),
            states: vec![a],
            actions: vec![a],
            frames: vec![vec![0.0]],
            frame_size: (1, 1),
        }
    }

    #[test]
    fn mean_trajectory_averages_rotations_not_signs() {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        // The same rotation twice, once as −q: the mean is that rotation (a sign-blind mean is 0).
        let m = MeanTrajectory::fit(&[
            episode([h, 0.0, 0.0, h], 1.0),
            episode([-h, 0.0, 0.0, -h], 1.0),
            episode([h, 0.0, 0.0, h], 0.0),
        ]);
        let a = m.at(0);
        for q in [3, 10] {
            assert!((a[q] - h).abs() < 1e-6 && (a[q + 3] - h).abs() < 1e-6, "{:?}", &a[q..q + 4]);
        }
        assert_eq!(a[14], 1.0);
        assert_eq!(m.at(5), a);
    }
}
