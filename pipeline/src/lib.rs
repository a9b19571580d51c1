//! surgforge's pipeline: the manifest, planning, the artifact store, the runner, progress, the CLI
//! and the one adapter from the stage contract to the runner ([`stages`]). The only crate that knows
//! every stage; stage crates know only the types of the inputs they read and `surgforge-contract`.

pub mod cli;
pub mod manifest;
pub mod plan;
pub mod progress;
pub mod runner;
pub mod stages;
pub mod store;
