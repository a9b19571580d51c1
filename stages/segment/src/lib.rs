//! `segment`: kidney / tumour / cyst label maps from a canonical CT with a 3D U-Net in burn.
//!
//! Takes a CT in Hounsfield units ([`surgforge_ct::Volume<i16>`]) and a [`Model`] (a directory with
//! `model.json` and safetensors weights). Gives a [`LabelMap`](surgforge_ct::LabelMap) on the CT's very
//! grid (same dims and affine) holding the model's label values (KiTS: 1 kidney, 2 tumour, 3 cyst).
//! Guarantees: the same CT, model and options give the same labels on the same backend; an all-air CT,
//! a missing or corrupt model file and an empty kidney prediction are errors, never panics.
//!
//! The design is nnU-Net's (Isensee et al., 2021) for CT:
//! - [`architecture`] / [`network`]: `PlainConvUNet` — conv → instance norm → LeakyReLU blocks, strided
//!   convolutions down, transposed convolutions up, skip concatenation, deep supervision;
//! - [`preprocess`]: RAS+ orientation, crop to the body, resampling to the model's spacing, clipping to
//!   the training foreground's 0.5–99.5 percentiles, z-normalisation;
//! - [`inference`]: sliding window with Gaussian importance weighting, overlap 0.5, mirroring TTA;
//! - [`cpu`]: the network's inference forward pass on the CPU with kernels of our own (burn's flex
//!   convolutions are 2.6–3.5× PyTorch's time; these match it), used by the sliding window on the CPU;
//! - [`postprocess`]: largest kidney components (≤ 2), lesions touching a kidney, holes filled;
//! - [`train`]: Dice + cross-entropy, foreground oversampling, spatial and intensity augmentation;
//! - [`weights`]: safetensors with nnU-Net's tensor names (PyTorch weights load as they are);
//! - [`metrics`]: Dice and HD95.
//!
//! - [`stage`]: the segment stage's contract (provided labels passed on, or the U-Net's, with Dice and
//!   HD95 against the provided ones).
//!
//! Backends: burn's `flex` CPU backend always; `wgpu` and `cuda` with the cargo features of those
//! names (pick with [`Model::load`]'s device, e.g. `Device::cuda(0)`).

pub mod architecture;
pub mod augment;
pub mod cpu;
pub mod error;
pub mod inference;
pub mod metrics;
pub mod model;
pub mod network;
pub mod nnunet;
pub mod postprocess;
pub mod preprocess;
pub mod segment;
pub mod stage;
pub mod train;
pub mod weights;

pub use architecture::UNetConfig;
pub use burn::tensor::Device;
pub use error::SegmentError;
pub use metrics::{dice, hd95};
pub use model::{LabelSpec, Model, ModelDescription, Normalization, Preparation, Region};
pub use network::UNet;
pub use postprocess::PostProcess;
pub use segment::{InferenceOptions, segment};
pub use stage::{SegmentMethod, SegmentParams, VERSION};
pub use train::{TrainConfig, TrainEvent, TrainSummary, train};

/// The CPU device every build has.
pub fn cpu_device() -> Device {
    Device::flex()
}
