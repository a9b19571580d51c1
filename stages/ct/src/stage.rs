//! The `ct` stage: a patient's CT (and provided labels) → canonical `ct.nii.gz` (+ `labels.nii.gz`).

use crate::nifti;
use crate::orient::{axcodes, reorient_owned, reorientation_to_ras};
use crate::resample::{Interpolation, resample};
use crate::volume::{Affine, Volume};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use surgforge_contract::{Metrics, Patient, Stage, Upstream};

/// Bump whenever the same inputs and parameters would give different output bytes.
pub const VERSION: u32 = 1;

/// The stage's name in manifests and the store.
pub const NAME: &str = "ct";

/// `[stages.ct]` in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CtParams {
    /// Resample the canonical volume to this voxel size (mm along R, A, S); absent keeps the scan's.
    /// Trilinear for the CT, nearest for labels.
    #[schemars(schema_with = "spacing_schema")]
    pub spacing: Option<[f64; 3]>,
    /// Clip Hounsfield units to `[low, high]`; absent keeps the full range.
    pub hu_clip: Option<[i16; 2]>,
    /// How far (mm) a label map's affine may differ from its CT's and still count as the same grid.
    #[schemars(range(min = 0))]
    pub grid_tolerance_mm: f64,
}

/// `spacing`: three voxel sizes, each > 0 (the stage rejects others).
fn spacing_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": "array",
        "items": {"type": "number", "exclusiveMinimum": 0},
        "minItems": 3,
        "maxItems": 3
    })
}

impl Default for CtParams {
    fn default() -> Self {
        CtParams { spacing: None, hu_clip: None, grid_tolerance_mm: 1e-3 }
    }
}

/// What the stage reads.
pub struct CtInputs {
    pub ct: PathBuf,
    pub labels: Option<PathBuf>,
    /// Organ name → label value, from the manifest's `[labels]`.
    pub label_names: BTreeMap<String, u8>,
}

/// The stage, for the pipeline's adapter: the patient's CT (and provided labels) in, canonical RAS+
/// volumes out.
pub struct CtStage;

impl Stage for CtStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[];
    type Params = CtParams;
    type Inputs = CtInputs;
    type Error = CtError;

    fn input_files(patient: &Patient, _params: &CtParams) -> Vec<(String, PathBuf)> {
        let mut v = vec![("ct".to_string(), patient.ct.to_path_buf())];
        if let Some(l) = patient.labels {
            v.push(("labels".to_string(), l.to_path_buf()));
        }
        v
    }

    fn inputs(patient: &Patient, _params: &CtParams, _upstream: &Upstream) -> Result<CtInputs, CtError> {
        Ok(CtInputs {
            ct: patient.ct.to_path_buf(),
            labels: patient.labels.map(Path::to_path_buf),
            label_names: patient.organs.clone(),
        })
    }

    fn run(inputs: &CtInputs, params: &CtParams, out_dir: &Path) -> Result<Metrics, CtError> {
        run(inputs, params, out_dir)
    }
}

/// A failure of the stage, naming the file and what is wrong with it.
pub type CtError = surgforge_contract::FileError;

/// Output file names inside the stage directory.
pub const CT_FILE: &str = "ct.nii.gz";
pub const LABELS_FILE: &str = "labels.nii.gz";

fn err(file: &Path) -> impl Fn(String) -> CtError + '_ {
    move |problem| CtError { file: file.to_path_buf(), problem }
}

fn fmt_affine(a: &Affine) -> String {
    let rows: Vec<String> = a[..3]
        .iter()
        .map(|r| format!("[{}]", r.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(", ")))
        .collect();
    format!("[{}]", rows.join(", "))
}

/// Reads a label map a stage wrote (u8 labels on the CT's grid).
pub fn read_label_map(path: &Path) -> Result<crate::LabelMap, CtError> {
    nifti::read(path).map_err(|e| CtError { file: e.path, problem: e.problem })?.into_labels().map_err(err(path))
}

/// Reads a patient's CT as HU: a NIfTI file, or a folder of DICOM slices.
pub fn read_ct(path: &Path) -> Result<Volume<i16>, CtError> {
    read_ct_noting(path).map(|(volume, _)| volume)
}

/// [`read_ct`], and what the reader had to assume (old DICOM files: see [`crate::dicom`]).
pub fn read_ct_noting(path: &Path) -> Result<(Volume<i16>, Vec<String>), CtError> {
    if path.is_dir() {
        // A DICOM series: already HU on a RAS+ world affine (LPS converted by the reader).
        let series = crate::dicom::read_series(path).map_err(|e| CtError { file: e.path, problem: e.problem })?;
        Ok((series.volume, series.report.assumptions))
    } else {
        // Straight to HU: peak memory stays near the decoded volume's size.
        Ok((nifti::read_hu(path).map_err(|e| CtError { file: e.path, problem: e.problem })?, Vec::new()))
    }
}

/// Reads, reorients to RAS+, optionally resamples and clips, and writes the canonical volumes into
/// `out_dir`. Returns the record's metrics.
pub fn run(inputs: &CtInputs, params: &CtParams, out_dir: &Path) -> Result<serde_json::Value, CtError> {
    let nifti_err = |e: nifti::NiftiError| CtError { file: e.path, problem: e.problem };
    let (source, assumptions) = read_ct_noting(&inputs.ct)?;
    let labels = match inputs.labels.as_deref() {
        Some(path) => {
            let lab = nifti::read(path).map_err(nifti_err)?.into_labels().map_err(err(path))?;
            if !lab.same_grid(&source, params.grid_tolerance_mm) {
                return Err(CtError {
                    file: path.to_path_buf(),
                    problem: format!(
                        "label map grid does not match its CT: labels shape {:?} affine {}, CT ({}) shape {:?} affine {}",
                        lab.dims,
                        fmt_affine(&lab.affine),
                        inputs.ct.display(),
                        source.dims,
                        fmt_affine(&source.affine)
                    ),
                });
            }
            Some(lab)
        }
        None => None,
    };
    let r = reorientation_to_ras(&source.affine);
    let (source_dims, source_affine) = (source.dims, source.affine);
    // Taken, not copied: a RAS+ source is the canonical volume as it is.
    let mut ct = reorient_owned(source, r);
    let mut labels = labels.map(|l| reorient_owned(l, r));
    if let Some(spacing) = params.spacing {
        if spacing.iter().any(|&s| !(s.is_finite() && s > 0.0)) {
            return Err(CtError {
                file: inputs.ct.to_path_buf(),
                problem: format!("spacing {spacing:?} must be positive"),
            });
        }
        ct = resample(&ct, spacing, Interpolation::Trilinear);
        labels = labels.map(|l| resample(&l, spacing, Interpolation::Nearest));
    }
    if let Some([lo, hi]) = params.hu_clip {
        for v in &mut ct.data {
            *v = (*v).clamp(lo, hi);
        }
    }
    let write_err = |e: nifti::NiftiError| CtError { file: e.path, problem: e.problem };
    nifti::write(&out_dir.join(CT_FILE), &ct).map_err(write_err)?;
    let mut label_metrics = BTreeMap::new();
    if let Some(lab) = &labels {
        nifti::write(&out_dir.join(LABELS_FILE), lab).map_err(write_err)?;
        label_metrics = label_stats(lab, &inputs.label_names);
    }
    let (lo, hi) = ct.data.iter().fold((i16::MAX, i16::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let mut metrics = serde_json::json!({
        "source_shape": source_dims,
        "source_orientation": axcodes(&source_affine),
        "source_affine": source_affine,
        "reorientation": r,
        "shape": ct.dims,
        "spacing_mm": ct.spacing(),
        "affine": ct.affine,
        "orientation": axcodes(&ct.affine),
        "resampled": params.spacing.is_some(),
        "hu_range": [lo, hi],
        "labels": label_metrics,
    });
    // Only where something was assumed, so records of complete files keep their bytes.
    if !assumptions.is_empty() {
        metrics["source_assumptions"] = serde_json::json!(assumptions);
    }
    Ok(metrics)
}

/// Per label value: its organ name (if the manifest names it), voxel count and volume in mL.
pub fn label_stats(labels: &Volume<u8>, names: &BTreeMap<String, u8>) -> BTreeMap<String, serde_json::Value> {
    let mut counts = [0u64; 256];
    for &v in &labels.data {
        counts[v as usize] += 1;
    }
    let voxel_ml = labels.voxel_volume_mm3() / 1000.0;
    let mut out = BTreeMap::new();
    for (value, &count) in counts.iter().enumerate().skip(1) {
        let name = names.iter().find(|(_, v)| **v as usize == value).map(|(n, _)| n.clone());
        if count == 0 && name.is_none() {
            continue;
        }
        out.insert(
            value.to_string(),
            serde_json::json!({ "name": name, "voxels": count, "volume_ml": count as f64 * voxel_ml }),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::phantom::{PhantomParams, make_phantom};

    fn names() -> BTreeMap<String, u8> {
        [("kidney".to_string(), 1u8), ("tumor".to_string(), 2), ("cyst".to_string(), 3)].into_iter().collect()
    }

    fn write_phantom(dir: &Path) -> (PathBuf, PathBuf, crate::phantom::Phantom) {
        let ph = make_phantom(&PhantomParams { shape: [40, 32, 16], spacing: [9.0, 9.0, 12.0], ..Default::default() });
        let (c, l) = (dir.join("imaging.nii.gz"), dir.join("segmentation.nii.gz"));
        nifti::write(&c, &ph.ct).unwrap();
        nifti::write(&l, &ph.labels).unwrap();
        (c, l, ph)
    }

    #[test]
    fn canonical_output_is_ras_and_keeps_label_volumes() {
        let dir = tempfile::tempdir().unwrap();
        let (c, l, ph) = write_phantom(dir.path());
        let out = dir.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let names = names();
        let m = run(
            &CtInputs { ct: c.clone(), labels: Some(l.clone()), label_names: names.clone() },
            &CtParams::default(),
            &out,
        )
        .unwrap();
        assert_eq!(m["source_orientation"], "LPS");
        assert_eq!(m["orientation"], "RAS");
        let back = nifti::read(&out.join(LABELS_FILE)).unwrap().to_labels().unwrap();
        let kidney = ph.labels.data.iter().filter(|&&v| v == 1).count() as u64;
        assert_eq!(m["labels"]["1"]["voxels"], kidney);
        assert_eq!(back.data.iter().filter(|&&v| v == 1).count() as u64, kidney);
        assert_eq!(m["labels"]["1"]["name"], "kidney");
    }

    #[test]
    fn mismatched_label_grid_names_both_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let (c, _, _) = write_phantom(dir.path());
        let other = dir.path().join("other.nii.gz");
        nifti::write(&other, &Volume::filled([3, 3, 3], crate::volume::IDENTITY, 0u8)).unwrap();
        let names = names();
        let e = run(
            &CtInputs { ct: c.clone(), labels: Some(other.clone()), label_names: names.clone() },
            &CtParams::default(),
            dir.path(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("other.nii.gz") && e.contains("[3, 3, 3]") && e.contains("[40, 32, 16]"), "{e}");
    }

    #[test]
    fn resampling_and_clipping_apply() {
        let dir = tempfile::tempdir().unwrap();
        let (c, l, _) = write_phantom(dir.path());
        let out = dir.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let names = names();
        let params = CtParams { spacing: Some([18.0, 18.0, 12.0]), hu_clip: Some([-200, 300]), ..Default::default() };
        let m = run(&CtInputs { ct: c.clone(), labels: Some(l.clone()), label_names: names.clone() }, &params, &out)
            .unwrap();
        assert_eq!(m["shape"], serde_json::json!([20, 16, 16]));
        assert_eq!(m["hu_range"], serde_json::json!([-200, 300]));
    }

    /// An implicit VR little endian data set with no preamble and no file meta group, and without
    /// ImagePositionPatient or ImageOrientationPatient: how old scanners wrote a single CT slice.
    fn bare_slice(columns: u16, rows: u16) -> Vec<u8> {
        let mut out = Vec::new();
        let mut element = |group: u16, elem: u16, value: &[u8]| {
            let mut v = value.to_vec();
            if v.len() % 2 == 1 {
                v.push(b' ');
            }
            out.extend_from_slice(&group.to_le_bytes());
            out.extend_from_slice(&elem.to_le_bytes());
            out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            out.extend_from_slice(&v);
        };
        element(0x0008, 0x0016, b"1.2.840.10008.5.1.4.1.1.2\0");
        element(0x0008, 0x0060, b"CT");
        element(0x0018, 0x0050, b"2.5");
        element(0x0020, 0x000E, b"1.2.3.4\0");
        element(0x0028, 0x0002, &1u16.to_le_bytes());
        element(0x0028, 0x0004, b"MONOCHROME2");
        element(0x0028, 0x0010, &rows.to_le_bytes());
        element(0x0028, 0x0011, &columns.to_le_bytes());
        element(0x0028, 0x0030, b"0.8\\0.7");
        element(0x0028, 0x0100, &16u16.to_le_bytes());
        element(0x0028, 0x0101, &16u16.to_le_bytes());
        element(0x0028, 0x0102, &15u16.to_le_bytes());
        element(0x0028, 0x0103, &1u16.to_le_bytes());
        element(0x0028, 0x1052, b"-1024");
        element(0x0028, 0x1053, b"1");
        let pixels: Vec<u8> = (0..columns as i16 * rows as i16).flat_map(|v| (v * 10).to_le_bytes()).collect();
        element(0x7FE0, 0x0010, &pixels);
        out
    }

    #[test]
    fn an_old_bare_slice_is_read_and_the_record_says_what_was_assumed() {
        let dir = tempfile::tempdir().unwrap();
        let series = dir.path().join("dicom");
        std::fs::create_dir(&series).unwrap();
        std::fs::write(series.join("IM0"), bare_slice(8, 6)).unwrap();
        let out = dir.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let m = run(&CtInputs { ct: series, labels: None, label_names: names() }, &CtParams::default(), &out).unwrap();
        assert_eq!(m["source_shape"], serde_json::json!([8, 6, 1]));
        assert_eq!(m["hu_range"], serde_json::json!([-1024, -1024 + 470]));
        let said: Vec<String> = serde_json::from_value(m["source_assumptions"].clone()).unwrap();
        assert_eq!(said.len(), 4, "{said:?}");
        assert!(said[0].contains("no preamble and no file meta group: read as implicit VR little endian"), "{said:?}");
        assert!(said[1].contains("no ImagePositionPatient"), "{said:?}");
        // The slice's centre at the origin: voxel (0, 0) at (-3.5 × 0.7, -2.5 × 0.8) mm in LPS.
        let affine: Affine = serde_json::from_value(m["source_affine"].clone()).unwrap();
        assert!((affine[0][3] - 2.45).abs() < 1e-9 && (affine[1][3] - 2.0).abs() < 1e-9, "{affine:?}");
        // Complete modern files keep their records' bytes: no such key.
        let (c, _, _) = write_phantom(dir.path());
        let m = run(&CtInputs { ct: c, labels: None, label_names: names() }, &CtParams::default(), &out).unwrap();
        assert!(m.get("source_assumptions").is_none());
    }
}
