//! `ct`: a patient's CT (and provided label map) → the canonical volume every later stage reads.
//!
//! Takes a NIfTI-1 or NIfTI-2 file (`.nii`, `.nii.gz`, `.hdr`/`.img`) or a DICOM series folder, and an
//! optional label map on the CT's grid. Gives a [`CtVolume`] in Hounsfield units on a grid whose
//! voxel axes point along R, A and S (RAS+), reached by permuting and flipping axes only, so voxel
//! values are never interpolated unless resampling is asked for, and the affine stays exact; the
//! stage ([`stage::CtStage`]) writes it as `ct.nii.gz` (and `labels.nii.gz`).
//! Guarantees: a label map is put through the very same reorientation and must lie on its CT's grid;
//! the same input bytes and parameters give the same output bytes; a malformed file is an error
//! naming it, never a panic.

pub mod dicom;
pub mod inspect;
pub mod nifti;
pub mod orient;
pub mod phantom;
pub mod resample;
pub mod stage;
pub mod value_stats;
pub mod volume;

pub use volume::{Affine, CtVolume, LabelMap, Volume};
