//! The `scene` stage: the segment stage's label map and the mesh stage's organ surfaces in; the scene
//! (scene.json, meshes in the scene frame, the SOFA scene, the variants) out, through
//! [`crate::build_scene`]. Its parameters (the manifest's `[stages.scene]`) and the materials they
//! resolve to.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use surgforge_contract::{FileError, Metrics, Patient, Stage, Upstream};
use surgforge_mesh::MeshParams;

use crate::SceneError;

/// The stage's name in manifests and the store.
pub const NAME: &str = "scene";
/// The stage's version: bump it whenever the same inputs and parameters would give other bytes.
pub const VERSION: u32 = 2;

/// The stage whose label map the scene reads (tumour and kidney components, contact).
pub const LABELS_FROM: &str = "segment";
/// The stage whose organ surfaces (`<organ>.ply`, CT world mm) the scene places.
pub const MESHES_FROM: &str = surgforge_mesh::NAME;

/// What the stage reads.
pub struct SceneInputs {
    /// The label map (the segment stage's `labels.nii.gz`).
    pub labels: PathBuf,
    /// The mesh stage's directory; `<organ>.ply` for each organ it meshed.
    pub mesh_dir: PathBuf,
    /// Organ name → label value: the manifest's `[labels]`.
    pub organs: BTreeMap<String, u8>,
}

/// The stage, for the pipeline's adapter.
pub struct SceneStage;

impl Stage for SceneStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[LABELS_FROM, MESHES_FROM];
    type Params = SceneParams;
    type Inputs = SceneInputs;
    type Error = FileError;

    fn check(params: &SceneParams) -> Result<(), String> {
        params.validate().map_err(|e| e.to_string())
    }

    fn inputs(patient: &Patient, _params: &SceneParams, upstream: &Upstream) -> Result<SceneInputs, FileError> {
        let labels = upstream.dir(LABELS_FROM).map_err(|e| FileError::new("", e))?;
        let meshes = upstream.dir(MESHES_FROM).map_err(|e| FileError::new("", e))?;
        Ok(SceneInputs {
            labels: labels.join(surgforge_ct::stage::LABELS_FILE),
            mesh_dir: meshes.to_path_buf(),
            organs: patient.organs.clone(),
        })
    }

    fn run(inputs: &SceneInputs, params: &SceneParams, out_dir: &Path) -> Result<Metrics, FileError> {
        let labels = surgforge_ct::stage::read_label_map(&inputs.labels)?;
        let mut meshes = BTreeMap::new();
        for organ in inputs.organs.keys() {
            let path = inputs.mesh_dir.join(format!("{organ}.ply"));
            if path.exists() {
                let mesh = surgforge_mesh::read_mesh(&path).map_err(|e| FileError::new(&path, e))?;
                meshes.insert(organ.clone(), mesh);
            }
        }
        crate::build_scene(&labels, &meshes, &inputs.organs, params, out_dir)
            .map_err(|e| FileError::new(&inputs.mesh_dir, e))
    }
}

/// The length unit of the scene frame and of every file the stage writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Millimetres (the CT's unit).
    Mm,
    /// Metres (SOFA's SI convention).
    M,
}

impl Units {
    /// Scene units per millimetre.
    pub fn per_mm(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::M => 1e-3,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Units::Mm => "mm",
            Units::M => "m",
        }
    }
}

/// What to do when the tumour label holds more than one connected component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MultipleTumours {
    /// The scene is built around the largest component that touches a kidney (ties: scan order);
    /// the others are listed in scene.json under `tumour.other_components` and left out of the
    /// simulation (the organ's full mesh is still written, transformed, as `<tumour organ>.*`).
    Largest,
    /// Fail with [`SceneError::MultipleTumours`].
    Error,
}

/// One organ's mechanical and visual properties; every field optional, so that a manifest can
/// override one value and keep the reference defaults for the rest.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialOverride {
    /// Young's modulus, pascals.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub youngs_modulus_pa: Option<f64>,
    /// Poisson's ratio (dimensionless).
    #[schemars(extend("exclusiveMinimum" = -1, "exclusiveMaximum" = 0.5))]
    pub poisson_ratio: Option<f64>,
    /// Density, kg/m³.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density_kg_m3: Option<f64>,
    /// Display colour, RGBA in [0, 1].
    #[schemars(schema_with = "colour_schema")]
    pub colour_rgba: Option<[f64; 4]>,
}

/// `colour_rgba` of an override: four numbers in [0, 1].
fn colour_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": "array",
        "items": {"type": "number", "minimum": 0, "maximum": 1},
        "minItems": 4,
        "maxItems": 4
    })
}

/// A resolved material, as written to scene.json and the SOFA scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct Material {
    /// Young's modulus, pascals.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub youngs_modulus_pa: f64,
    /// Poisson's ratio (dimensionless).
    #[schemars(extend("exclusiveMinimum" = -1, "exclusiveMaximum" = 0.5))]
    pub poisson_ratio: f64,
    /// Density, kg/m³.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub density_kg_m3: f64,
    /// RGBA in [0, 1].
    #[schemars(inner(range(min = 0, max = 1)))]
    pub colour_rgba: [f64; 4],
    /// Where the mechanical values come from.
    pub source: String,
}

/// The reference work's shear modulus of kidney tissue, pascals.
pub const KIDNEY_SHEAR_MODULUS_PA: f64 = 95_640.0;
/// The reference work's kidney Poisson ratio.
pub const KIDNEY_POISSON_RATIO: f64 = -0.057;

/// The default material of an organ by name. Kidney and tumour values are the reference work's
/// empirically chosen ones: kidney E = 180.32 kPa and ν = −0.057, E being derived from its shear
/// modulus G = 95.64 kPa through G = E / 2(1 + ν) (2 · 95.64 · 0.943 = 180.377 kPa; the reference
/// quotes 180.32 kPa, which we keep as published); tumour E = 5 kPa and ν = −0.8. Densities
/// (1050 kg/m³, soft tissue) and colours are ours, not the reference work's.
pub fn default_material(organ: &str) -> Material {
    let lower = organ.to_ascii_lowercase();
    let reference = "reference work (empirical)".to_string();
    if lower.contains("kidney") {
        Material {
            youngs_modulus_pa: 180_320.0,
            poisson_ratio: KIDNEY_POISSON_RATIO,
            density_kg_m3: 1050.0,
            colour_rgba: [0.62, 0.22, 0.20, 1.0],
            source: reference + ": G = 95.64 kPa, E = 2G(1 + ν)",
        }
    } else if lower.contains("tumo") {
        Material {
            youngs_modulus_pa: 5_000.0,
            poisson_ratio: -0.8,
            density_kg_m3: 1050.0,
            colour_rgba: [0.90, 0.80, 0.45, 1.0],
            source: reference,
        }
    } else {
        Material {
            youngs_modulus_pa: 10_000.0,
            poisson_ratio: 0.45,
            density_kg_m3: 1000.0,
            colour_rgba: [0.55, 0.65, 0.85, 0.6],
            source: "surgforge generic soft tissue (not from the reference work)".into(),
        }
    }
}

/// The scene stage's parameters. Every field has a default; lengths are millimetres whatever
/// `units` says (they are converted when written).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SceneParams {
    /// Organ name (key of the meshes and labels maps) of the kidney. Default "kidney".
    #[schemars(length(min = 1))]
    pub kidney_organ: String,
    /// Organ name of the tumour. Default "tumor" (KiTS spelling).
    #[schemars(length(min = 1))]
    pub tumour_organ: String,
    /// Unit of the scene frame and the written files: "mm" or "m". Default "mm".
    pub units: Units,
    /// Dilation of the tumour mask, in voxels (26-neighbourhood steps), before counting its contact
    /// with each kidney component. Default 1.
    pub contact_dilation_voxels: u32,
    /// Several tumour components: "largest" or "error". Default "largest".
    pub multiple_tumours: MultipleTumours,
    /// A tumour surface point lies in contact with the kidney when it is closer than this to the
    /// kidney surface (or inside the kidney's voxels), millimetres. Absent: half the largest voxel
    /// spacing. Default absent.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub contact_tolerance_mm: Option<f64>,
    /// Arc length between cutting-path samples, millimetres; adjusted (by less than half) so that
    /// a whole number of samples closes the loop. Default 1.0.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub path_spacing_mm: f64,
    /// Camera distance from the tumour centroid along the outward normal, millimetres. Default 150.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub camera_distance_mm: f64,
    /// Vertical field of view, degrees. Default 60.
    #[schemars(extend("exclusiveMinimum" = 1, "exclusiveMaximum" = 179))]
    pub camera_fov_y_deg: f64,
    /// Image width, pixels. Default 640.
    #[schemars(range(min = 1))]
    pub camera_width: u32,
    /// Image height, pixels. Default 480.
    #[schemars(range(min = 1))]
    pub camera_height: u32,
    /// Near clip plane, millimetres. Default 10.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub camera_z_near_mm: f64,
    /// Far clip plane, millimetres. Default 1000.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub camera_z_far_mm: f64,
    /// Gap between the tumour's bounding radius and each tool's start position, sideways in the
    /// image, millimetres. Default 10.
    #[schemars(range(min = 0))]
    pub tool_clearance_mm: f64,
    /// How far the tools start above the tumour centroid, toward the camera, millimetres. Default 20.
    #[schemars(range(min = 0))]
    pub tool_height_mm: f64,
    /// Radius of each tool tip's collision sphere, millimetres. Default 2.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub tool_tip_radius_mm: f64,
    /// Per-organ overrides of [`default_material`]. Default none.
    pub materials: BTreeMap<String, MaterialOverride>,
    /// Hexahedra of the SOFA sparse grid along each axis. Default [10, 10, 10].
    #[schemars(inner(range(min = 1)))]
    pub sofa_grid: [u32; 3],
    /// SOFA time step, seconds. Default 0.01.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub sofa_dt_s: f64,
    /// Gravity in the scene frame, m/s² (converted to the scene unit). Default [0, 0, 0]: the
    /// tumour is held by contact only.
    pub gravity_m_s2: [f64; 3],
    /// Tumour placement variants to make besides the scene itself. Default 0.
    pub variants: u32,
    /// Seed of the variants' random placement. Default 0.
    pub variant_seed: u64,
    /// Nearest a variant's tumour site may lie to the original site, millimetres. Default 8.
    #[schemars(range(min = 0))]
    pub variant_min_shift_mm: f64,
    /// Farthest a variant's tumour site may lie from the original site, millimetres. Default 35.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub variant_max_shift_mm: f64,
    /// Spin each moved tumour by a random angle about the new surface normal. Default true.
    pub variant_spin: bool,
    /// Size variants: the tumour scaled about its centre by each factor, at its own site
    /// (`size-NN`, in the order given). Default none.
    #[schemars(inner(range(min = 0.3, max = 3.0)))]
    pub size_variants: Vec<f64>,
    /// Shape variants: seeded elongated and lobulated tumours at their own site (`shape-NN`;
    /// the stretch and the lobes are drawn from `variant_seed` and NN). Default 0.
    pub shape_variants: u32,
    /// How the variants' kidney and tumour are re-meshed after the tumour is moved in the label map.
    /// Default: the mesh stage's defaults with `decimate_ratio` 0.5.
    pub variant_mesh: MeshParams,
}

impl Default for SceneParams {
    fn default() -> Self {
        SceneParams {
            kidney_organ: "kidney".into(),
            tumour_organ: "tumor".into(),
            units: Units::Mm,
            contact_dilation_voxels: 1,
            multiple_tumours: MultipleTumours::Largest,
            contact_tolerance_mm: None,
            path_spacing_mm: 1.0,
            camera_distance_mm: 150.0,
            camera_fov_y_deg: 60.0,
            camera_width: 640,
            camera_height: 480,
            camera_z_near_mm: 10.0,
            camera_z_far_mm: 1000.0,
            tool_clearance_mm: 10.0,
            tool_height_mm: 20.0,
            tool_tip_radius_mm: 2.0,
            materials: BTreeMap::new(),
            sofa_grid: [10, 10, 10],
            sofa_dt_s: 0.01,
            gravity_m_s2: [0.0; 3],
            variants: 0,
            variant_seed: 0,
            variant_min_shift_mm: 8.0,
            variant_max_shift_mm: 35.0,
            variant_spin: true,
            size_variants: Vec::new(),
            shape_variants: 0,
            variant_mesh: MeshParams { decimate_ratio: 0.5, ..MeshParams::default() },
        }
    }
}

impl SceneParams {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |name: &'static str, value: String, why: &'static str| {
            Err(SceneError::InvalidParameter { name, value, why })
        };
        let positive = |x: f64| x > 0.0 && x.is_finite();
        if self.kidney_organ.is_empty() || self.tumour_organ.is_empty() || self.kidney_organ == self.tumour_organ {
            return bad(
                "kidney_organ",
                format!("{:?} / {:?}", self.kidney_organ, self.tumour_organ),
                "kidney_organ and tumour_organ must be two different, non-empty names",
            );
        }
        for (name, v) in [
            ("path_spacing_mm", self.path_spacing_mm),
            ("camera_distance_mm", self.camera_distance_mm),
            ("camera_z_near_mm", self.camera_z_near_mm),
            ("tool_tip_radius_mm", self.tool_tip_radius_mm),
            ("sofa_dt_s", self.sofa_dt_s),
        ] {
            if !positive(v) {
                return bad(name, v.to_string(), "must be a finite number > 0");
            }
        }
        if !(self.camera_fov_y_deg > 1.0 && self.camera_fov_y_deg < 179.0) {
            return bad("camera_fov_y_deg", self.camera_fov_y_deg.to_string(), "must lie in (1, 179) degrees");
        }
        if self.camera_width == 0 || self.camera_height == 0 {
            return bad(
                "camera_width",
                format!("{}x{}", self.camera_width, self.camera_height),
                "the image needs at least one pixel each way",
            );
        }
        if self.camera_z_far_mm.partial_cmp(&self.camera_z_near_mm) != Some(std::cmp::Ordering::Greater) {
            return bad("camera_z_far_mm", self.camera_z_far_mm.to_string(), "must exceed camera_z_near_mm");
        }
        if let Some(t) = self.contact_tolerance_mm
            && !positive(t)
        {
            return bad("contact_tolerance_mm", t.to_string(), "must be a finite number > 0");
        }
        for (name, v) in [("tool_clearance_mm", self.tool_clearance_mm), ("tool_height_mm", self.tool_height_mm)] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(name, v.to_string(), "must be a finite number ≥ 0");
            }
        }
        if self.sofa_grid.contains(&0) {
            return bad("sofa_grid", format!("{:?}", self.sofa_grid), "needs at least one hexahedron per axis");
        }
        if self.gravity_m_s2.iter().any(|g| !g.is_finite()) {
            return bad("gravity_m_s2", format!("{:?}", self.gravity_m_s2), "must be finite");
        }
        if !(self.variant_min_shift_mm >= 0.0 && self.variant_max_shift_mm > self.variant_min_shift_mm) {
            return bad(
                "variant_max_shift_mm",
                format!("{} (min {})", self.variant_max_shift_mm, self.variant_min_shift_mm),
                "needs 0 ≤ variant_min_shift_mm < variant_max_shift_mm",
            );
        }
        for (organ, m) in &self.materials {
            if let Some(e) = m.youngs_modulus_pa
                && !positive(e)
            {
                return bad("materials.youngs_modulus_pa", format!("{organ}: {e}"), "must be a finite number > 0");
            }
            if let Some(nu) = m.poisson_ratio
                && !(nu > -1.0 && nu < 0.5)
            {
                return bad("materials.poisson_ratio", format!("{organ}: {nu}"), "must lie in (−1, 0.5)");
            }
            if let Some(d) = m.density_kg_m3
                && !positive(d)
            {
                return bad("materials.density_kg_m3", format!("{organ}: {d}"), "must be a finite number > 0");
            }
            if let Some(c) = m.colour_rgba
                && c.iter().any(|x| !(0.0..=1.0).contains(x))
            {
                return bad("materials.colour_rgba", format!("{organ}: {c:?}"), "every component must lie in [0, 1]");
            }
        }
        if let Some(f) = self.size_variants.iter().find(|f| !(f.is_finite() && (0.3..=3.0).contains(*f))) {
            return bad("size_variants", f.to_string(), "each scale must lie in [0.3, 3]");
        }
        self.variant_mesh.validate().map_err(|e| SceneError::InvalidParameter {
            name: "variant_mesh",
            value: e.to_string(),
            why: "is not a valid mesh-stage parameter set",
        })
    }

    /// The material of `organ`: [`default_material`] with this organ's overrides applied.
    pub fn material(&self, organ: &str) -> Material {
        let mut m = default_material(organ);
        if let Some(o) = self.materials.get(organ) {
            let overridden = o.youngs_modulus_pa.is_some() || o.poisson_ratio.is_some();
            m.youngs_modulus_pa = o.youngs_modulus_pa.unwrap_or(m.youngs_modulus_pa);
            m.poisson_ratio = o.poisson_ratio.unwrap_or(m.poisson_ratio);
            m.density_kg_m3 = o.density_kg_m3.unwrap_or(m.density_kg_m3);
            m.colour_rgba = o.colour_rgba.unwrap_or(m.colour_rgba);
            if overridden {
                m.source = "manifest override".into();
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_defaults_and_shear_modulus() {
        let p = SceneParams::default();
        let k = p.material("kidney");
        assert_eq!((k.youngs_modulus_pa, k.poisson_ratio), (180_320.0, -0.057));
        // G = E / 2(1 + ν) gives back the published shear modulus within the reference's rounding.
        let g = k.youngs_modulus_pa / (2.0 * (1.0 + k.poisson_ratio));
        assert!((g - KIDNEY_SHEAR_MODULUS_PA).abs() / KIDNEY_SHEAR_MODULUS_PA < 1e-3, "{g}");
        let t = p.material("tumor");
        assert_eq!((t.youngs_modulus_pa, t.poisson_ratio), (5_000.0, -0.8));
        p.validate().unwrap();
    }

    #[test]
    fn overrides_keep_the_other_defaults_and_unknown_keys_fail() {
        let p: SceneParams =
            serde_json::from_str(r#"{"materials": {"kidney": {"youngs_modulus_pa": 200000}}, "units": "m"}"#).unwrap();
        let k = p.material("kidney");
        assert_eq!((k.youngs_modulus_pa, k.poisson_ratio), (200_000.0, -0.057));
        assert_eq!(p.units, Units::M);
        assert!(serde_json::from_str::<SceneParams>(r#"{"camera_fov": 3}"#).is_err());
        assert!(serde_json::from_str::<SceneParams>(r#"{"materials": {"kidney": {"E": 3}}}"#).is_err());
        let bad = SceneParams { path_spacing_mm: 0.0, ..SceneParams::default() };
        assert!(matches!(bad.validate(), Err(SceneError::InvalidParameter { name: "path_spacing_mm", .. })));
    }
}
