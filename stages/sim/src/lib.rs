//! `sim`: a steppable kinematic tumour-removal environment on a scene (issue 17), and the CPU
//! RGB-D renderer it and the scripted expert draw with.
//!
//! Layers: [`pose`] and [`shapes`] (geometry), [`raster`] (the CPU renderer, no knowledge of
//! surgery), [`scene`] (scene.json → [`SimScene`]), [`tools`] (tool meshes and the per-frame draw
//! list), [`sdf`] (signed distances to the organ meshes), [`env`] (reset / step, the task physics,
//! success and failure), [`params`] (every limit, with its default).

pub mod env;
#[cfg(any(test, feature = "fixture"))]
pub mod fixture;
pub mod params;
pub mod pose;
pub mod raster;
pub mod scene;
pub mod sdf;
pub mod shapes;
pub mod tools;

use std::path::PathBuf;

pub use env::{Clamps, Env, EpisodeMetrics, Failure, Observation, StepInfo};
pub use params::{Randomisation, SimParams};
pub use raster::{DrawItem, Lighting, Rasteriser, RgbdFrame, View};
pub use scene::SimScene;
pub use tools::{Placement, SceneMeshes, ToolGeometry};

/// What went wrong, with what it was about.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{path}: field {field:?}: {why}")]
    SceneJson { path: PathBuf, field: String, why: String },
    #[error("scene: {0}")]
    Scene(#[from] surgforge_scene::SceneError),
    #[error("the scene cannot be simulated: {0}")]
    BadScene(String),
    #[error("parameter {name} = {value}: {why}")]
    InvalidParameter { name: &'static str, value: String, why: String },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}
