//! scene.json, the scene stage's description of an environment: one typed struct, [`SceneJson`],
//! through which the scene stage writes it and every other crate (the expert, the dataset stage, the
//! environment) reads it, never by walking JSON. schemas/scene.schema.json is generated from it.
//!
//! Lengths are in `units` (`mm` or `m`); positions are in the scene frame (origin at the chosen
//! kidney's solid centroid, axes parallel to RAS). The bytes are those of `serde_json`'s sorted map
//! pretty-printed, plus a newline: same scene, same bytes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::stage::Material;

/// The file's name inside a scene directory.
pub const SCENE_FILE: &str = "scene.json";

/// scene.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(
    deny_unknown_fields,
    title = "surgforge scene",
    description = "scene.json, written by the scene stage (stages/scene). Positions are in the scene frame (origin at the chosen kidney's mesh solid centroid, axes parallel to RAS) in `units`; quaternions are (x, y, z, w), unit length.",
    extend("$id" = "https://surgforge.invalid/schemas/scene.schema.json")
)]
pub struct SceneJson {
    /// The version of this structure.
    #[schemars(extend("const" = crate::SCHEMA_VERSION))]
    pub schema_version: u32,
    /// `scene`.
    #[schemars(extend("const" = crate::stage::NAME))]
    pub stage: String,
    #[schemars(range(min = 1))]
    pub stage_version: u32,
    /// `base`, or `variant-NN`.
    #[schemars(regex(pattern = r"^(base|(variant|size|shape)-[0-9]{2,})$"))]
    pub scene_id: String,
    /// `mm` or `m`.
    #[schemars(extend("enum" = ["mm", "m"]))]
    pub units: String,
    pub frame: FrameJson,
    pub kidney: KidneyJson,
    pub tumour: TumourJson,
    pub cutting_path: CuttingPathJson,
    pub camera: CameraJson,
    pub tools: ToolsJson,
    /// Organ → its material (colour and tissue constants).
    #[serde(default)]
    #[schemars(extend("minProperties" = 2))]
    pub materials: BTreeMap<String, Material>,
    /// Mesh stem → the files written for it (`<organ>.ply`, `<kidney>_target.obj`, …).
    #[serde(default)]
    #[schemars(extend("additionalProperties" = {"type": "array", "items": {"type": "string", "pattern": "\\.(ply|obj|stl)$"}, "minItems": 1}))]
    pub files: BTreeMap<String, Vec<String>>,
    pub sofa: SofaJson,
    /// How a variant was made (null for the base scene).
    #[serde(default)]
    pub variant: Option<VariantJson>,
    /// The base scene's variants, with their directories.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<Vec<VariantRef>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct FrameJson {
    pub origin: String,
    pub axes: String,
    /// Row-major 4×4 homogeneous transform, CT world (mm) → scene (units).
    pub ct_world_to_scene: [[f64; 4]; 4],
    pub kidney_centroid_ct_mm: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct KidneyJson {
    /// The organ name of `[labels]` the kidney is.
    pub organ: String,
    #[schemars(range(min = 1))]
    pub label: u8,
    /// `left` or `right` (the patient's).
    #[schemars(extend("enum" = ["left", "right"]))]
    pub side: String,
    /// What the side was decided against: `other kidney` or `grid centre`.
    #[schemars(extend("enum" = ["other kidney", "grid centre"]))]
    pub side_reference: String,
    #[schemars(range(min = 1))]
    pub components: usize,
    #[schemars(range(min = 1))]
    pub voxels: usize,
    #[schemars(range(min = 1))]
    pub contact_voxels: usize,
    pub centroid: [f64; 3],
    /// units³.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub volume: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub volume_ml: f64,
    pub mesh: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct TumourJson {
    pub organ: String,
    #[schemars(range(min = 1))]
    pub label: u8,
    #[schemars(range(min = 1))]
    pub components: usize,
    #[schemars(range(min = 1))]
    pub voxels: usize,
    pub other_components: Vec<OtherComponent>,
    pub centroid: [f64; 3],
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub volume: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub volume_ml: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub bounding_radius: f64,
    #[schemars(length(equal = 3))]
    pub principal_axes: Vec<PrincipalAxis>,
    #[schemars(range(min = 0, max = 1))]
    pub exposed_surface_fraction: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub contact_tolerance: f64,
    #[schemars(range(min = 0))]
    pub contact_patch_area: f64,
    /// Unit outward kidney normal at the tumour.
    pub surface_normal: [f64; 3],
    pub site: [f64; 3],
    pub mesh: String,
}

/// A tumour component that was not chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct OtherComponent {
    #[schemars(range(min = 1))]
    pub voxels: usize,
    pub volume_ml: f64,
    pub centroid: [f64; 3],
}

/// A principal axis of the tumour's voxels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct PrincipalAxis {
    pub direction: [f64; 3],
    #[schemars(range(min = 0))]
    pub std: f64,
    /// The semi-axis of the solid ellipsoid with this second moment (σ² = a² / 5).
    #[schemars(range(min = 0))]
    pub semi_axis: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct CuttingPathJson {
    #[schemars(extend("const" = true))]
    pub closed: bool,
    #[schemars(extend("const" = "clockwise in the camera image"))]
    pub order: String,
    #[schemars(extend("const" = "leftmost point in the camera image"))]
    pub start: String,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub spacing: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub length: f64,
    /// Closed, clockwise in the camera image, from its leftmost point.
    #[schemars(length(min = 3))]
    pub points: Vec<[f64; 3]>,
    /// The points projected into the scene camera, pixels.
    #[schemars(length(min = 3))]
    pub pixels: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct CameraJson {
    /// `optical: +x right, +y down, +z forward`.
    pub frame: String,
    pub position: [f64; 3],
    #[schemars(inner(range(min = -1, max = 1)))]
    pub orientation_xyzw: [f64; 4],
    pub look_at: [f64; 3],
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub distance: f64,
    #[schemars(extend("exclusiveMinimum" = 0, "exclusiveMaximum" = 180))]
    pub fov_y_deg: f64,
    #[schemars(range(min = 1))]
    pub width: u32,
    #[schemars(range(min = 1))]
    pub height: u32,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub z_near: f64,
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub z_far: f64,
    /// Row-major intrinsics, pixels.
    #[serde(rename = "K")]
    pub k: [[f64; 3]; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct ToolsJson {
    pub frame: String,
    pub cauter: ToolJson,
    pub grasper: ToolJson,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct ToolJson {
    pub position: [f64; 3],
    #[schemars(inner(range(min = -1, max = 1)))]
    pub orientation_xyzw: [f64; 4],
    /// Where the tool tip projects in the scene camera, if in front of it.
    pub pixel: Option<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct SofaJson {
    #[schemars(extend("const" = "scene.scn"))]
    pub file: String,
    pub youngs_modulus_unit: String,
    pub bodies: SofaBodies,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct SofaBodies {
    pub kidney: String,
    pub tumour: String,
}

/// How a variant was made: the tumour moved along the kidney surface, in CT world millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct VariantJson {
    /// 1 for the first variant.
    #[schemars(range(min = 1))]
    pub index: u32,
    /// The scene parameters' `variant_seed`.
    pub seed: u64,
    /// Which draw of the variant's random stream gave this placement (from 0).
    pub attempt: u32,
    pub from_site_ct_mm: [f64; 3],
    pub to_site_ct_mm: [f64; 3],
    #[schemars(range(min = 0))]
    pub shift_mm: f64,
    pub spin_deg: f64,
    /// The tumour's rotation, unit quaternion x, y, z, w.
    #[schemars(inner(range(min = -1, max = 1)))]
    pub rotation_xyzw: [f64; 4],
    pub base_scene_id: String,
    /// `position` (moved along the surface), `size` (scaled at its site) or `shape` (elongated
    /// and lobulated at its site).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = ["position", "size", "shape"]))]
    pub kind: Option<String>,
    /// Size and shape variants: the uniform scale about the tumour's centre.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// The volume-preserving stretch along `elongation_axis` (1: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elongation: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elongation_axis: Option<[f64; 3]>,
    /// Radial bumps: the surface pushed out by amplitude · max(0, u·direction)^4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lobes: Option<Vec<LobeJson>>,
}

/// One lobe of a shape variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct LobeJson {
    pub direction: [f64; 3],
    pub amplitude: f64,
}

/// A variant as the base scene lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(deny_unknown_fields)]
pub struct VariantRef {
    pub scene_id: String,
    pub dir: String,
}

/// A scene.json that cannot be read or written, naming the file and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct SceneJsonError {
    pub path: PathBuf,
    pub problem: String,
}

impl SceneJson {
    /// Reads `dir/scene.json`.
    pub fn read(dir: &Path) -> Result<SceneJson, SceneJsonError> {
        let path = dir.join(SCENE_FILE);
        let err = |problem: String| SceneJsonError { path: path.clone(), problem };
        let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
        let doc: SceneJson = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(&doc.camera.position)
            && finite(&doc.camera.orientation_xyzw)
            && finite(&doc.tumour.centroid)
            && doc.cutting_path.points.iter().all(|p| finite(p)))
        {
            return Err(err("holds a non-finite number".into()));
        }
        Ok(doc)
    }

    /// The file's bytes: keys sorted, pretty-printed, a final newline.
    pub fn to_bytes(&self) -> Vec<u8> {
        // Plain structs of numbers and strings always serialize; a Value sorts its keys.
        let value = serde_json::to_value(self).unwrap_or(serde_json::Value::Null);
        let mut text = serde_json::to_string_pretty(&value).unwrap_or_default();
        text.push('\n');
        text.into_bytes()
    }

    /// Writes `dir/scene.json`.
    pub fn write(&self, dir: &Path) -> Result<(), SceneJsonError> {
        let path = dir.join(SCENE_FILE);
        std::fs::write(&path, self.to_bytes()).map_err(|e| SceneJsonError { path, problem: e.to_string() })
    }

    /// The stem of the simulated kidney's meshes (`<kidney organ>_target`).
    pub fn kidney_target(&self) -> String {
        format!("{}_target", self.kidney.organ)
    }

    /// The stem of the simulated tumour's meshes (`<tumour organ>_target`).
    pub fn tumour_target(&self) -> String {
        format!("{}_target", self.tumour.organ)
    }
}

/// The JSON Schema of scene.json as [`SceneJson::write`] writes it (schemas/scene.schema.json).
pub fn json_schema() -> schemars::Schema {
    schemars::generate::SchemaSettings::draft2020_12()
        .for_serialize()
        .into_generator()
        .into_root_schema_for::<SceneJson>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_field_names_the_file_and_field() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(SCENE_FILE), r#"{"schema_version": 1, "scene_id": "x", "units": "mm"}"#)
            .unwrap();
        let e = SceneJson::read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("scene.json") && e.contains("missing field"), "{e}");
    }
}
