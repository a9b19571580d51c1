//! The dataset stage: after the per-patient stages, every patient's episodes (the `demos` stage's
//! directories) and scenes → `<out>/dataset/<version>/`, through `surgforge_shard`. Runs under one
//! dataset lock; reuses unchanged shards of the previous (or same) version byte for byte, and does
//! nothing when its key (shard version, parameters, the dataset's description and every patient's
//! demos and scene keys) is unchanged.

use crate::manifest::Manifest;
use crate::store::{Lock, LockOutcome, PatientStore, write_atomic};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use surgforge_shard::{
    DatasetInfo, DatasetInputs, EpisodeInput, ExtraFile, Provenance, SceneGeometry, SceneMesh, ScenePose, ShardParams,
};

/// What the dataset stage did.
pub enum DatasetOutcome {
    UpToDate { dir: PathBuf, key: String },
    Written { summary: serde_json::Value, key: String, warnings: Vec<String> },
}

fn dataset_root(manifest: &Manifest) -> PathBuf {
    manifest.out.join("dataset")
}

/// The directory of the manifest's dataset version.
pub fn version_dir(manifest: &Manifest) -> PathBuf {
    dataset_root(manifest).join(&manifest.dataset.version)
}

/// The shard parameters of `[stages.shard]`.
pub fn shard_params(manifest: &Manifest) -> Result<ShardParams, String> {
    let table = manifest.stages.get("shard").cloned().unwrap_or_default();
    let p: ShardParams =
        table.try_into().map_err(|e: toml::de::Error| format!("[stages.shard]: {}", e.to_string().trim()))?;
    p.validate().map_err(|e| format!("[stages.shard]: {e}"))?;
    Ok(p)
}

/// Builds the dataset version from every manifest patient's committed `demos` and `scene` results.
pub fn build_dataset(manifest: &Manifest, wait: bool, force: bool) -> Result<DatasetOutcome, String> {
    let params = shard_params(manifest)?;
    let root = dataset_root(manifest);
    let lock_path = root.join(".lock");
    let _lock = match Lock::acquire(&lock_path, wait, |_| {}).map_err(|e| format!("{}: {e}", lock_path.display()))? {
        LockOutcome::Acquired(l) => l,
        LockOutcome::Busy(holder) => return Err(format!("the dataset is locked by {holder} (use --wait to wait)")),
    };
    let info = DatasetInfo {
        name: manifest.dataset.name.clone(),
        version: manifest.dataset.version.clone(),
        description: manifest.dataset.description.clone(),
        license: manifest.dataset.license.clone(),
        creators: Vec::new(),
        url: None,
    };
    let mut episodes = Vec::new();
    let mut extra_files = Vec::new();
    let mut warnings = Vec::new();
    let mut upstream = BTreeMap::new();
    let mut stage_parameters = BTreeMap::new();
    for patient in &manifest.patients {
        let store = PatientStore::new(&manifest.out, &patient.id);
        let (Some(demos), Some(scene)) = (store.record("demos"), store.record("scene")) else {
            warnings.push(format!("patient {}: no committed demos/scene results; left out of the dataset", patient.id));
            continue;
        };
        upstream.insert(patient.id.clone(), (demos.key.clone(), scene.key.clone()));
        for (stage, rec) in [("demos", &demos), ("scene", &scene)] {
            stage_parameters
                .entry(stage.to_string())
                .or_insert_with(BTreeMap::new)
                .insert(patient.id.clone(), rec.params.clone());
        }
        let scene_dir = store.stage_dir("scene");
        let geometry = Arc::new(scene_geometry(&scene_dir));
        let scene_id = format!("{}_base", patient.id);
        let list = demos.metrics["episodes"].as_array().cloned().unwrap_or_default();
        for ep in list {
            let Some(id) = ep["id"].as_str() else { continue };
            let dir = store.stage_dir("demos").join("episodes").join(id);
            let mut input = EpisodeInput::from_episode_dir(&patient.id, &scene_id, &dir).map_err(|e| e.to_string())?;
            input.scene = Some(geometry.clone());
            episodes.push(input);
        }
        for name in [
            "scene.json",
            "scene.scn",
            "kidney_target.obj",
            "tumor_target.obj",
            "kidney_target.stl",
            "tumor_target.stl",
        ] {
            let source = scene_dir.join(name);
            if source.exists() {
                extra_files.push(ExtraFile { dest: format!("scenes/{}/{name}", patient.id), source });
            }
        }
    }
    let key_doc = serde_json::json!({
        "shard_version": surgforge_shard::VERSION,
        "params": serde_json::to_value(&params).map_err(|e| e.to_string())?,
        "info": serde_json::to_value(&info).map_err(|e| e.to_string())?,
        "patients": upstream,
        "manifest_hash": manifest.hash,
    });
    let key = blake3::hash(key_doc.to_string().as_bytes()).to_hex().to_string();
    let dir = version_dir(manifest);
    let key_file = root.join(format!(".{}.key", manifest.dataset.version));
    if !force && dir.join("dataset.json").exists() && std::fs::read_to_string(&key_file).ok().as_deref() == Some(&key) {
        return Ok(DatasetOutcome::UpToDate { dir, key });
    }
    let mut stage_versions = BTreeMap::new();
    for s in crate::stages::all() {
        stage_versions.insert(s.name().to_string(), s.version());
    }
    stage_versions.insert(surgforge_shard::STAGE.to_string(), surgforge_shard::VERSION);
    let provenance = Provenance {
        manifest_hash: manifest.hash.clone(),
        code_version: env!("CARGO_PKG_VERSION").to_string(),
        stage_versions,
        stage_parameters: stage_parameters
            .into_iter()
            .map(|(k, v)| (k, serde_json::to_value(v).unwrap_or_default()))
            .collect(),
    };
    let prev = previous_version(&root, &manifest.dataset.version);
    let inputs = DatasetInputs { info, provenance, episodes, extra_files };
    let summary = surgforge_shard::write_dataset(&inputs, &params, prev.as_deref(), &dir).map_err(|e| e.to_string())?;
    write_atomic(&key_file, key.as_bytes()).map_err(|e| format!("{}: {e}", key_file.display()))?;
    let summary = serde_json::to_value(summary).map_err(|e| e.to_string())?;
    Ok(DatasetOutcome::Written { summary, key, warnings })
}

/// The version to reuse shards from: the same version when it exists, else the newest older one.
fn previous_version(root: &Path, version: &str) -> Option<PathBuf> {
    let same = root.join(version);
    if same.join("dataset.json").exists() {
        return Some(same);
    }
    let parse = |v: &str| -> Option<(u64, u64, u64)> {
        let mut it = v.split(['-', '+']).next()?.split('.').map(|p| p.parse().ok());
        Some((it.next()??, it.next()??, it.next()??))
    };
    let mine = parse(version)?;
    std::fs::read_dir(root)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let v = parse(&name)?;
            (v < mine && e.path().join("dataset.json").exists()).then_some((v, e.path()))
        })
        .max()
        .map(|(_, p)| p)
}

/// The kidney and tumour of a scene and its camera, for the episode MCAPs' SceneUpdate.
fn scene_geometry(scene_dir: &Path) -> SceneGeometry {
    let mut meshes = Vec::new();
    for (name, rgba) in [("kidney_target", [0.62, 0.25, 0.22, 1.0]), ("tumor_target", [0.85, 0.78, 0.45, 1.0])] {
        if let Ok(mesh) = surgforge_scene::read_ply(&scene_dir.join(format!("{name}.ply"))) {
            meshes.push(SceneMesh {
                name: name.trim_end_matches("_target").to_string(),
                positions_mm: mesh.vertices.iter().map(|v| [v[0] as f32, v[1] as f32, v[2] as f32]).collect(),
                triangles: mesh.triangles.clone(),
                rgba,
            });
        }
    }
    let camera_pose = std::fs::read(scene_dir.join("scene.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .and_then(|s| {
            let p = s["camera"]["position"].as_array()?;
            let q = s["camera"]["orientation_xyzw"].as_array()?;
            let f = |v: &serde_json::Value| v.as_f64();
            Some(ScenePose {
                translation_mm: [f(&p[0])?, f(&p[1])?, f(&p[2])?],
                rotation_xyzw: [f(&q[0])?, f(&q[1])?, f(&q[2])?, f(&q[3])?],
            })
        });
    SceneGeometry { meshes, camera_pose }
}
