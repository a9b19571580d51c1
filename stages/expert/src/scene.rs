//! The scene as the expert needs it, read from a scene stage directory (scene.json + meshes).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;
use surgforge_mesh::Mesh;
use surgforge_scene::camera::Camera;
use surgforge_scene::geometry::{V3, normalize};

use crate::ExpertError;
use crate::pose::{Rigid, quat_to_matrix};

/// Everything the script and the renderer use, scene frame, millimetres.
#[derive(Debug, Clone)]
pub struct ExpertScene {
    pub scene_id: String,
    /// The scene camera as scene.json gives it.
    pub camera: Camera,
    pub kidney_organ: String,
    pub tumour_organ: String,
    /// The simulated bodies (`<kidney>_target`, `<tumour>_target`).
    pub kidney: Mesh,
    pub tumour: Mesh,
    /// Other organs in view (cysts, …), by name; the full kidney and tumour meshes are left out
    /// (the targets stand for them).
    pub others: BTreeMap<String, Mesh>,
    /// RGBA in [0, 1] per organ (scene.json `materials`).
    pub colours: BTreeMap<String, [f64; 4]>,
    pub tumour_centroid: V3,
    /// Unit outward kidney normal at the tumour.
    pub surface_normal: V3,
    /// The cutting path: closed, clockwise in the image, from its leftmost point.
    pub cutting_path: Vec<V3>,
    pub cauter_start: Rigid,
    pub grasper_start: Rigid,
}

fn bad(path: &Path, field: &str, why: impl Into<String>) -> ExpertError {
    ExpertError::SceneJson { path: path.to_path_buf(), field: field.to_string(), why: why.into() }
}

fn get<'a>(v: &'a Value, path: &Path, field: &str) -> Result<&'a Value, ExpertError> {
    field.split('.').try_fold(v, |v, k| v.get(k).ok_or_else(|| bad(path, field, "missing")))
}

fn num(v: &Value, path: &Path, field: &str) -> Result<f64, ExpertError> {
    get(v, path, field)?.as_f64().filter(|x| x.is_finite()).ok_or_else(|| bad(path, field, "not a finite number"))
}

fn text(v: &Value, path: &Path, field: &str) -> Result<String, ExpertError> {
    get(v, path, field)?.as_str().map(str::to_string).ok_or_else(|| bad(path, field, "not a string"))
}

fn array<const N: usize>(v: &Value, path: &Path, field: &str) -> Result<[f64; N], ExpertError> {
    let a = get(v, path, field)?.as_array().ok_or_else(|| bad(path, field, "not an array"))?;
    if a.len() != N {
        return Err(bad(path, field, format!("{} values, expected {N}", a.len())));
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| bad(path, field, "holds a non-number"))?;
    }
    Ok(out)
}

fn pose(v: &Value, path: &Path, field: &str) -> Result<Rigid, ExpertError> {
    let q = array::<4>(v, path, &format!("{field}.orientation_xyzw"))?;
    let p = array::<3>(v, path, &format!("{field}.position"))?;
    if (q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() > 1e-3 {
        return Err(bad(path, &format!("{field}.orientation_xyzw"), "not a unit quaternion"));
    }
    Ok(Rigid::from_quaternion(q, p))
}

impl ExpertScene {
    /// Reads `dir/scene.json` and the meshes it lists (`<organ>.ply`, `<kidney>_target.ply`,
    /// `<tumour>_target.ply`). Errors name the file and the field.
    pub fn load(dir: &Path) -> Result<Self, ExpertError> {
        let path = dir.join("scene.json");
        let text_ = std::fs::read_to_string(&path).map_err(|source| ExpertError::Io { path: path.clone(), source })?;
        let v: Value = serde_json::from_str(&text_).map_err(|e| bad(&path, "", e.to_string()))?;
        let p = path.as_path();
        if text(&v, p, "units")? != "mm" {
            return Err(bad(p, "units", "the expert works in millimetres; build the scene with units = \"mm\""));
        }
        let q = array::<4>(&v, p, "camera.orientation_xyzw")?;
        let k = get(&v, p, "camera.K")?;
        let kr = |r: usize, c: usize| {
            k.get(r).and_then(|row| row.get(c)).and_then(Value::as_f64).ok_or_else(|| bad(p, "camera.K", "not 3×3"))
        };
        let dim = |f: &str| -> Result<u32, ExpertError> {
            get(&v, p, f)?.as_u64().and_then(|x| u32::try_from(x).ok()).ok_or_else(|| bad(p, f, "not a size"))
        };
        let camera = Camera {
            position: array::<3>(&v, p, "camera.position")?,
            rotation: quat_to_matrix(q),
            look_at: array::<3>(&v, p, "camera.look_at")?,
            fx: kr(0, 0)?,
            fy: kr(1, 1)?,
            cx: kr(0, 2)?,
            cy: kr(1, 2)?,
            width: dim("camera.width")?,
            height: dim("camera.height")?,
            fov_y_deg: num(&v, p, "camera.fov_y_deg")?,
        };
        let kidney_organ = text(&v, p, "kidney.organ")?;
        let tumour_organ = text(&v, p, "tumour.organ")?;
        let points = get(&v, p, "cutting_path.points")?
            .as_array()
            .ok_or_else(|| bad(p, "cutting_path.points", "not an array"))?;
        let mut cutting_path = Vec::with_capacity(points.len());
        for (i, pt) in points.iter().enumerate() {
            let a = pt
                .as_array()
                .filter(|a| a.len() == 3)
                .ok_or_else(|| bad(p, &format!("cutting_path.points[{i}]"), "not xyz"))?;
            let mut q = [0.0; 3];
            for (o, x) in q.iter_mut().zip(a) {
                *o = x.as_f64().ok_or_else(|| bad(p, &format!("cutting_path.points[{i}]"), "not a number"))?;
            }
            cutting_path.push(q);
        }
        if cutting_path.len() < 3 {
            return Err(bad(p, "cutting_path.points", "fewer than 3 points"));
        }
        let normal = normalize(array::<3>(&v, p, "tumour.surface_normal")?)
            .ok_or_else(|| bad(p, "tumour.surface_normal", "zero vector"))?;
        let mut colours = BTreeMap::new();
        if let Some(m) = v.get("materials").and_then(Value::as_object) {
            for organ in m.keys() {
                colours.insert(organ.clone(), array::<4>(&v, p, &format!("materials.{organ}.colour_rgba"))?);
            }
        }
        let read = |stem: &str| -> Result<Mesh, ExpertError> {
            let f: PathBuf = dir.join(format!("{stem}.ply"));
            surgforge_scene::read_ply(&f).map_err(ExpertError::Scene)
        };
        let kidney = read(&format!("{kidney_organ}_target"))?;
        let tumour = read(&format!("{tumour_organ}_target"))?;
        let mut others = BTreeMap::new();
        if let Some(files) = v.get("files").and_then(Value::as_object) {
            for organ in files.keys() {
                if *organ == kidney_organ || *organ == tumour_organ || organ.ends_with("_target") {
                    continue;
                }
                others.insert(organ.clone(), read(organ)?);
            }
        }
        Ok(ExpertScene {
            scene_id: text(&v, p, "scene_id")?,
            camera,
            kidney_organ,
            tumour_organ,
            kidney,
            tumour,
            others,
            colours,
            tumour_centroid: array::<3>(&v, p, "tumour.centroid")?,
            surface_normal: normal,
            cutting_path,
            cauter_start: pose(&v, p, "tools.cauter")?,
            grasper_start: pose(&v, p, "tools.grasper")?,
        })
    }

    /// The camera that records: the scene camera's pose, `width × height` pixels, square pixels
    /// with fy = (height / 2) / tan(fov_y / 2) (the scene's fov unless `fov_y_deg`), principal
    /// point at the image centre.
    pub fn recording_camera(&self, width: u32, height: u32, fov_y_deg: Option<f64>) -> Camera {
        let fov = fov_y_deg.unwrap_or(self.camera.fov_y_deg);
        let fy = (f64::from(height) / 2.0) / (fov.to_radians() / 2.0).tan();
        Camera {
            fx: fy,
            fy,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            width,
            height,
            fov_y_deg: fov,
            ..self.camera.clone()
        }
    }

    /// An organ's colour (RGB in [0, 1]); grey when the scene lists no material for it.
    pub fn colour(&self, organ: &str) -> [f32; 3] {
        self.colours.get(organ).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).unwrap_or([0.6, 0.6, 0.6])
    }
}
