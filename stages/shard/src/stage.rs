//! The dataset stage (`shard`): after the patients, every included patient's episodes (the demos
//! stage's directories) and scene (the scene stage's directory) in; `dataset/<version>/` out through
//! [`write_dataset`], reusing the unchanged shards of the previous (or same) version byte for byte.
//!
//! Which scene files travel with the dataset follows the scene's own organ names (scene.json's
//! `kidney.organ` and `tumour.organ`), so renaming organs in `[labels]` keeps their meshes in the
//! dataset. A scene or episode that cannot be read fails the stage naming the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use surgforge_contract::{DatasetContext, DatasetStage, FileError, Metrics};
use surgforge_scene::SceneJson;

use crate::input::{EpisodeSource, PatientEpisodes};
use crate::manifest::LeftOut;
use crate::params::ShardParams;
use crate::{DatasetInfo, DatasetInputs, ExtraFile, Provenance, write_dataset};

/// The stage's name in manifests (`[stages.shard]`) and in the dataset's provenance.
pub const NAME: &str = "shard";
/// Bumped whenever the same inputs and parameters would give different bytes.
/// 2: an episode's content hash takes the scene geometry field by field instead of its Debug text
/// (which changed with the shared `Pose` type and is no stable format); dataset.json's `content_hash`
/// and `content_key` values change, every data file stays the same.
/// 3: the dataset is written patient by patient in bounded memory; the statistics' mean and std are
/// summed per patient and then in patient order (last digits change), and the version number in
/// every shard and MCAP follows.
/// 4: every shard field is nullable, as Hugging Face `datasets` declares its features (with `not
/// null` fields it ignored the `huggingface` metadata and gave images as plain dicts); same values.
pub const VERSION: u32 = 5;
/// The patient stages the dataset is made of.
pub const EPISODES_FROM: &str = surgforge_demos::NAME;
pub const SCENE_FROM: &str = surgforge_scene::NAME;

/// What [`write_dataset`] is handed, and where unchanged files may be reused from.
pub struct ShardInputs {
    pub dataset: DatasetInputs,
    pub previous: Option<PathBuf>,
}

/// The stage, for the pipeline's adapter.
pub struct ShardStage;

impl DatasetStage for ShardStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[EPISODES_FROM, SCENE_FROM];
    type Params = ShardParams;
    type Inputs = ShardInputs;
    type Error = FileError;

    fn params(table: surgforge_contract::toml::Table) -> Result<ShardParams, String> {
        let p: ShardParams =
            table.try_into().map_err(|e: surgforge_contract::toml::de::Error| e.to_string().trim().to_string())?;
        p.validate()?;
        Ok(p)
    }

    fn inputs(ctx: &DatasetContext, _params: &ShardParams) -> Result<ShardInputs, FileError> {
        let info = DatasetInfo {
            name: ctx.name.to_string(),
            version: ctx.version.to_string(),
            description: ctx.description.to_string(),
            license: ctx.license.to_string(),
            creators: Vec::new(),
            url: None,
        };
        let mut patients = Vec::new();
        let mut extra_files = Vec::new();
        let mut stage_parameters: BTreeMap<String, BTreeMap<String, serde_json::Value>> = BTreeMap::new();
        for patient in &ctx.patients {
            let (demos, scene) = (&patient.stages[EPISODES_FROM], &patient.stages[SCENE_FROM]);
            for (stage, committed) in [(EPISODES_FROM, demos), (SCENE_FROM, scene)] {
                stage_parameters
                    .entry(stage.to_string())
                    .or_default()
                    .insert(patient.id.clone(), committed.params.clone());
            }
            let doc = SceneJson::read(&scene.dir).map_err(|e| FileError::new(&e.path, e.problem))?;
            // Episodes and meshes are read while this patient's shard is written, not here.
            let episodes: Vec<(PathBuf, String)> =
                surgforge_demos::stage::committed_episodes(&demos.dir, &demos.metrics()?)?
                    .into_iter()
                    .map(|e| (e.dir, e.scene_id))
                    .collect();
            // The base scene and each variant the episodes show, copied into the version.
            let scene_id = |variant: Option<&str>| surgforge_demos::stage::scene_id(&patient.id, variant);
            let mut scene_dirs = BTreeMap::new();
            scene_dirs.insert(scene_id(None), scene.dir.clone());
            let variants = doc.variants.clone().unwrap_or_default();
            let mut copies = vec![(scene.dir.clone(), format!("scenes/{}", patient.id), doc)];
            for v in variants {
                let id = scene_id(Some(&v.scene_id));
                if !episodes.iter().any(|(_, s)| *s == id) {
                    continue;
                }
                let dir = scene.dir.join(&v.dir);
                let vdoc = SceneJson::read(&dir).map_err(|e| FileError::new(&e.path, e.problem))?;
                scene_dirs.insert(id, dir.clone());
                copies.push((dir, format!("scenes/{}/{}", patient.id, v.dir), vdoc));
            }
            for (_, s) in &episodes {
                if !scene_dirs.contains_key(s) {
                    return Err(FileError::new(
                        demos.dir.join("record.json"),
                        format!("an episode shows scene {s:?}, which the scene stage did not write"),
                    ));
                }
            }
            patients.push(PatientEpisodes {
                patient_id: patient.id.clone(),
                source: EpisodeSource::Dirs { episodes, scene_dirs },
            });
            for (dir, dest, doc) in &copies {
                for name in scene_files(doc) {
                    let source = dir.join(&name);
                    if !source.exists() {
                        return Err(FileError::new(&source, "listed by scene.json but missing"));
                    }
                    extra_files.push(ExtraFile { dest: format!("{dest}/{name}"), source });
                }
            }
        }
        let provenance = Provenance {
            manifest_hash: ctx.manifest_hash.to_string(),
            code_version: env!("CARGO_PKG_VERSION").to_string(),
            stage_versions: ctx.stage_versions.clone(),
            stage_parameters: stage_parameters
                .into_iter()
                .map(|(k, v)| (k, serde_json::to_value(v).unwrap_or_default()))
                .collect(),
        };
        Ok(ShardInputs {
            dataset: DatasetInputs {
                info,
                provenance,
                patients,
                extra_files,
                left_out: ctx
                    .left_out
                    .iter()
                    .map(|(patient, reason)| LeftOut { patient: patient.clone(), reason: reason.clone() })
                    .collect(),
            },
            previous: ctx.previous.clone(),
        })
    }

    fn run(inputs: &ShardInputs, params: &ShardParams, out_dir: &Path) -> Result<Metrics, FileError> {
        let summary = write_dataset(&inputs.dataset, params, inputs.previous.as_deref(), out_dir)
            .map_err(|e| FileError::new(out_dir, e))?;
        serde_json::to_value(summary).map_err(|e| FileError::new(out_dir, e))
    }
}

/// The scene files a dataset carries per patient: scene.json, the SOFA scene, and the simulated
/// kidney's and tumour's OBJ and STL, named after the scene's organs.
fn scene_files(doc: &SceneJson) -> Vec<String> {
    let mut names = vec![surgforge_scene::SCENE_FILE.to_string(), "scene.scn".to_string()];
    let (kidney, tumour) = (doc.kidney_target(), doc.tumour_target());
    for ext in ["obj", "stl"] {
        for stem in [&kidney, &tumour] {
            names.push(format!("{stem}.{ext}"));
        }
    }
    // The order the dataset has always listed them in: scene.json, scene.scn, kidney/tumour OBJ, STL.
    names
}
