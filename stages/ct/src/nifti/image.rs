//! [`NiftiImage`]: an image held in memory as stored, split from single-file bytes by [`parse`], and its
//! conversions to the canonical volumes (i16 HU, u8 labels).

use super::convert::{push_hu, raw_value};
use super::header::{self, Extension, NiftiHeader};
use super::typed;
use crate::value_stats::ValueStats;
use crate::volume::{Affine, Volume};

/// A NIfTI image held in memory: its header, its extensions and its voxel bytes as stored.
#[derive(Debug, Clone)]
pub struct NiftiImage {
    pub header: NiftiHeader,
    pub extensions: Vec<Extension>,
    /// The stored voxel bytes, exactly `voxel_count × datatype size` of them.
    pub data: Vec<u8>,
}

/// Splits a single-file image (NIfTI-1 or -2) held in memory into header, extensions and data.
pub fn parse(bytes: &[u8]) -> Result<NiftiImage, String> {
    let header = NiftiHeader::parse(bytes).map_err(|e| e.to_string())?;
    if !header.is_single_file() {
        return Err(format!("magic {:?}: the data is in a separate .img file", header.magic));
    }
    let offset = header.data_offset();
    let need = header.data_len();
    if offset > bytes.len() as u64 {
        return Err(format!("vox_offset {} is past the end of the {}-byte file", header.vox_offset, bytes.len()));
    }
    let offset = offset as usize;
    let have = bytes.len() - offset;
    if have < need {
        return Err(format!(
            "data is short: {} voxels of {} need {need} bytes after vox_offset {offset}, the file has {have}",
            header.voxel_count(),
            header.datatype.numpy_name()
        ));
    }
    let extensions = header::parse_extensions(&bytes[header.sizeof_hdr as usize..offset], header.big_endian);
    Ok(NiftiImage { data: bytes[offset..offset + need].to_vec(), extensions, header })
}

/// The 3D shape; a 4D image with a single time point counts as 3D, anything more is an error.
pub(super) fn dims3_of(h: &NiftiHeader) -> Result<[usize; 3], String> {
    let extra: usize = (4..=h.dim[0] as usize).map(|n| h.dim[n] as usize).product();
    if extra != 1 {
        return Err(format!(
            "a {}D image with {extra} volumes along dims 4..{}: a CT must be a single 3D volume",
            h.dim[0], h.dim[0]
        ));
    }
    Ok(h.spatial_dims())
}

impl NiftiImage {
    /// The 3D shape; a 4D image with a single time point counts as 3D, anything more is an error.
    pub fn dims3(&self) -> Result<[usize; 3], String> {
        dims3_of(&self.header)
    }

    pub fn affine(&self) -> Affine {
        self.header.affine()
    }

    /// Every voxel's scaled value (slope and intercept applied), in storage order.
    pub fn scaled_values(&self) -> impl Iterator<Item = f64> + '_ {
        let dt = self.header.datatype;
        let big = self.header.big_endian;
        let (slope, inter) = self.header.scaling().unwrap_or((1.0, 0.0));
        self.data.chunks_exact(dt.size()).map(move |c| raw_value(dt, big, c) * slope + inter)
    }

    /// Statistics of every voxel's scaled value, as [`ValueStats::of`] over [`Self::scaled_values`]
    /// defines them, computed per stored type in parallel (see `typed.rs` for how sums are formed).
    pub fn value_stats(&self) -> ValueStats {
        let h = &self.header;
        typed::value_stats(h.datatype, h.big_endian, h.scaling(), &self.data)
    }

    /// The volume as i16 Hounsfield units: scaled values rounded to the nearest integer and clamped to
    /// the i16 range. NaNs become -1024 (air).
    pub fn to_hu(&self) -> Result<Volume<i16>, String> {
        let dims = self.dims3()?;
        let h = &self.header;
        let mut data = Vec::with_capacity(h.voxel_count());
        push_hu(h.datatype, h.big_endian, h.scaling(), &self.data, &mut data);
        Ok(Volume { dims, affine: self.affine(), data })
    }

    /// The volume as u8 labels. Values must be whole numbers in 0..=255. Copies the data: prefer
    /// [`Self::into_labels`].
    pub fn to_labels(&self) -> Result<Volume<u8>, String> {
        self.clone().into_labels()
    }

    /// The volume as u8 labels, taking the image: u8 data stored without scaling becomes the labels as
    /// it is; other integers are checked and narrowed in parallel; floats and scaled values must be
    /// whole numbers in 0..=255 after scaling.
    pub fn into_labels(self) -> Result<Volume<u8>, String> {
        let dims = self.dims3()?;
        let affine = self.affine();
        let h = &self.header;
        let (dt, big, scaling) = (h.datatype, h.big_endian, h.scaling());
        let bad = |n: usize, v: f64| format!("voxel {n} holds {v}: a label map needs whole values in 0..=255");
        if typed::typed_labels_apply(dt, scaling) {
            return match typed::labels(dt, big, self.data) {
                Ok(data) => Ok(Volume { dims, affine, data }),
                Err((n, v)) => Err(bad(n, v as f64)),
            };
        }
        let mut data = Vec::with_capacity(self.header.voxel_count());
        for (n, v) in self.scaled_values().enumerate() {
            let r = v.round();
            if !(0.0..=255.0).contains(&r) || (v - r).abs() > 1e-3 {
                return Err(bad(n, v));
            }
            data.push(r as u8);
        }
        Ok(Volume { dims, affine, data })
    }
}
