//! Autonomous camera guidance from demonstrations, the model half (the second source study).
//!
//! Takes 9-D tuples — left instrument, right instrument and camera positions, millimetres in a task
//! frame, at 125 Hz — from the study's MATLAB files ([`mat`], [`study`]), from synthetic
//! demonstrations ([`synthetic`]) or from any row-major `n × d` slice of samples.
//! Gives a Gaussian mixture with full covariances fitted by EM ([`gmm::fit`]), the number of
//! components chosen by BIC with the BIC/AIC curve and its SVG plot ([`select`]), Gaussian mixture
//! regression of some dimensions (the camera) on others (the instruments) ([`gmr`]), and a
//! documented JSON model file ([`model`]).
//! Guarantees: no I/O except the thin file helpers named `read_*`/`write_*`; no panics on any input
//! (malformed files and degenerate data are error values); the same input and parameters give the
//! same bytes whatever the number of threads.

mod cholesky;
pub mod dataset;
pub mod eval;
pub mod gmm;
pub mod gmr;
mod kernel;
mod kmeans;
pub mod mat;
pub mod mat_write;
pub mod model;
pub mod select;
pub mod stage;
pub mod study;
pub mod synthetic;

pub use gmm::{Fit, FitParams, FitStats, Gmm, GmmError, fit};
pub use gmr::{GmrError, Regression};
pub use model::{ModelFile, read_model, write_model};
pub use select::{SelectParams, Selection, select};
pub use stage::{GuidanceParams, GuidanceStage};
pub use study::{StudyRecording, TASK_ORIGIN_MM, TUPLE_NAMES, decode_study, read_study};
