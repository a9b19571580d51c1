//! surgforge-policy: the source study's ViT-LSTM imitation policy in burn, trained on a surgforge
//! dataset version and evaluated offline on its held-out patients. See README.md.

pub mod config;
pub mod data;
pub mod error;
pub mod eval;
pub mod model;
pub mod plot;
pub mod rollout;
pub mod saved;
pub mod train;
pub mod vit_import;

pub use config::{NetworkConfig, PolicyConfig, TrainConfig};
pub use data::{PolicyData, load, load_trajectories};
pub use error::{PolicyError, Result};
pub use eval::OfflineMetrics;
pub use model::Policy;
pub use rollout::{Controller, MeanTrajectory, PolicyController, Replay, Rollout, rollout};
pub use saved::{PolicyDescription, SavedPolicy};
pub use train::{EpochRecord, TrainEvent, TrainOptions, TrainSummary, train, train_with};
pub use vit_import::{VitImport, import_vit};

/// The compute device `spec` names: `cpu` (burn's flex backend, in every build), `wgpu` (the
/// adapter wgpu prefers; `wgpu:N` the N-th discrete GPU) with the `wgpu` feature, `cuda` or
/// `cuda:N` with the `cuda` feature. GPU runs are not bit-reproducible as CPU runs are.
pub fn device(spec: &str) -> Result<burn::prelude::Device> {
    use burn::prelude::Device;
    let bad = |problem: String| PolicyError::config("--device", problem);
    let (kind, index) = match spec.split_once(':') {
        Some((k, i)) => {
            (k, Some(i.parse::<usize>().map_err(|_| bad(format!("`{spec}`: `{i}` is not a device index")))?))
        }
        None => (spec, None),
    };
    let missing = |k: &str| bad(format!("`{k}`: this build has no {k} backend (build with `--features {k}`)"));
    match kind {
        "cpu" if index.is_none() => Ok(Device::flex()),
        "wgpu" => {
            #[cfg(feature = "wgpu")]
            {
                Ok(Device::wgpu(index.map(burn::tensor::DeviceKind::DiscreteGpu).unwrap_or_default()))
            }
            #[cfg(not(feature = "wgpu"))]
            {
                let _ = index;
                Err(missing(kind))
            }
        }
        "cuda" => {
            #[cfg(feature = "cuda")]
            {
                Ok(Device::cuda(index.unwrap_or(0)))
            }
            #[cfg(not(feature = "cuda"))]
            {
                Err(missing(kind))
            }
        }
        _ => Err(bad(format!("`{spec}`: not cpu, wgpu[:N] or cuda[:N]"))),
    }
}

/// Offline metrics of a saved policy on `data` (every frame of every episode ends a window), its
/// inputs normalised with the policy's own statistics (not `data`'s).
pub fn evaluate(policy: &SavedPolicy, data: &PolicyData, batch_size: usize) -> OfflineMetrics {
    let cfg = &policy.description.config;
    let refs = data::windows(&data.episodes, 1);
    let (pred, _) = eval::predict(
        &policy.net,
        &policy.description.normalizer,
        data,
        &refs,
        cfg.network.window,
        cfg.network.residual,
        batch_size,
        &cfg.temporal_weights(),
        &policy.device,
    );
    let truth: Vec<[f32; 16]> = refs.iter().map(|r| data.episodes[r.episode].actions[r.end]).collect();
    eval::metrics(&pred, &truth, data.episodes.len())
}

/// Offline metrics of the mean-trajectory baseline on `data` (frame t predicted as its action t).
pub fn evaluate_mean_trajectory(traj: &MeanTrajectory, data: &PolicyData) -> OfflineMetrics {
    let refs = data::windows(&data.episodes, 1);
    let pred: Vec<[f32; 16]> = refs.iter().map(|r| traj.at(r.end)).collect();
    let truth: Vec<[f32; 16]> = refs.iter().map(|r| data.episodes[r.episode].actions[r.end]).collect();
    eval::metrics(&pred, &truth, data.episodes.len())
}

/// Offline metrics of holding still: frame t's action predicted as the previous one (the state at
/// frame t) — what a network that only copies its last input would score at 30 Hz.
pub fn evaluate_hold(data: &PolicyData) -> OfflineMetrics {
    let refs = data::windows(&data.episodes, 1);
    let pred: Vec<[f32; 16]> = refs.iter().map(|r| data::previous(&data.episodes[r.episode], r.end)).collect();
    let truth: Vec<[f32; 16]> = refs.iter().map(|r| data.episodes[r.episode].actions[r.end]).collect();
    eval::metrics(&pred, &truth, data.episodes.len())
}

/// One environment of a split: a scene, and the first recorded episode that shows it.
#[derive(Debug, Clone)]
pub struct Environment {
    /// `<patient>/<scene id>`.
    pub name: String,
    /// The scene's directory in the dataset version.
    pub dir: std::path::PathBuf,
    /// The episode's first state (where the tools start).
    pub start: [f32; 16],
    /// The recorded frames' width and height.
    pub frame_size: (u32, u32),
    /// The episode's index in the data's episodes.
    pub episode: usize,
}

/// The environments of `data`'s episodes, one per scene, in the episodes' order.
pub fn environments(version_dir: &std::path::Path, data: &PolicyData) -> Vec<Environment> {
    let mut seen = std::collections::BTreeSet::new();
    data.episodes
        .iter()
        .enumerate()
        .filter(|(_, e)| !e.is_empty() && seen.insert((e.patient_id.clone(), e.scene_id.clone())))
        .map(|(i, e)| Environment {
            name: format!("{}/{}", e.patient_id, e.scene_id),
            dir: surgforge_shard::scene_dir(version_dir, &e.patient_id, &e.scene_id),
            start: e.states[0],
            frame_size: e.frame_size,
            episode: i,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn devices_by_name() {
        assert!(super::device("cpu").is_ok());
        let e = super::device("cuda:x").unwrap_err().to_string();
        assert!(e.contains("--device") && e.contains("`x` is not a device index"), "{e}");
        let e = super::device("tpu").unwrap_err().to_string();
        assert!(e.contains("not cpu, wgpu[:N] or cuda[:N]"), "{e}");
        #[cfg(not(feature = "wgpu"))]
        {
            let e = super::device("wgpu:1").unwrap_err().to_string();
            assert!(e.contains("--features wgpu"), "{e}");
        }
        #[cfg(not(feature = "cuda"))]
        {
            let e = super::device("cuda").unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
    }
}
