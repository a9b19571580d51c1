//! The `mesh` stage: the segment stage's label map in, one closed surface per organ of the manifest's
//! `[labels]` out (`<organ>.<ext>` for every format of `formats`), with each organ's QA record in the
//! metrics. Organs absent from the label map (or only specks) are noted under `skipped`; it is an
//! error only when no organ at all gives a mesh.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use surgforge_contract::{FileError, Metrics, Patient, Stage, Upstream};
use surgforge_ct::LabelMap;

use crate::{MeshError, MeshFormat, mesh_organ, write_mesh};

/// The stage whose label map this one meshes.
pub const LABELS_FROM: &str = "segment";

/// The stage's version: bump it whenever the same inputs and parameters would give other bytes.
pub const VERSION: u32 = 3; // 2: decimation rework (tie-breaking, placement rule, lazy re-costing); 3: decimation in Z-curve order (ties differ)

/// The stage's name in manifests and the store.
pub const NAME: &str = "mesh";

/// How the surface is smoothed after extraction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SmoothingMethod {
    None,
    /// Taubin λ|μ: `taubin_lambda`, `taubin_mu`, `smoothing_iterations` pairs of steps.
    Taubin,
    /// VTK's vtkWindowedSincPolyDataFilter: `smoothing_iterations`, `pass_band`,
    /// `normalize_coordinates`.
    WindowedSinc,
}

/// The mesh stage's parameters (the manifest's `[stages.mesh]`). Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MeshParams {
    /// σ of the Gaussian applied to the 0/1 mask before extraction at level 0.5, millimetres,
    /// converted to voxels per axis with the spacing (3D Slicer's "joint smoothing" style).
    /// 0 extracts the binary mask directly. Default 0.
    #[schemars(range(min = 0))]
    pub gaussian_sigma_mm: f64,
    /// 6-connected mask components smaller than this are dropped before extraction, millilitres.
    /// Default 0.1 mL (drops specks; a 0.8 × 0.8 × 2.5 mm voxel is 0.0016 mL).
    #[schemars(range(min = 0))]
    pub min_component_ml: f64,
    /// Keep only the N largest components (by voxel count) that pass `min_component_ml`; 0 keeps
    /// all. Default 0.
    pub keep_largest: usize,
    /// Smoothing method: "none", "taubin" or "windowed_sinc". Default "windowed_sinc".
    pub smoothing: SmoothingMethod,
    /// Smoothing iterations: the windowed-sinc polynomial degree, or Taubin λ|μ step pairs.
    /// Default 20.
    pub smoothing_iterations: u32,
    /// Windowed-sinc pass band (VTK's PassBand, in (0, 2]); smaller is smoother. 3D Slicer's
    /// default is 0.01 (smoothing factor 0.5). Default 0.1.
    #[schemars(range(max = 2), extend("exclusiveMinimum" = 0))]
    pub pass_band: f64,
    /// Windowed sinc: centre and scale the vertices to the unit box while filtering (VTK's
    /// NormalizeCoordinates). Default true.
    pub normalize_coordinates: bool,
    /// Taubin shrinking factor λ (> 0). Default 0.5.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub taubin_lambda: f64,
    /// Taubin inflating factor μ (< −λ). Default −0.53.
    #[schemars(extend("exclusiveMinimum" = -1, "exclusiveMaximum" = 0))]
    pub taubin_mu: f64,
    /// Fraction of triangles to keep, in (0, 1]; 1 turns decimation off. Default 0.1.
    #[schemars(range(max = 1), extend("exclusiveMinimum" = 0))]
    pub decimate_ratio: f64,
    /// Upper bound on the quadric error of any collapse, millimetres (the root of the summed
    /// squared distances to the original planes); decimation stops at whichever of ratio and
    /// bound comes first. Absent: no bound. Default absent.
    #[schemars(range(min = 0))]
    pub decimate_max_error_mm: Option<f64>,
    /// Files to write, by format: "ply", "obj", "stl", "glb". Default ["ply"].
    pub formats: Vec<MeshFormat>,
}

impl Default for MeshParams {
    fn default() -> Self {
        MeshParams {
            gaussian_sigma_mm: 0.0,
            min_component_ml: 0.1,
            keep_largest: 0,
            smoothing: SmoothingMethod::WindowedSinc,
            smoothing_iterations: 20,
            pass_band: 0.1,
            normalize_coordinates: true,
            taubin_lambda: 0.5,
            taubin_mu: -0.53,
            decimate_ratio: 0.1,
            decimate_max_error_mm: None,
            formats: vec![MeshFormat::Ply],
        }
    }
}

impl MeshParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), MeshError> {
        let bad = |name: &'static str, value: String, why: &'static str| {
            Err(MeshError::InvalidParameter { name, value, why })
        };
        if !(self.gaussian_sigma_mm >= 0.0 && self.gaussian_sigma_mm.is_finite()) {
            return bad("gaussian_sigma_mm", self.gaussian_sigma_mm.to_string(), "must be a finite number ≥ 0");
        }
        if !(self.min_component_ml >= 0.0 && self.min_component_ml.is_finite()) {
            return bad("min_component_ml", self.min_component_ml.to_string(), "must be a finite number ≥ 0");
        }
        if self.smoothing == SmoothingMethod::WindowedSinc && !(self.pass_band > 0.0 && self.pass_band <= 2.0) {
            return bad("pass_band", self.pass_band.to_string(), "must lie in (0, 2]");
        }
        if self.smoothing == SmoothingMethod::Taubin
            && !(self.taubin_lambda > 0.0 && self.taubin_mu < -self.taubin_lambda && self.taubin_mu > -1.0)
        {
            return bad(
                "taubin_mu",
                format!("{} (λ = {})", self.taubin_mu, self.taubin_lambda),
                "needs λ > 0 and −1 < μ < −λ",
            );
        }
        if !(self.decimate_ratio > 0.0 && self.decimate_ratio <= 1.0) {
            return bad("decimate_ratio", self.decimate_ratio.to_string(), "must lie in (0, 1]");
        }
        if let Some(e) = self.decimate_max_error_mm
            && !(e >= 0.0 && e.is_finite())
        {
            return bad("decimate_max_error_mm", e.to_string(), "must be a finite number ≥ 0");
        }
        Ok(())
    }
}

/// What the stage reads.
pub struct MeshInputs {
    /// The label map to mesh (the segment stage's `labels.nii.gz`).
    pub labels: PathBuf,
    /// Organ name → label value: the manifest's `[labels]`.
    pub organs: BTreeMap<String, u8>,
}

/// The stage, for the pipeline's adapter.
pub struct MeshStage;

impl Stage for MeshStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[LABELS_FROM];
    type Params = MeshParams;
    type Inputs = MeshInputs;
    type Error = FileError;

    fn check(params: &MeshParams) -> Result<(), String> {
        params.validate().map_err(|e| e.to_string())
    }

    fn inputs(patient: &Patient, _params: &MeshParams, upstream: &Upstream) -> Result<MeshInputs, FileError> {
        let dir = upstream.dir(LABELS_FROM).map_err(|e| FileError::new("", e))?;
        Ok(MeshInputs { labels: dir.join(surgforge_ct::stage::LABELS_FILE), organs: patient.organs.clone() })
    }

    fn run(inputs: &MeshInputs, params: &MeshParams, out_dir: &Path) -> Result<Metrics, FileError> {
        let labels = surgforge_ct::stage::read_label_map(&inputs.labels)?;
        mesh_labels(&labels, &inputs.organs, params, out_dir).map_err(|e| FileError::new(&inputs.labels, e))
    }
}

/// Meshes every organ of `organs` found in `labels` into `out_dir/<organ>.<ext>`; organs absent from
/// the label map (or only specks) are noted in the metrics, and it is an error only when no organ at
/// all gives a mesh.
pub fn mesh_labels(
    labels: &LabelMap,
    organs: &BTreeMap<String, u8>,
    params: &MeshParams,
    out_dir: &Path,
) -> Result<Metrics, String> {
    let mut meshes = serde_json::Map::new();
    let mut skipped = serde_json::Map::new();
    for (organ, &value) in organs {
        match mesh_organ(labels, value, params) {
            Ok(m) => {
                let mut files = Vec::new();
                for &format in &params.formats {
                    let name = format!("{organ}.{}", format.extension());
                    write_mesh(&out_dir.join(&name), &m.mesh, format).map_err(|e| e.to_string())?;
                    files.push(name);
                }
                let mut report = serde_json::to_value(&m.report).map_err(|e| e.to_string())?;
                report["files"] = serde_json::json!(files);
                meshes.insert(organ.clone(), report);
            }
            Err(
                e @ (MeshError::LabelAbsent { .. } | MeshError::OnlySpecks { .. } | MeshError::SmoothedAway { .. }),
            ) => {
                skipped.insert(organ.clone(), serde_json::json!(e.to_string()));
            }
            Err(e) => return Err(format!("{organ} (label {value}): {e}")),
        }
    }
    if meshes.is_empty() {
        let why: Vec<String> = skipped.iter().map(|(o, e)| format!("{o}: {}", e.as_str().unwrap_or(""))).collect();
        return Err(format!("no organ gave a mesh ({})", why.join("; ")));
    }
    Ok(serde_json::json!({ "meshes": meshes, "skipped": skipped }))
}
