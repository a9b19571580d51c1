//! NIfTI-1 and NIfTI-2 images: `.nii`, `.nii.gz` (multi-member gzip too) and `.hdr`/`.img` pairs (either
//! half gzipped), read and decoded.
//!
//! [`header`] parses the header over bytes; [`source`] finds the files and streams them (inflating on
//! the fly, so the compressed file is never held whole in memory); `convert.rs` decodes stored voxels
//! (any datatype, either byte order, with scl_slope/scl_inter) to the canonical types: i16 Hounsfield
//! units for CTs and u8 labels, as [`NiftiImage`] (`image.rs`) offers them for an image in memory, with
//! `typed.rs`'s per-datatype parallel passes (label conversion, inspect's statistics). A
//! single-member `.nii.gz` is inflated on two threads straight into the final buffer
//! ([`parallel_inflate`]) when a second core is free ([`Inflate`], `inflate_choice.rs`); otherwise, or
//! when anything goes wrong there, it takes the streaming path, where [`read_hu`] (`reader.rs`) inflates
//! on one thread while it converts on another. `writer.rs` encodes and writes images ([`encode`],
//! [`write`]); `error.rs` holds [`NiftiError`].
//!
//! Layers, bottom up: `error`, [`header`], `convert`, `typed`; [`source`], `inflate`, [`parallel_inflate`],
//! `image`, `inflate_choice`; then `reader` and `writer`. This file only declares them and re-exports
//! the public API.

mod convert;
mod error;
pub mod header;
pub(crate) mod huge;
mod image;
pub(crate) mod inflate;
mod inflate_choice;
pub mod parallel_inflate;
mod reader;
pub(crate) mod source;
#[cfg(test)]
mod tests;
mod typed;
mod writer;

pub use error::NiftiError;
pub use header::{DataType, Extension, HeaderError, NiftiHeader};
pub use image::{NiftiImage, parse};
pub use inflate_choice::Inflate;
pub use reader::{read, read_header, read_hu, read_hu_streaming, read_hu_with};
pub use writer::{StoredVoxel, encode, is_gzip, write};
