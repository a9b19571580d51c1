//! LeRobot v3.0 datasets from surgforge dataset versions (`pipeline export lerobot`, the release's
//! `lerobot` format).
//!
//! The layout follows `lerobot` 0.4's own writer (`lerobot/datasets/utils.py`, `lerobot_dataset.py`,
//! `compute_stats.py`); depth videos follow LeRobot 0.6's `DepthEncoderConfig`. See README.md.

pub mod error;
pub use surgforge_demos::lerobot_info as info;
pub mod params;
pub mod shard_read;
pub mod stats;
mod tables;
pub mod video;
pub mod write;

pub use error::{ExportError, Result};
pub use params::{ImageStats, ImageStorage, LeRobotParams, VideoParams};
pub use shard_read::{EpisodeRows, read_episodes, read_episodes_with_images};
pub use write::{ExportSummary, LeRobotRelease, export_lerobot, write_lerobot};
