//! The `demos` stage: the patient's recordings (ROS 2 bags in MCAP, rosbag2 folders, ROS 1 bags,
//! recording folders, JIGSAWS trials) and the expert stage's bags in; episodes on the camera clock
//! out, one directory each under `episodes/` (the layout [`crate::episode`] owns). A recording that
//! cannot be ingested is a warning naming it and the others go on; failing to write the stage's own
//! output fails the stage.

use std::path::{Path, PathBuf};

use surgforge_contract::{FileError, Metrics, Patient, Stage, Upstream};

use crate::error::DemoError;
use crate::ingest::ingest_to_dir_labelled;

/// `path` relative to `base` (`/`-separated, `..` where it leaves `base`), so that work files do
/// not depend on where the manifest and its data sit; `path` as it is when they share no prefix.
pub fn relative_label(path: &Path, base: &Path) -> String {
    let p: Vec<_> = path.components().collect();
    let b: Vec<_> = base.components().collect();
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    if common == 0 && !(p.is_empty() || b.is_empty()) {
        return path.display().to_string();
    }
    let mut parts: Vec<String> = vec!["..".to_string(); b.len() - common];
    parts.extend(p[common..].iter().map(|c| c.as_os_str().to_string_lossy().into_owned()));
    if parts.is_empty() { ".".to_string() } else { parts.join("/") }
}

/// The stage's name in manifests and the store.
pub const NAME: &str = "demos";
/// The demos stage's version: bump it whenever the same inputs would give different episodes.
/// 2: split episodes are numbered among the pieces kept (ids were `p-1`, `p-5` when a gap showed on
/// several streams).
/// 3: a folder with `meta/info.json` is read as a LeRobot v3.0 dataset, each episode a recording
/// (it was tried as a rosbag2 folder and refused); recordings are named by their path relative to
/// the manifest in the metrics and the episodes' reports (they were absolute).
pub const VERSION: u32 = 3;
/// The stage whose bags (when it made any) are ingested after the patient's own recordings.
pub const EXPERT_FROM: &str = "expert";
/// Where the expert stage writes its bags (one rosbag2 folder per episode) inside its directory.
pub const EXPERT_BAGS_DIR: &str = "bags";
/// Where its demonstrations of the scene's variants go: `variants/<variant id>/episode_NNN/`.
pub const EXPERT_VARIANTS_DIR: &str = "variants";
/// Where the episodes go inside the stage directory.
pub const EPISODES_DIR: &str = "episodes";

pub use crate::params::DemoParams;

/// What the stage reads: the recordings, in order (the patient's, then the expert's bags of the
/// scene, then the expert's bags of each variant).
pub struct DemosInputs {
    pub patient_id: String,
    pub sources: Vec<PathBuf>,
    /// The expert's demonstrations of the scene's variants: (variant id, its rosbag2 folders).
    pub variant_sources: Vec<(String, Vec<PathBuf>)>,
    /// The manifest's directory: recordings are recorded relative to it.
    pub base_dir: PathBuf,
}

/// The stage, for the pipeline's adapter.
pub struct DemosStage;

impl Stage for DemosStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[EXPERT_FROM];
    type Params = DemoParams;
    type Inputs = DemosInputs;
    type Error = FileError;

    fn check(params: &DemoParams) -> Result<(), String> {
        params.resolved_mapping().map(|_| ())
    }

    fn input_files(patient: &Patient, _params: &DemoParams) -> Vec<(String, PathBuf)> {
        patient.demos.iter().enumerate().map(|(n, p)| (format!("demo:{n:04}"), p.clone())).collect()
    }

    fn inputs(patient: &Patient, _params: &DemoParams, upstream: &Upstream) -> Result<DemosInputs, FileError> {
        let expert = upstream.dir(EXPERT_FROM).map_err(|e| FileError::new("", e))?;
        let mut sources = patient.demos.to_vec();
        sources.extend(expert_bags(&expert.join(EXPERT_BAGS_DIR)).map_err(|e| FileError::new(expert, e))?);
        let mut variant_sources = Vec::new();
        let variants = expert.join(EXPERT_VARIANTS_DIR);
        if variants.is_dir() {
            let mut names: Vec<String> = std::fs::read_dir(&variants)
                .map_err(|e| FileError::new(&variants, e))?
                .filter_map(|e| e.ok())
                .filter(|e| e.path().is_dir())
                .filter_map(|e| e.file_name().to_str().map(str::to_string))
                .collect();
            names.sort();
            for name in names {
                let dir = variants.join(&name);
                variant_sources.push((name, expert_bags(&dir).map_err(|e| FileError::new(&dir, e))?));
            }
        }
        Ok(DemosInputs {
            patient_id: patient.id.to_string(),
            sources,
            variant_sources,
            base_dir: patient.base_dir.to_path_buf(),
        })
    }

    fn run(inputs: &DemosInputs, params: &DemoParams, out_dir: &Path) -> Result<Metrics, FileError> {
        let episodes_dir = out_dir.join(EPISODES_DIR);
        std::fs::create_dir_all(&episodes_dir).map_err(|e| FileError::new(&episodes_dir, e))?;
        let base = scene_id(&inputs.patient_id, None);
        let mut episodes = Vec::new();
        let mut failed = Vec::new();
        let mut warnings = Vec::new();
        let all = inputs.sources.iter().map(|s| (s, base.clone(), format!("{}_", inputs.patient_id))).chain(
            inputs.variant_sources.iter().flat_map(|(variant, bags)| {
                bags.iter().map(move |s| {
                    (s, scene_id(&inputs.patient_id, Some(variant)), format!("{}_{variant}_", inputs.patient_id))
                })
            }),
        );
        for (source, scene_id, prefix) in all {
            // Straight into episodes/ (PNG encoding overlaps the reading), all or nothing per recording.
            let id = format!("{prefix}{}", crate::ingest::recording_id(source));
            let label = relative_label(source, &inputs.base_dir);
            match ingest_to_dir_labelled(source, params, &episodes_dir, &id, &label) {
                Ok(written) => {
                    for ep in written {
                        episodes.push(serde_json::json!({
                            "id": ep.id,
                            "source": label,
                            "scene_id": scene_id,
                            "frames": ep.timestamps_ns.len(),
                            "report": ep.report,
                        }));
                    }
                }
                // Writing our own output failed (disk full, ...): that is the stage failing, not the recording.
                Err(DemoError::Io { path, source: err }) if path.starts_with(&episodes_dir) => {
                    return Err(FileError::new(path, format!("cannot write: {err}")));
                }
                Err(e) => {
                    let e = e.to_string().replace(&source.display().to_string(), &label);
                    warnings.push(format!("recording not ingested: {e}"));
                    failed.push(serde_json::json!({ "source": label, "error": e }));
                }
            }
        }
        if inputs.sources.is_empty() && inputs.variant_sources.is_empty() {
            warnings.push("no demonstrations listed for this patient (`demos` in the manifest)".to_string());
        }
        Ok(serde_json::json!({ "episodes": episodes, "failed": failed, "warnings": warnings }))
    }
}

/// The dataset's id of a patient's scene: `<patient>_base`, or `<patient>_<variant>` for one of
/// its variants (scene.json `variants[].scene_id`).
pub fn scene_id(patient: &str, variant: Option<&str>) -> String {
    format!("{patient}_{}", variant.unwrap_or("base"))
}

/// An episode a committed demos stage lists.
#[derive(Debug, Clone, PartialEq)]
pub struct CommittedEpisode {
    pub id: String,
    pub dir: PathBuf,
    /// `<patient>_base`, or `<patient>_<variant>` for the expert's demonstrations of a variant.
    pub scene_id: String,
}

/// The episodes a committed demos stage lists in its metrics, in order, with their directories
/// and scenes.
pub fn committed_episodes(demos_dir: &Path, metrics: &Metrics) -> Result<Vec<CommittedEpisode>, FileError> {
    let record = demos_dir.join("record.json");
    let list =
        metrics["episodes"].as_array().ok_or_else(|| FileError::new(&record, "metrics have no `episodes` list"))?;
    let mut out = Vec::with_capacity(list.len());
    for (i, ep) in list.iter().enumerate() {
        let id = ep["id"].as_str().ok_or_else(|| FileError::new(&record, format!("episodes[{i}] has no id")))?;
        let scene_id =
            ep["scene_id"].as_str().ok_or_else(|| FileError::new(&record, format!("episodes[{i}] has no scene_id")))?;
        out.push(CommittedEpisode {
            id: id.to_string(),
            dir: demos_dir.join(EPISODES_DIR).join(id),
            scene_id: scene_id.to_string(),
        });
    }
    Ok(out)
}

/// The rosbag2 folders in `bags` (the expert stage's `bags/` or `variants/<id>/`), sorted.
fn expert_bags(bags: &Path) -> std::io::Result<Vec<PathBuf>> {
    if !bags.exists() {
        return Ok(Vec::new());
    }
    let mut v = Vec::new();
    for entry in std::fs::read_dir(bags)? {
        let path = entry?.path();
        if path.is_dir() {
            v.push(path);
        }
    }
    v.sort();
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::relative_label;
    use std::path::Path;

    #[test]
    fn labels_are_relative_to_the_manifest() {
        let l = |p: &str, b: &str| relative_label(Path::new(p), Path::new(b));
        assert_eq!(l("/d/m/../sample-data/demos/a.mcap", "/d/m"), "../sample-data/demos/a.mcap");
        assert_eq!(l("/d/sample-data/demos/a.mcap", "/d/m"), "../sample-data/demos/a.mcap");
        assert_eq!(l("/d/m/bags/b", "/d/m"), "bags/b");
        assert_eq!(l("manifests/../build/x", "manifests"), "../build/x");
        assert_eq!(l("/elsewhere/x", "manifests"), "/elsewhere/x");
    }
}
