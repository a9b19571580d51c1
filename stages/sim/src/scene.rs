//! The scene as the environment and the expert need it, read from a scene stage directory (scene.json + meshes).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use surgforge_mesh::Mesh;
use surgforge_scene::SceneJson;
use surgforge_scene::camera::Camera;
use surgforge_scene::geometry::{V3, normalize};

use crate::SimError;
use crate::pose::{Rigid, quat_to_matrix};

/// Everything the script and the renderer use, scene frame, millimetres.
#[derive(Debug, Clone)]
pub struct SimScene {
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

fn bad(path: &Path, field: &str, why: impl Into<String>) -> SimError {
    SimError::SceneJson { path: path.to_path_buf(), field: field.to_string(), why: why.into() }
}

fn pose(q: [f64; 4], p: V3, path: &Path, field: &str) -> Result<Rigid, SimError> {
    if (q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() > 1e-3 {
        return Err(bad(path, &format!("{field}.orientation_xyzw"), "not a unit quaternion"));
    }
    Ok(Rigid::from_quaternion(q, p))
}

impl SimScene {
    /// Reads `dir/scene.json` (through [`SceneJson`]) and the meshes it lists (`<kidney>_target`,
    /// `<tumour>_target` and the other organs, each as `.ply`, else `.obj`, else `.stl`; other organs
    /// that are absent are left out, as a dataset's copy of the scene leaves them). Errors name the
    /// file and the field.
    pub fn load(dir: &Path) -> Result<Self, SimError> {
        let path = dir.join(surgforge_scene::SCENE_FILE);
        let p = path.as_path();
        let doc = SceneJson::read(dir).map_err(|e| bad(&e.path, "", e.problem))?;
        if doc.units != "mm" {
            return Err(bad(p, "units", "the environment works in millimetres; build the scene with units = \"mm\""));
        }
        let c = &doc.camera;
        let camera = Camera {
            position: c.position,
            rotation: quat_to_matrix(c.orientation_xyzw),
            look_at: c.look_at,
            fx: c.k[0][0],
            fy: c.k[1][1],
            cx: c.k[0][2],
            cy: c.k[1][2],
            width: c.width,
            height: c.height,
            fov_y_deg: c.fov_y_deg,
        };
        if doc.cutting_path.points.len() < 3 {
            return Err(bad(p, "cutting_path.points", "fewer than 3 points"));
        }
        let normal =
            normalize(doc.tumour.surface_normal).ok_or_else(|| bad(p, "tumour.surface_normal", "zero vector"))?;
        let colours = doc.materials.iter().map(|(organ, m)| (organ.clone(), m.colour_rgba)).collect();
        // A scene stage directory has every organ as PLY; a dataset's copy of it has the simulated
        // bodies as OBJ and STL only (and no other organs): the first format present is read.
        let find = |stem: &str| -> Option<PathBuf> {
            ["ply", "obj", "stl"].iter().map(|ext| dir.join(format!("{stem}.{ext}"))).find(|f| f.is_file())
        };
        let read = |stem: &str| -> Result<Mesh, SimError> {
            let f = find(stem).unwrap_or_else(|| dir.join(format!("{stem}.ply")));
            surgforge_mesh::read_mesh(&f).map_err(|e| bad(&f, "", e.to_string()))
        };
        let kidney = read(&doc.kidney_target())?;
        let tumour = read(&doc.tumour_target())?;
        let mut others = BTreeMap::new();
        for organ in doc.files.keys() {
            if *organ == doc.kidney.organ || *organ == doc.tumour.organ || organ.ends_with("_target") {
                continue;
            }
            if find(organ).is_some() {
                others.insert(organ.clone(), read(organ)?);
            }
        }
        Ok(SimScene {
            cauter_start: pose(doc.tools.cauter.orientation_xyzw, doc.tools.cauter.position, p, "tools.cauter")?,
            grasper_start: pose(doc.tools.grasper.orientation_xyzw, doc.tools.grasper.position, p, "tools.grasper")?,
            scene_id: doc.scene_id,
            camera,
            kidney_organ: doc.kidney.organ,
            tumour_organ: doc.tumour.organ,
            kidney,
            tumour,
            others,
            colours,
            tumour_centroid: doc.tumour.centroid,
            surface_normal: normal,
            cutting_path: doc.cutting_path.points,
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
