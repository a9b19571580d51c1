//! `scene`: meshes → a simulator environment with the tumour-bearing kidney at the origin, the tumour's
//! pose and cutting path, camera and tool start poses, materials, scene.json and a SOFA scene.
//!
//! Takes the ct stage's canonical [`LabelMap`] (RAS+ world mm), the mesh stage's organ meshes (CT
//! world mm, e.g. read back with [`surgforge_mesh::read_mesh`]) and the manifest's label values. Gives, in the
//! directory it is handed ([`build_scene`]):
//!
//! - `scene.json` (schemas/scene.schema.json): the chosen kidney and its side, the CT-world → scene
//!   transform, tumour descriptors and cutting path, camera (pose, K), tool start poses, materials;
//! - every input organ mesh in the scene frame (`<organ>.{ply,obj,stl}`) and the two simulated
//!   bodies alone (`<kidney>_target.*`, `<tumour>_target.*`);
//! - `scene.scn`, the SOFA scene;
//! - `variants/variant-NN/`, the same again for each tumour placement variant.
//!
//! Steps, each in its own module: [`select`] (tumour and kidney components, contact, side),
//! the frame (origin at the chosen kidney **mesh's solid centroid**, axes parallel to RAS),
//! [`contact`] (contact field, exposed fraction, contact line), [`camera`] (view along the kidney's
//! outward normal at the tumour, tools), [`sofa`] (the .scn), [`variants`] (moved tumours).
//!
//! Guarantees: the same inputs and parameters give the same bytes (sorted maps, no clocks or host
//! names in files, fixed float formatting); every failure is a [`SceneError`] naming what is wrong.

pub mod camera;
pub mod contact;
#[cfg(any(test, feature = "fixture"))]
pub mod fixture;
pub mod geometry;
pub mod scene_json;
pub mod select;
pub mod sofa;
pub mod stage;
pub mod variants;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};
use surgforge_ct::LabelMap;
use surgforge_mesh::cleanup::split_components;
use surgforge_mesh::{Mesh, MeshFormat, write_mesh};

use crate::camera::{Camera, screen_clockwise_area2, tool_pose};
use crate::geometry::{M4, V3, add, dist, dot, inverse3, norm, normalize, scale, solid_centroid, sub, transform_mesh};

pub use scene_json::{SCENE_FILE, SceneJson, SceneJsonError};
pub use stage::{
    Material, MaterialOverride, MultipleTumours, NAME, SceneInputs, SceneParams, SceneStage, Units, VERSION,
    default_material,
};
/// The `schema_version` written into scene.json.
pub const SCHEMA_VERSION: u32 = 1;

/// What went wrong, with what it was about.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The tumour label has no voxels: there is nothing to cut.
    #[error("no tumour: label {label} has no voxels")]
    NoTumour { label: u8 },
    /// The kidney label has no voxels.
    #[error("no kidney: label {label} has no voxels")]
    NoKidney { label: u8 },
    /// No tumour component, dilated, overlaps any kidney component.
    #[error(
        "the tumour touches no kidney: none of its {tumour_components} component(s) ({tumour_voxels} voxels), \
         dilated by {dilation_voxels} voxel(s), reaches a kidney voxel; raise contact_dilation_voxels"
    )]
    TumourTouchesNoKidney { tumour_components: usize, tumour_voxels: usize, dilation_voxels: u32 },
    /// Several tumour components and `multiple_tumours = "error"`.
    #[error("{count} tumour components ({voxels:?} voxels) and multiple_tumours = \"error\"")]
    MultipleTumours { count: usize, voxels: Vec<usize> },
    /// `label_values` lacks an organ the stage needs.
    #[error("the manifest's labels name no organ {organ:?}")]
    MissingLabel { organ: String },
    /// The meshes lack an organ the stage needs.
    #[error("no mesh for organ {organ:?}")]
    MissingMesh { organ: String },
    /// A mesh encloses no volume or holds nothing near its label's voxels.
    #[error("mesh of {organ:?}: {why}")]
    BadMesh { organ: String, why: String },
    /// The tumour and kidney surfaces give no closed contact line (tumour wholly inside or apart).
    #[error(
        "no closed contact line between tumour and kidney surfaces (exposed fraction {exposed_fraction:.3}, \
         tolerance {tolerance_mm} mm)"
    )]
    NoContactLine { exposed_fraction: f64, tolerance_mm: f64 },
    /// An organ name that cannot be a file name.
    #[error("organ name {organ:?} cannot name a file (letters, digits, '_' and '-' only)")]
    BadOrganName { organ: String },
    /// No placement kept contact within the tries allowed.
    #[error("variant {index}: no tumour placement kept contact with the kidney in {tries} tries: {last}")]
    VariantFailed { index: u32, tries: u32, last: String },
    #[error("parameter {name} = {value}: {why}")]
    InvalidParameter { name: &'static str, value: String, why: &'static str },
    #[error("label map: {0}")]
    BadLabelMap(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("re-meshing a variant: {0}")]
    Mesh(#[from] surgforge_mesh::MeshError),
}

/// The scene of one placement, as computed (scene frame unless a name says otherwise).
#[derive(Debug, Clone)]
pub struct ScenePlacement {
    pub scene_id: String,
    pub side: &'static str,
    /// CT world → scene.
    pub world_to_scene: M4,
    /// The chosen kidney's solid centroid, CT world mm.
    pub kidney_centroid_world_mm: V3,
    pub kidney: Mesh,
    pub tumour: Mesh,
    pub tumour_centroid: V3,
    /// The cutting path, clockwise in the image from its leftmost point.
    pub path: Vec<V3>,
    pub path_pixels: Vec<[f64; 2]>,
    /// Outward kidney normal at the tumour (unit).
    pub normal: V3,
    /// The contact line's centroid (the tumour site on the kidney surface).
    pub site: V3,
    pub camera: Camera,
    pub cauter: camera::ToolPose,
    pub grasper: camera::ToolPose,
    pub exposed_fraction: f64,
    /// Contact tolerance used, scene units.
    pub tolerance: f64,
    /// The selection on the label map.
    pub selection: select::Selection,
    /// scene.json's content (materials and files are filled in when it is written).
    pub record: SceneJson,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SceneError + '_ {
    move |source| SceneError::Io { path: path.to_path_buf(), source }
}

fn check_name(organ: &str) -> Result<(), SceneError> {
    if organ.is_empty() || !organ.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err(SceneError::BadOrganName { organ: organ.into() });
    }
    Ok(())
}

fn check_labels(labels: &LabelMap) -> Result<(), SceneError> {
    if labels.data.len() != labels.dims.iter().product::<usize>() || labels.data.is_empty() {
        return Err(SceneError::BadLabelMap(format!("{} voxels stored for dims {:?}", labels.data.len(), labels.dims)));
    }
    let m: geometry::M3 = std::array::from_fn(|r| std::array::from_fn(|c| labels.affine[r][c]));
    if inverse3(&m).is_none() || labels.affine.iter().flatten().any(|x| !x.is_finite()) {
        return Err(SceneError::BadLabelMap("the affine is singular or not finite".into()));
    }
    Ok(())
}

/// World position (mm) → nearest voxel index, if inside the grid.
pub(crate) fn voxel_of(labels: &LabelMap, inv: &geometry::M3, p: V3) -> Option<usize> {
    let d = sub(p, [labels.affine[0][3], labels.affine[1][3], labels.affine[2][3]]);
    let ijk = geometry::mat_vec(inv, d);
    let mut idx = [0usize; 3];
    for a in 0..3 {
        let r = ijk[a].round();
        if !(r >= 0.0 && r < labels.dims[a] as f64) {
            return None;
        }
        idx[a] = r as usize;
    }
    Some(labels.index(idx[0], idx[1], idx[2]))
}

pub(crate) fn inverse_affine(labels: &LabelMap) -> geometry::M3 {
    let m: geometry::M3 = std::array::from_fn(|r| std::array::from_fn(|c| labels.affine[r][c]));
    inverse3(&m).unwrap_or([[0.0; 3]; 3])
}

/// The mesh component nearest (by vertex mean) to `target` (world mm).
fn nearest_component(mesh: &Mesh, target: V3, organ: &str) -> Result<Mesh, SceneError> {
    let parts = split_components(mesh);
    parts
        .into_iter()
        .filter(|p| !p.vertices.is_empty())
        .map(|p| {
            let mean = scale(p.vertices.iter().fold([0.0; 3], |a, &v| add(a, v)), 1.0 / p.vertices.len() as f64);
            (dist(mean, target), p)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
        .ok_or_else(|| SceneError::BadMesh { organ: organ.into(), why: "no triangles".into() })
}

/// Tumour voxel statistics of the chosen component: principal axes of its voxel positions.
fn principal_axes(labels: &LabelMap, sel: &select::Selection, per_mm: f64) -> Vec<scene_json::PrincipalAxis> {
    let [nx, ny, _] = labels.dims;
    let c = sel.tumour_component().centroid_mm;
    let mut cov = [[0.0f64; 3]; 3];
    let mut n = 0usize;
    for (q, &t) in sel.tumour_ids.iter().enumerate() {
        if t == sel.tumour {
            let w = labels.world([(q % nx) as f64, ((q / nx) % ny) as f64, (q / (nx * ny)) as f64]);
            let d = sub(w, c);
            for r in 0..3 {
                for s in 0..3 {
                    cov[r][s] += d[r] * d[s];
                }
            }
            n += 1;
        }
    }
    let cov = cov.map(|row| row.map(|x| x / n.max(1) as f64));
    let (vals, vecs) = geometry::symmetric_eigen(&cov);
    (0..3)
        .map(|k| {
            let sd = vals[k].max(0.0).sqrt();
            scene_json::PrincipalAxis {
                direction: vecs[k],
                std: sd * per_mm,
                // The semi-axis of the solid ellipsoid with this second moment: σ² = a² / 5.
                semi_axis: (5.0f64).sqrt() * sd * per_mm,
            }
        })
        .collect()
}

/// Builds one scene (no variants) from labels and world meshes; writes nothing.
pub fn place(
    labels: &LabelMap,
    meshes: &BTreeMap<String, Mesh>,
    label_values: &BTreeMap<String, u8>,
    params: &SceneParams,
    scene_id: &str,
) -> Result<ScenePlacement, SceneError> {
    check_labels(labels)?;
    let value =
        |organ: &str| label_values.get(organ).copied().ok_or_else(|| SceneError::MissingLabel { organ: organ.into() });
    let (kv, tv) = (value(&params.kidney_organ)?, value(&params.tumour_organ)?);
    let sel = select::select(labels, kv, tv, params.contact_dilation_voxels, params.multiple_tumours)?;
    let mesh_of = |organ: &str| meshes.get(organ).ok_or_else(|| SceneError::MissingMesh { organ: organ.into() });
    let kidney_w =
        nearest_component(mesh_of(&params.kidney_organ)?, sel.kidney_component().centroid_mm, &params.kidney_organ)?;
    let tumour_w =
        nearest_component(mesh_of(&params.tumour_organ)?, sel.tumour_component().centroid_mm, &params.tumour_organ)?;
    let (kvol, kc) = solid_centroid(&kidney_w)
        .filter(|(v, _)| *v > 0.0)
        .ok_or_else(|| SceneError::BadMesh { organ: params.kidney_organ.clone(), why: "encloses no volume".into() })?;
    let s = params.units.per_mm();
    let world_to_scene: M4 =
        [[s, 0.0, 0.0, -s * kc[0]], [0.0, s, 0.0, -s * kc[1]], [0.0, 0.0, s, -s * kc[2]], [0.0, 0.0, 0.0, 1.0]];
    let kidney = transform_mesh(&kidney_w, &world_to_scene);
    let tumour = transform_mesh(&tumour_w, &world_to_scene);
    let (tvol, tc) = solid_centroid(&tumour)
        .filter(|(v, _)| *v > 0.0)
        .ok_or_else(|| SceneError::BadMesh { organ: params.tumour_organ.clone(), why: "encloses no volume".into() })?;
    let spacing = labels.spacing();
    let tol_mm = params.contact_tolerance_mm.unwrap_or(0.5 * spacing.iter().copied().fold(0.0, f64::max));
    let tol = tol_mm * s;
    let inv = inverse_affine(labels);
    let inside = |p: V3| {
        let w = add(scale(p, 1.0 / s), kc);
        voxel_of(labels, &inv, w).is_some_and(|q| sel.kidney_ids[q] == sel.kidney)
    };
    let contact = contact::analyse(&tumour, &kidney, tol, inside);
    let Some(line) = contact.loops.first() else {
        return Err(SceneError::NoContactLine { exposed_fraction: contact.exposed_fraction, tolerance_mm: tol_mm });
    };
    let site = scale(line.iter().fold([0.0; 3], |a, &p| add(a, p)), 1.0 / line.len() as f64);
    // The patch normal (∮ n dA of the kidney under the tumour) points out of the dent; fall back to
    // the direction from the kidney centroid (the origin) to the tumour.
    let away = normalize(tc).unwrap_or([1.0, 0.0, 0.0]);
    let mut normal = contact.patch_normal.unwrap_or(away);
    if dot(normal, away) < 0.0 {
        normal = scale(normal, -1.0);
    }
    let camera = Camera::looking_at(
        tc,
        normal,
        params.camera_distance_mm * s,
        params.camera_fov_y_deg,
        params.camera_width,
        params.camera_height,
    );
    // Orient the line clockwise in the image and start it at its leftmost point.
    let mut pts = line.clone();
    let px: Option<Vec<[f64; 2]>> = pts.iter().map(|&p| camera.project(p)).collect();
    let px = px.ok_or(SceneError::InvalidParameter {
        name: "camera_distance_mm",
        value: params.camera_distance_mm.to_string(),
        why: "puts the camera behind part of the contact line",
    })?;
    if screen_clockwise_area2(&px) < 0.0 {
        pts.reverse();
    }
    let px: Vec<[f64; 2]> = pts.iter().filter_map(|&p| camera.project(p)).collect();
    let start =
        (0..px.len()).min_by(|&a, &b| px[a][0].total_cmp(&px[b][0]).then(px[a][1].total_cmp(&px[b][1]))).unwrap_or(0);
    pts.rotate_left(start);
    let (path, step) = contact::resample_closed(&pts, params.path_spacing_mm * s);
    let path_pixels: Vec<[f64; 2]> = path.iter().filter_map(|&p| camera.project(p)).collect();
    let radius = tumour.vertices.iter().map(|&p| dist(p, tc)).fold(0.0, f64::max);
    let cauter = tool_pose(&camera, tc, radius, params.tool_clearance_mm * s, params.tool_height_mm * s, -1.0);
    let grasper = tool_pose(&camera, tc, radius, params.tool_clearance_mm * s, params.tool_height_mm * s, 1.0);

    let unit = params.units.name();
    let vol_ml = |v: f64| v / (s * s * s) / 1000.0;
    let other_components: Vec<scene_json::OtherComponent> = sel
        .tumours
        .iter()
        .filter(|t| t.id != sel.tumour)
        .map(|t| scene_json::OtherComponent {
            voxels: t.voxels,
            volume_ml: t.voxels as f64 * labels.voxel_volume_mm3() / 1000.0,
            centroid: geometry::apply(&world_to_scene, t.centroid_mm),
        })
        .collect();
    let kcomp = sel.kidney_component();
    let tcomp = sel.tumour_component();
    let tool_json = |t: &camera::ToolPose| scene_json::ToolJson {
        position: t.position,
        orientation_xyzw: t.quaternion(),
        pixel: camera.project(t.position),
    };
    let k_stem = format!("{}_target", params.kidney_organ);
    let t_stem = format!("{}_target", params.tumour_organ);
    let record = SceneJson {
        schema_version: SCHEMA_VERSION,
        stage: NAME.into(),
        stage_version: VERSION,
        scene_id: scene_id.into(),
        units: unit.into(),
        frame: scene_json::FrameJson {
            origin: "solid centroid of the chosen kidney's mesh".into(),
            axes: "RAS (parallel to CT world)".into(),
            ct_world_to_scene: world_to_scene,
            kidney_centroid_ct_mm: kc,
        },
        kidney: scene_json::KidneyJson {
            organ: params.kidney_organ.clone(),
            label: kv,
            side: sel.side.into(),
            side_reference: sel.side_reference.into(),
            components: sel.kidneys.len(),
            voxels: kcomp.voxels,
            contact_voxels: sel.contact_voxels,
            centroid: solid_centroid(&kidney).map(|c| c.1).unwrap_or([0.0; 3]),
            volume: kvol * s * s * s,
            volume_ml: kvol / 1000.0,
            mesh: format!("{k_stem}.obj"),
        },
        tumour: scene_json::TumourJson {
            organ: params.tumour_organ.clone(),
            label: tv,
            components: sel.tumours.len(),
            voxels: tcomp.voxels,
            other_components,
            centroid: tc,
            volume: tvol,
            volume_ml: vol_ml(tvol),
            bounding_radius: radius,
            principal_axes: principal_axes(labels, &sel, s),
            exposed_surface_fraction: contact.exposed_fraction,
            contact_tolerance: tol,
            contact_patch_area: contact.patch_area,
            surface_normal: normal,
            site,
            mesh: format!("{t_stem}.obj"),
        },
        cutting_path: scene_json::CuttingPathJson {
            closed: true,
            order: "clockwise in the camera image".into(),
            start: "leftmost point in the camera image".into(),
            spacing: step,
            length: step * path.len() as f64,
            points: path.clone(),
            pixels: path_pixels.clone(),
        },
        camera: scene_json::CameraJson {
            frame: "optical: +x right, +y down, +z forward".into(),
            position: camera.position,
            orientation_xyzw: camera.quaternion(),
            look_at: camera.look_at,
            distance: params.camera_distance_mm * s,
            fov_y_deg: params.camera_fov_y_deg,
            width: params.camera_width,
            height: params.camera_height,
            z_near: params.camera_z_near_mm * s,
            z_far: params.camera_z_far_mm * s,
            k: camera.k(),
        },
        tools: scene_json::ToolsJson {
            frame: "+z from the tool toward the tumour centroid, +y image-up, x = y × z".into(),
            cauter: tool_json(&cauter),
            grasper: tool_json(&grasper),
        },
        materials: BTreeMap::new(),
        files: BTreeMap::new(),
        sofa: scene_json::SofaJson {
            file: "scene.scn".into(),
            youngs_modulus_unit: if params.units == Units::M { "Pa" } else { "kPa (kg/(mm·s²))" }.into(),
            bodies: scene_json::SofaBodies { kidney: format!("{k_stem}.obj"), tumour: format!("{t_stem}.obj") },
        },
        variant: None,
        variants: None,
    };
    Ok(ScenePlacement {
        scene_id: scene_id.into(),
        side: sel.side,
        world_to_scene,
        kidney_centroid_world_mm: kc,
        kidney,
        tumour,
        tumour_centroid: tc,
        path,
        path_pixels,
        normal,
        site,
        camera,
        cauter,
        grasper,
        exposed_fraction: contact.exposed_fraction,
        tolerance: tol,
        selection: sel,
        record,
    })
}

const FORMATS: [MeshFormat; 3] = [MeshFormat::Ply, MeshFormat::Obj, MeshFormat::Stl];

fn write_formats(dir: &Path, stem: &str, mesh: &Mesh) -> Result<Vec<String>, SceneError> {
    let mut names = Vec::new();
    for f in FORMATS {
        let name = format!("{stem}.{}", f.extension());
        write_mesh(&dir.join(&name), mesh, f).map_err(|e| match e {
            surgforge_mesh::MeshError::Io { path, source } => SceneError::Io { path, source },
            other => SceneError::Mesh(other),
        })?;
        names.push(name);
    }
    Ok(names)
}

/// Writes one placement's files into `dir`: meshes, scene.scn, scene.json (after `extra` has set
/// the variant fields). Returns the record written.
fn write_placement(
    placement: &ScenePlacement,
    meshes: &BTreeMap<String, Mesh>,
    params: &SceneParams,
    dir: &Path,
    extra: impl FnOnce(&mut SceneJson),
) -> Result<SceneJson, SceneError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut files = BTreeMap::new();
    for (organ, mesh) in meshes {
        check_name(organ)?;
        if mesh.is_empty() {
            continue;
        }
        files.insert(organ.clone(), write_formats(dir, organ, &transform_mesh(mesh, &placement.world_to_scene))?);
    }
    let k_stem = format!("{}_target", params.kidney_organ);
    let t_stem = format!("{}_target", params.tumour_organ);
    files.insert(k_stem.clone(), write_formats(dir, &k_stem, &placement.kidney)?);
    files.insert(t_stem.clone(), write_formats(dir, &t_stem, &placement.tumour)?);

    let s = params.units.per_mm();
    let units_per_m = 1000.0 * s;
    let m3 = |v: f64| v / (units_per_m * units_per_m * units_per_m);
    let kmat = params.material(&params.kidney_organ);
    let tmat = params.material(&params.tumour_organ);
    // Fix the kidney's grid nodes in its far half, away from the tumour, along the axis closest to
    // the normal (BoxROI boxes are axis-aligned).
    let fixed_box = placement.kidney.bounds().map(|(lo, hi)| {
        let n = placement.normal;
        let a = (0..3).max_by(|&x, &y| n[x].abs().total_cmp(&n[y].abs())).unwrap_or(0);
        let (mut blo, mut bhi) = (lo, hi);
        let pad = 0.01 * norm(sub(hi, lo));
        for k in 0..3 {
            blo[k] -= pad;
            bhi[k] += pad;
        }
        if n[a] > 0.0 {
            bhi[a] = 0.5 * lo[a];
        } else {
            blo[a] = 0.5 * hi[a];
        }
        [blo[0], blo[1], blo[2], bhi[0], bhi[1], bhi[2]]
    });
    let kobj = format!("{k_stem}.obj");
    let kstl = format!("{k_stem}.stl");
    let tobj = format!("{t_stem}.obj");
    let tstl = format!("{t_stem}.stl");
    let kvol = solid_centroid(&placement.kidney).map(|c| c.0).unwrap_or(0.0);
    let tvol = solid_centroid(&placement.tumour).map(|c| c.0).unwrap_or(0.0);
    let bodies = [
        sofa::Body { name: "kidney", obj: &kobj, stl: &kstl, material: &kmat, volume_m3: m3(kvol), fixed_box },
        sofa::Body { name: "tumour", obj: &tobj, stl: &tstl, material: &tmat, volume_m3: m3(tvol), fixed_box: None },
    ];
    let settings = sofa::SceneSettings {
        units_per_m,
        dt_s: params.sofa_dt_s,
        gravity_m_s2: params.gravity_m_s2,
        grid: params.sofa_grid,
        tip_radius: params.tool_tip_radius_mm * s,
        z_near: params.camera_z_near_mm * s,
        z_far: params.camera_z_far_mm * s,
    };
    let tree = sofa::scene(&bodies, &placement.camera, &placement.cauter, &placement.grasper, &settings);
    let scn = dir.join("scene.scn");
    std::fs::write(&scn, sofa::document(&tree)).map_err(io(&scn))?;

    let mut record = placement.record.clone();
    for organ in meshes.keys().chain([&params.kidney_organ, &params.tumour_organ]) {
        record.materials.insert(organ.clone(), params.material(organ));
    }
    record.files = files;
    extra(&mut record);
    record.write(dir).map_err(|e| SceneError::Io { path: e.path, source: std::io::Error::other(e.problem) })?;
    Ok(record)
}

/// The scene stage: places the scene and its variants and writes them into `out_dir`.
///
/// `meshes` maps organ name → mesh in CT world mm (as the mesh stage wrote them); `label_values`
/// maps organ name → label value (the manifest's `[labels]`). Returns the run record's metrics.
/// Errors are documented on [`SceneError`]: no tumour, no kidney, a tumour touching no kidney,
/// several tumours under `multiple_tumours = "error"`, missing organs, no contact line.
pub fn build_scene(
    labels: &LabelMap,
    meshes: &BTreeMap<String, Mesh>,
    label_values: &BTreeMap<String, u8>,
    params: &SceneParams,
    out_dir: &Path,
) -> Result<Value, SceneError> {
    params.validate()?;
    for organ in meshes.keys() {
        check_name(organ)?;
    }
    let base = place(labels, meshes, label_values, params, "base")?;
    let mut listed = Vec::new();
    let mut variant_metrics = Vec::new();
    let reshaped = params
        .size_variants
        .iter()
        .enumerate()
        .map(|(i, &f)| (variants::Reshape::Size(f), format!("size-{:02}", i + 1)))
        .chain((1..=params.shape_variants).map(|n| (variants::Reshape::Shape(n), format!("shape-{n:02}"))));
    let all: Vec<(u32, Option<(variants::Reshape, String)>)> = (1..=params.variants)
        .map(|i| (i, None))
        .chain(reshaped.enumerate().map(|(k, r)| (params.variants + 1 + k as u32, Some(r))))
        .collect();
    for (index, reshape) in &all {
        let index = *index;
        let v = match reshape {
            None => variants::make_variant(labels, meshes, label_values, params, &base, index)?,
            Some((r, id)) => variants::make_reshaped(labels, meshes, label_values, params, &base, *r, index, id)?,
        };
        let dir_name = format!("variants/{}", v.placement.scene_id);
        let info = v.info.clone();
        let rec =
            write_placement(&v.placement, &v.meshes, params, &out_dir.join(&dir_name), |r| r.variant = Some(info))?;
        listed.push(scene_json::VariantRef { scene_id: v.placement.scene_id.clone(), dir: dir_name });
        variant_metrics.push(json!({
            "scene_id": v.placement.scene_id,
            "exposed_surface_fraction": v.placement.exposed_fraction,
            "shift_mm": rec.variant.as_ref().map(|v| v.shift_mm),
            "kind": rec.variant.as_ref().and_then(|v| v.kind.clone()),
            "tumour_volume_ml": v.placement.record.tumour.volume_ml,
        }));
    }
    write_placement(&base, meshes, params, out_dir, |r| {
        r.variant = None;
        r.variants = Some(listed);
    })?;
    Ok(json!({
        "scenes": 1 + all.len(),
        "side": base.side,
        "kidney_components": base.selection.kidneys.len(),
        "tumour_components": base.selection.tumours.len(),
        "exposed_surface_fraction": base.exposed_fraction,
        "cutting_path_points": base.path.len(),
        "variants": variant_metrics,
    }))
}

#[cfg(test)]
mod tests;
