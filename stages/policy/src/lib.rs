//! surgforge-policy: the source study's ViT-LSTM imitation policy in burn, trained on a surgforge
//! dataset version and evaluated offline on its held-out patients. See README.md.

pub mod config;
pub mod data;
pub mod error;
pub mod eval;
pub mod model;
pub mod saved;
pub mod train;

pub use config::{NetworkConfig, PolicyConfig, TrainConfig};
pub use data::{PolicyData, load};
pub use error::{PolicyError, Result};
pub use eval::OfflineMetrics;
pub use model::Policy;
pub use saved::{PolicyDescription, SavedPolicy};
pub use train::{EpochRecord, TrainEvent, TrainSummary, train};

/// Offline metrics of a saved policy on `data` (every frame of every episode ends a window).
pub fn evaluate(policy: &SavedPolicy, data: &PolicyData, batch_size: usize) -> OfflineMetrics {
    let cfg = &policy.description.config;
    let refs = data::windows(&data.episodes, 1);
    let (pred, _) = eval::predict(
        &policy.net,
        data,
        &refs,
        cfg.network.window,
        batch_size,
        &cfg.temporal_weights(),
        &policy.device,
    );
    let truth: Vec<[f32; 16]> = refs.iter().map(|r| data.episodes[r.episode].actions[r.end]).collect();
    eval::metrics(&pred, &truth, data.episodes.len())
}
