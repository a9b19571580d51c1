//! [`EpisodeInput`]: one episode of one patient as the dataset stage takes it, either read from an
//! episode directory written by `surgforge_demos::write_episode_dir` (PNG bytes are passed
//! through, loaded only while that patient's shard is written) or built from an in-memory
//! [`Episode`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use sha2::{Digest, Sha256};
use surgforge_contract::Pose;
use surgforge_contract::{CameraIntrinsics, ToolState};
use surgforge_demos::Episode;

use crate::error::{Result, ShardError};

/// A triangle mesh in the scene frame, millimetres (kidney, tumour, …), for the MCAP SceneUpdate.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneMesh {
    /// Entity id in the viewer, e.g. `kidney`.
    pub name: String,
    pub positions_mm: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Linear RGBA in 0..1.
    pub rgba: [f32; 4],
}

/// What a patient's scene contributes to the MCAP view: the organ meshes and the camera pose.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SceneGeometry {
    pub meshes: Vec<SceneMesh>,
    /// The camera (optical frame) in the scene frame; `None` publishes no camera transform.
    pub camera_pose: Option<Pose>,
}

/// Where an episode's frame images come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameImages {
    /// `color/NNNNNN.png` and, if `has_depth`, `depth/NNNNNN.png` under this episode directory.
    Dir { dir: PathBuf, has_depth: bool },
    /// PNG bytes per frame (8-bit RGB; 16-bit grey depth in millimetres).
    Memory { color_png: Arc<Vec<Vec<u8>>>, depth_png: Option<Arc<Vec<Vec<u8>>>> },
}

/// One episode of one patient. `episode_id` must be unique within the patient.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeInput {
    pub patient_id: String,
    pub scene_id: String,
    pub episode_id: String,
    /// Camera clock, ns, one per frame, non-decreasing and ≥ 0.
    pub timestamps_ns: Vec<i64>,
    /// One per frame, see `surgforge_demos::STATE_NAMES`.
    pub states: Vec<ToolState>,
    pub actions: Vec<ToolState>,
    pub camera_info: Option<CameraIntrinsics>,
    pub images: FrameImages,
    pub scene: Option<Arc<SceneGeometry>>,
    /// The camera's (endoscope's) pose at each frame, if the episode records one (`camera_pose.csv`):
    /// x, y, z in mm and the quaternion x, y, z, w, scene frame.
    pub camera_poses: Option<Vec<[f64; 7]>>,
}

/// One patient's episodes as [`crate::write_dataset`] takes them: in memory, or episode directories
/// read while that patient's shard is written (and re-read, states only, for the dataset's
/// statistics), so the writer holds a few patients at a time, never the whole dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct PatientEpisodes {
    pub patient_id: String,
    pub source: EpisodeSource,
}

/// Where a patient's episodes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum EpisodeSource {
    /// Built already (tests, in-process callers); each episode's `patient_id` is the patient's.
    Memory(Vec<EpisodeInput>),
    /// Directories written by `surgforge_demos::write_episode_dir`, each with the id of its scene;
    /// `scene_dirs` maps a scene id to the scene stage's directory whose kidney and tumour its
    /// episodes' MCAPs show (a scene id without one: no scene geometry).
    Dirs { episodes: Vec<(PathBuf, String)>, scene_dirs: BTreeMap<String, PathBuf> },
}

/// An episode's id and length, known before its frames are read.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeMeta {
    pub episode_id: String,
    pub frames: usize,
    pub has_camera_pose: bool,
}

impl PatientEpisodes {
    /// Groups in-memory episodes by patient (first-seen order).
    pub fn group(episodes: Vec<EpisodeInput>) -> Vec<PatientEpisodes> {
        let mut at: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        let mut out: Vec<(String, Vec<EpisodeInput>)> = Vec::new();
        for e in episodes {
            let i = *at.entry(e.patient_id.clone()).or_insert_with(|| {
                out.push((e.patient_id.clone(), Vec::new()));
                out.len() - 1
            });
            out[i].1.push(e);
        }
        out.into_iter()
            .map(|(patient_id, eps)| PatientEpisodes { patient_id, source: EpisodeSource::Memory(eps) })
            .collect()
    }

    /// Ids and lengths of the episodes (reads episode.json files only).
    pub(crate) fn meta(&self) -> Result<Vec<EpisodeMeta>> {
        match &self.source {
            EpisodeSource::Memory(eps) => Ok(eps
                .iter()
                .map(|e| EpisodeMeta {
                    episode_id: e.episode_id.clone(),
                    frames: e.frames(),
                    has_camera_pose: e.camera_poses.is_some(),
                })
                .collect()),
            EpisodeSource::Dirs { episodes, .. } => episodes
                .iter()
                .map(|(dir, _)| {
                    let m =
                        surgforge_demos::episode::read_episode_json(dir).map_err(|e| dir_err(dir, e.to_string()))?;
                    if !m.has_color {
                        return Err(dir_err(dir, kinematic_only(&m.id, m.frame_clock.as_deref())));
                    }
                    Ok(EpisodeMeta { episode_id: m.id, frames: m.frames, has_camera_pose: m.has_camera_pose })
                })
                .collect(),
        }
    }

    /// The episodes, sorted by id, each checked against `meta` (what the plan was made from); with
    /// the scene geometry when `with_scene`.
    pub(crate) fn load(&self, with_scene: bool) -> Result<Vec<EpisodeInput>> {
        let mut eps = match &self.source {
            EpisodeSource::Memory(eps) => eps.clone(),
            EpisodeSource::Dirs { episodes, scene_dirs } => {
                let mut scenes: BTreeMap<&str, Arc<SceneGeometry>> = BTreeMap::new();
                if with_scene {
                    for (id, d) in scene_dirs {
                        scenes.insert(id.as_str(), Arc::new(SceneGeometry::read(d)?));
                    }
                }
                episodes
                    .iter()
                    .map(|(dir, scene_id)| {
                        let mut e = EpisodeInput::from_episode_dir(&self.patient_id, scene_id, dir)?;
                        e.scene = scenes.get(scene_id.as_str()).cloned();
                        Ok(e)
                    })
                    .collect::<Result<Vec<_>>>()?
            }
        };
        eps.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));
        Ok(eps)
    }
}

impl SceneGeometry {
    /// The kidney and tumour of a scene directory (the scene stage's) and its camera: scene.json's
    /// organs, their simulated meshes `<organ target>.ply`.
    pub fn read(scene_dir: &Path) -> Result<SceneGeometry> {
        let doc = surgforge_scene::SceneJson::read(scene_dir).map_err(|e| dir_err(&e.path, e.problem))?;
        let mut meshes = Vec::new();
        for (organ, stem, rgba) in [
            (&doc.kidney.organ, doc.kidney_target(), [0.62, 0.25, 0.22, 1.0]),
            (&doc.tumour.organ, doc.tumour_target(), [0.85, 0.78, 0.45, 1.0]),
        ] {
            let path = scene_dir.join(format!("{stem}.ply"));
            let mesh = surgforge_mesh::read_mesh(&path).map_err(|e| dir_err(&path, e.to_string()))?;
            meshes.push(SceneMesh {
                name: organ.clone(),
                positions_mm: mesh.vertices.iter().map(|v| [v[0] as f32, v[1] as f32, v[2] as f32]).collect(),
                triangles: mesh.triangles.clone(),
                rgba,
            });
        }
        let camera_pose = Some(Pose { translation: doc.camera.position, rotation: doc.camera.orientation_xyzw });
        Ok(SceneGeometry { meshes, camera_pose })
    }
}

/// An episode's PNG bytes, loaded (shared, not copied, when they were in memory already).
pub(crate) struct LoadedImages {
    pub color: Arc<Vec<Vec<u8>>>,
    pub depth: Option<Arc<Vec<Vec<u8>>>>,
}

/// Why a kinematic-only episode (no camera images) cannot go into a dataset.
fn kinematic_only(id: &str, clock: Option<&str>) -> String {
    format!(
        "episode {id} is kinematic-only (no colour images; frames on the clock of {}): datasets need camera frames",
        clock.unwrap_or("its tools")
    )
}

fn dir_err(path: &Path, reason: impl Into<String>) -> ShardError {
    ShardError::EpisodeDir { path: path.to_path_buf(), reason: reason.into() }
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| dir_err(path, e.to_string()))
}

impl EpisodeInput {
    /// Reads an episode directory written by `surgforge_demos::write_episode_dir`: episode.json,
    /// states.csv and camera_info.json now; the PNGs later, while the patient's shard is written.
    pub fn from_episode_dir(patient_id: &str, scene_id: &str, dir: &Path) -> Result<EpisodeInput> {
        let read = surgforge_demos::episode::read_episode_dir(dir).map_err(|e| dir_err(dir, e.to_string()))?;
        let (meta, timestamps_ns, states, actions, camera_info) =
            (read.meta, read.timestamps_ns, read.states, read.actions, read.camera_info);
        let camera_poses = read.camera_poses.map(|v| v.iter().map(pose7).collect());
        if !meta.has_color {
            return Err(dir_err(dir, kinematic_only(&meta.id, meta.frame_clock.as_deref())));
        }
        Ok(EpisodeInput {
            patient_id: patient_id.to_string(),
            scene_id: scene_id.to_string(),
            episode_id: meta.id,
            timestamps_ns,
            states,
            actions,
            camera_info,
            images: FrameImages::Dir { dir: dir.to_path_buf(), has_depth: meta.has_depth },
            scene: None,
            camera_poses,
        })
    }

    /// Builds an input from an in-memory episode, encoding its frames as PNG the way
    /// `write_episode_dir` does (same bytes).
    pub fn from_episode(patient_id: &str, scene_id: &str, episode: &Episode) -> Result<EpisodeInput> {
        let err =
            |reason: String| ShardError::Input { patient: patient_id.to_string(), episode: episode.id.clone(), reason };
        if episode.frame_clock.is_some() {
            return Err(err(kinematic_only(&episode.id, episode.frame_clock.as_deref())));
        }
        let color: Vec<Vec<u8>> = episode
            .frames
            .par_iter()
            .map(|f| surgforge_demos::pixels::encode_png_rgb(&f.color).map_err(|e| err(e.to_string())))
            .collect::<Result<_>>()?;
        let has_depth = episode.frames.iter().any(|f| f.depth.is_some());
        let depth = if has_depth {
            Some(
                episode
                    .frames
                    .par_iter()
                    .map(|f| match &f.depth {
                        Some(d) => surgforge_demos::pixels::encode_png_depth(d).map_err(|e| err(e.to_string())),
                        None => Ok(Vec::new()),
                    })
                    .collect::<Result<Vec<_>>>()?,
            )
        } else {
            None
        };
        Ok(EpisodeInput {
            patient_id: patient_id.to_string(),
            scene_id: scene_id.to_string(),
            episode_id: episode.id.clone(),
            timestamps_ns: episode.frames.iter().map(|f| f.timestamp_ns).collect(),
            states: episode.states.clone(),
            actions: episode.actions.clone(),
            camera_info: episode.camera_info.clone(),
            images: FrameImages::Memory { color_png: Arc::new(color), depth_png: depth.map(Arc::new) },
            scene: None,
            camera_poses: episode.camera_poses.as_ref().map(|v| v.iter().map(pose7).collect()),
        })
    }

    pub fn frames(&self) -> usize {
        self.timestamps_ns.len()
    }

    pub(crate) fn err(&self, reason: impl Into<String>) -> ShardError {
        ShardError::Input { patient: self.patient_id.clone(), episode: self.episode_id.clone(), reason: reason.into() }
    }

    /// Checks lengths, ids and timestamps.
    pub(crate) fn check(&self) -> Result<()> {
        for (what, id) in
            [("patient_id", &self.patient_id), ("scene_id", &self.scene_id), ("episode_id", &self.episode_id)]
        {
            if !is_safe_id(id) {
                return Err(self.err(format!(
                    "{what} {id:?} must be non-empty ASCII letters, digits, '.', '_' or '-', not starting with '.'"
                )));
            }
        }
        let n = self.frames();
        if n == 0 {
            return Err(self.err("no frames"));
        }
        if self.states.len() != n || self.actions.len() != n {
            return Err(self.err(format!("{n} frames, {} states, {} actions", self.states.len(), self.actions.len())));
        }
        if let FrameImages::Memory { color_png, depth_png } = &self.images
            && (color_png.len() != n || depth_png.as_ref().is_some_and(|d| d.len() != n))
        {
            return Err(self.err(format!("{n} frames but {} colour images", color_png.len())));
        }
        if let Some(p) = &self.camera_poses
            && p.len() != n
        {
            return Err(self.err(format!("{n} frames but {} camera poses", p.len())));
        }
        if self.timestamps_ns[0] < 0 {
            return Err(self.err(format!("negative timestamp {} ns", self.timestamps_ns[0])));
        }
        if let Some(i) = self.timestamps_ns.windows(2).position(|w| w[1] < w[0]) {
            return Err(self.err(format!("timestamp of frame {} goes back in time", i + 1)));
        }
        Ok(())
    }

    pub(crate) fn has_depth(&self) -> bool {
        match &self.images {
            FrameImages::Dir { has_depth, .. } => *has_depth,
            FrameImages::Memory { depth_png, .. } => depth_png.is_some(),
        }
    }

    /// Loads the PNG bytes (reads the directory's files in parallel).
    pub(crate) fn load_images(&self) -> Result<LoadedImages> {
        match &self.images {
            FrameImages::Memory { color_png, depth_png } => {
                Ok(LoadedImages { color: color_png.clone(), depth: depth_png.clone() })
            }
            FrameImages::Dir { dir, has_depth } => {
                let load = |sub: &str| -> Result<Vec<Vec<u8>>> {
                    (0..self.frames())
                        .into_par_iter()
                        .map(|i| read(&dir.join(sub).join(format!("{i:06}.png"))))
                        .collect()
                };
                let color = Arc::new(load("color")?);
                let depth = if *has_depth { Some(Arc::new(load("depth")?)) } else { None };
                Ok(LoadedImages { color, depth })
            }
        }
    }

    /// BLAKE3 of everything that goes into this episode's rows and MCAP, images included (an
    /// internal content key, not a published checksum: those are sha256).
    pub(crate) fn content_hash(&self, images: &LoadedImages) -> String {
        let mut h = blake3::Hasher::new();
        let mut field = |b: &[u8]| {
            h.update(&(b.len() as u64).to_le_bytes());
            h.update(b);
        };
        field(self.patient_id.as_bytes());
        field(self.scene_id.as_bytes());
        field(self.episode_id.as_bytes());
        for t in &self.timestamps_ns {
            field(&t.to_le_bytes());
        }
        for v in self.states.iter().chain(&self.actions).flatten() {
            field(&v.to_le_bytes());
        }
        field(serde_json::to_string(&self.camera_info).unwrap_or_default().as_bytes());
        for png in images.color.iter() {
            field(png);
        }
        match &images.depth {
            Some(d) => d.iter().for_each(|p| field(p)),
            None => field(b"no depth"),
        }
        // The scene geometry by value, field by field (not its Debug text, which is no stable format).
        if let Some(s) = &self.scene {
            for m in &s.meshes {
                field(m.name.as_bytes());
                field(&m.positions_mm.iter().flatten().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
                field(&m.triangles.iter().flatten().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
                field(&m.rgba.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
            }
            match &s.camera_pose {
                Some(p) => {
                    field(&p.translation.iter().chain(&p.rotation).flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
                }
                None => field(b"no camera"),
            }
        }
        // Only when there is one, so the hash of an episode without stays what it was.
        if let Some(poses) = &self.camera_poses {
            field(b"camera poses");
            field(&poses.iter().flatten().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
        }
        h.finalize().to_hex().to_string()
    }
}

/// A recorded camera pose as the shard's seven values.
fn pose7(p: &surgforge_demos::messages::Pose) -> [f64; 7] {
    let (t, q) = (p.position, p.orientation);
    [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
}

/// Ids become file names: keep them portable.
pub(crate) fn is_safe_id(id: &str) -> bool {
    !id.is_empty()
        && !id.starts_with('.')
        && id.len() <= 200
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'_' || b == b'-')
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_what_write_episode_dir_writes() {
        use surgforge_demos::pixels::{DepthImage, RgbImage};
        use surgforge_demos::{Frame, SyncReport};
        let frames: Vec<Frame> = (0..3)
            .map(|i| Frame {
                timestamp_ns: i * 33_000_000,
                color: RgbImage { width: 2, height: 2, data: vec![i as u8; 12] },
                depth: Some(DepthImage { width: 2, height: 2, data: vec![1000 + i as u16; 4] }),
            })
            .collect();
        let states: Vec<ToolState> = (0..3).map(|i| ToolState([i as f32 * 0.1 + 1e-7; 16])).collect();
        let ep = Episode {
            id: "ep-1".into(),
            actions: surgforge_demos::episode::actions_from_states(&states),
            states,
            frames,
            camera_info: Some(CameraIntrinsics { width: 2, height: 2, ..Default::default() }),
            report: SyncReport::default(),
            camera_poses: None,
            buttons: Vec::new(),
            frame_clock: None,
        };
        let tmp = tempfile::tempdir().unwrap();
        let dir = surgforge_demos::write_episode_dir(&ep, tmp.path()).unwrap();
        let a = EpisodeInput::from_episode_dir("p1", "p1", &dir).unwrap();
        let b = EpisodeInput::from_episode("p1", "p1", &ep).unwrap();
        assert_eq!(a.states, b.states);
        assert_eq!(a.actions, b.actions);
        assert_eq!(a.timestamps_ns, b.timestamps_ns);
        assert_eq!(a.camera_info, b.camera_info);
        let (ia, ib) = (a.load_images().unwrap(), b.load_images().unwrap());
        assert_eq!(ia.color, ib.color);
        assert_eq!(ia.depth, ib.depth);
        assert_eq!(a.content_hash(&ia), b.content_hash(&ib));
        a.check().unwrap();
    }

    /// The dataset stage refuses kinematic-only episodes (no colour images), naming them.
    #[test]
    fn kinematic_only_episodes_are_refused() {
        let states = vec![ToolState([0.0; 16]); 2];
        let ep = Episode {
            id: "p1_study-3".into(),
            frames: (0..2)
                .map(|i| surgforge_demos::Frame {
                    timestamp_ns: i * 8_000_000,
                    color: surgforge_demos::RgbImage { width: 0, height: 0, data: Vec::new() },
                    depth: None,
                })
                .collect(),
            actions: states.clone(),
            states,
            camera_info: None,
            report: Default::default(),
            camera_poses: None,
            buttons: Vec::new(),
            frame_clock: Some("/camera/pose".into()),
        };
        let tmp = tempfile::tempdir().unwrap();
        let dir = surgforge_demos::write_episode_dir(&ep, tmp.path()).unwrap();
        let e = EpisodeInput::from_episode_dir("p1", "p1", &dir).unwrap_err().to_string();
        assert!(e.contains("p1_study-3 is kinematic-only") && e.contains("/camera/pose"), "{e}");
        let e = EpisodeInput::from_episode("p1", "p1", &ep).unwrap_err().to_string();
        assert!(e.contains("p1_study-3 is kinematic-only"), "{e}");
    }

    #[test]
    fn safe_ids() {
        assert!(!is_safe_id("../x") && !is_safe_id("") && is_safe_id("case_00001-2"));
    }
}
