//! surgforge's pipeline: the manifest, planning, the artifact store, the runner and progress. The only
//! crate that knows every stage; stage crates know only the types of the inputs they read.

pub mod dataset;
pub mod inspect;
pub mod manifest;
pub mod plan;
pub mod progress;
pub mod runner;
pub mod segmenter;
pub mod stages;
pub mod status;
pub mod store;
pub mod synth;
pub mod validate;
