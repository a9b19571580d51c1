//! What every surgforge stage crate shares, and nothing else.
//!
//! Takes nothing; gives the [`Stage`] and [`DatasetStage`] contracts that the pipeline's one adapter
//! drives, and the value types that more than one stage reads or writes: the 16-value
//! [`ToolState`], a rigid [`Pose`], [`CameraIntrinsics`] and the seeded [`SplitMix64`] generator
//! whose streams are frozen (a golden test holds them). Guarantees: no I/O, no panics, and no type
//! here depends on any stage.

mod camera;
pub mod pose;
mod rng;
pub mod stage;
mod tool_state;

pub use camera::{CameraIntrinsics, RegionOfInterest};
pub use pose::Pose;
pub use rng::SplitMix64;
pub use stage::{
    ArtefactStage, CommittedStage, DatasetContext, DatasetStage, FileError, Metrics, Patient, PatientResults, Stage,
    SyntheticDemos, Upstream,
};
pub use toml;
pub use tool_state::{STATE_NAMES, STATE_UNITS, ToolState};

/// For the crash tests: when `SURGFORGE_PAUSE_BEFORE_COMMIT_MS` is set, holds a finished but
/// uncommitted result (a stage's temporary directory, a dataset version's, a release's) for that
/// many milliseconds before the rename that commits it, so a test can kill the process there.
pub fn pause_before_commit() {
    if let Ok(ms) = std::env::var("SURGFORGE_PAUSE_BEFORE_COMMIT_MS")
        && let Ok(ms) = ms.parse()
    {
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
}
