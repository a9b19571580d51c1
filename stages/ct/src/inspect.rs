//! `pipeline inspect` for CTs: what a NIfTI file or a DICOM series folder holds, as JSON-ready reports.
//!
//! A NIfTI report gives the header as stored and what nibabel would say about it (`img.shape`,
//! `img.affine`, `header.get_slope_inter()`), with statistics of the finite scaled voxel values: the
//! numbers a user would check the file against in Python.

use crate::nifti::{self, Extension, NiftiError, NiftiHeader};
use crate::volume::Affine;
use serde::Serialize;
use std::path::Path;

pub use crate::dicom::{DicomError, DicomReport, inspect_dicom};
pub use crate::value_stats::ValueStats;

/// What a NIfTI file holds.
#[derive(Debug, Clone, Serialize)]
pub struct NiftiReport {
    pub file: String,
    /// "nifti1" or "nifti2".
    pub format: String,
    /// Every header field as stored (NIfTI-1's narrower fields widened exactly).
    pub header: NiftiHeader,
    pub extensions: Vec<Extension>,
    /// nibabel's `img.shape`: `dim[1..=dim[0]]`.
    pub shape: Vec<usize>,
    /// numpy's name of the stored type (`img.get_data_dtype()`).
    pub datatype: String,
    /// nibabel's `img.affine` (voxel → RAS+ mm), rows.
    pub affine: Affine,
    /// nibabel's `aff2axcodes(img.affine)`, e.g. "LPS".
    pub axcodes: String,
    /// The codes nibabel acts on (invalid stored codes count as 0).
    pub sform_code: i32,
    pub qform_code: i32,
    /// nibabel's `header.get_slope_inter()`: `None` (null) when the slope is 0 or not finite.
    pub scl_slope: Option<f64>,
    pub scl_inter: Option<f64>,
    pub values: ValueStats,
}

/// Reads `path` whole and describes it. Fails with the same one-line errors as [`nifti::read`].
pub fn inspect_nifti(path: &Path) -> Result<NiftiReport, NiftiError> {
    let image = nifti::read(path)?;
    let h = &image.header;
    let (sform_code, qform_code) = h.effective_codes();
    let slope_inter = h.slope_inter();
    let affine = h.affine();
    Ok(NiftiReport {
        file: path.display().to_string(),
        format: format!("nifti{}", h.version),
        shape: h.shape(),
        datatype: h.datatype.numpy_name().to_string(),
        axcodes: crate::orient::axcodes(&affine),
        affine,
        sform_code,
        qform_code,
        scl_slope: slope_inter.map(|s| s.0),
        scl_inter: slope_inter.map(|s| s.1),
        values: image.value_stats(),
        extensions: image.extensions.clone(),
        header: image.header.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::{IDENTITY, Volume};

    #[test]
    fn report_matches_the_volume() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.nii.gz");
        let mut v = Volume::filled([3, 2, 2], IDENTITY, 5i16);
        v.data[0] = -7;
        nifti::write(&p, &v).unwrap();
        let r = inspect_nifti(&p).unwrap();
        assert_eq!(r.shape, vec![3, 2, 2]);
        assert_eq!(r.datatype, "int16");
        assert_eq!(r.axcodes, "RAS");
        assert_eq!((r.values.min, r.values.max, r.values.sum), (Some(-7.0), Some(5.0), 48.0));
        assert_eq!(r.scl_slope, Some(1.0));
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["header"]["dim"][0], 3);
        assert_eq!(json["affine"][0][0], 1.0);
    }
}
