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
