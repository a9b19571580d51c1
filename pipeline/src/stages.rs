//! The stages the pipeline knows, behind one contract. Stage crates know nothing of the pipeline: each
//! exposes its name, VERSION, parameter struct and a run function, and this module adapts them.

use crate::manifest::{Manifest, Patient};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What a stage run is handed by the runner.
pub struct StageContext<'a> {
    pub manifest: &'a Manifest,
    pub patient: &'a Patient,
    /// The stage's resolved parameters (defaults, `[stages.<stage>]`, the patient's overrides).
    pub params: &'a serde_json::Value,
    /// Committed result directories of the stages this one depends on.
    pub upstream: BTreeMap<&'static str, PathBuf>,
    /// The empty directory to write into; it becomes the result when the run succeeds.
    pub out_dir: &'a Path,
}

/// The contract between the runner and a stage.
///
/// The runner resolves the parameters with [`Stage::params`], hashes the [`Stage::input_files`] and
/// the upstream keys into the run's key, and calls [`Stage::run`] only when no committed result has
/// that key. `run` writes only into `out_dir` and returns the record's metrics; an error aborts the
/// patient's remaining stages, and its text must name the file and what is wrong.
pub trait Stage: Sync {
    fn name(&self) -> &'static str;
    /// Bumped whenever the same inputs and parameters would give different bytes.
    fn version(&self) -> u32;
    /// The stages whose results this one reads, in the same patient.
    fn deps(&self) -> &'static [&'static str];
    /// Parses and checks the parameters, giving their canonical JSON with every default filled in.
    fn params(&self, table: &toml::Table, patient: &Patient) -> Result<serde_json::Value, String>;
    /// What of the resolved parameters goes into the key: all of them by default. A stage whose
    /// parameters name files that [`Stage::input_files`] lists leaves those paths out, so that moving
    /// the files does not rebuild it; their content is in the key.
    fn key_params(&self, params: &serde_json::Value) -> serde_json::Value {
        params.clone()
    }
    /// External files this stage reads for `patient` with the resolved `params` (name → path).
    fn input_files(&self, manifest: &Manifest, patient: &Patient, params: &serde_json::Value)
    -> Vec<(String, PathBuf)>;
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value>;
}

fn typed<T: serde::de::DeserializeOwned + serde::Serialize>(table: &toml::Table) -> Result<T, String> {
    table.clone().try_into::<T>().map_err(|e| e.to_string().trim().to_string())
}

/// `ct`: canonical RAS+ CT and labels.
pub struct CtStage;

impl Stage for CtStage {
    fn name(&self) -> &'static str {
        surgforge_ct::stage::NAME
    }
    fn version(&self) -> u32 {
        surgforge_ct::stage::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &[]
    }
    fn params(&self, table: &toml::Table, _patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_ct::stage::CtParams = typed(table)?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn input_files(
        &self,
        _manifest: &Manifest,
        patient: &Patient,
        _params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        let mut v = vec![("ct".to_string(), patient.ct.clone())];
        if let Some(l) = &patient.labels {
            v.push(("labels".to_string(), l.clone()));
        }
        v
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let params: surgforge_ct::stage::CtParams = serde_json::from_value(ctx.params.clone())?;
        let inputs = surgforge_ct::stage::CtInputs {
            ct: &ctx.patient.ct,
            labels: ctx.patient.labels.as_deref(),
            label_names: &ctx.manifest.labels,
        };
        Ok(surgforge_ct::stage::run(&inputs, &params, ctx.out_dir)?)
    }
}

/// `segment`: the label map every later stage meshes — the patient's provided labels, or the U-Net's
/// (with Dice and HD95 against the provided ones when both exist).
pub struct SegmentStage;

impl SegmentStage {
    fn model(manifest: &Manifest, params: &serde_json::Value) -> Option<PathBuf> {
        let p: surgforge_segment::SegmentParams = serde_json::from_value(params.clone()).ok()?;
        surgforge_segment::stage::model_path(&p, &manifest.base_dir()).ok().flatten()
    }
}

impl Stage for SegmentStage {
    fn name(&self) -> &'static str {
        surgforge_segment::stage::NAME
    }
    fn version(&self) -> u32 {
        surgforge_segment::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &["ct"]
    }
    fn params(&self, table: &toml::Table, _patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_segment::SegmentParams = typed(table)?;
        p.inference_options().map_err(|e| e.to_string())?;
        surgforge_segment::stage::model_path(&p, Path::new("")).map_err(|e| e.to_string())?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn key_params(&self, params: &serde_json::Value) -> serde_json::Value {
        let mut p = params.clone();
        if let Some(model) = p.get_mut("model")
            && !model.is_null()
        {
            // The model's files are inputs; where they live is not part of what is built.
            *model = serde_json::Value::Bool(true);
        }
        p
    }
    fn input_files(
        &self,
        manifest: &Manifest,
        _patient: &Patient,
        params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        let Some(model) = Self::model(manifest, params) else { return Vec::new() };
        surgforge_segment::stage::model_files(&model)
            .into_iter()
            .enumerate()
            .map(|(n, p)| (if n == 0 { "model".to_string() } else { "model weights".to_string() }, p))
            .collect()
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let params: surgforge_segment::SegmentParams = serde_json::from_value(ctx.params.clone())?;
        let model = Self::model(ctx.manifest, ctx.params);
        let inputs = surgforge_segment::stage::SegmentInputs {
            ct_dir: &ctx.upstream["ct"],
            model: model.as_deref(),
            label_names: &ctx.manifest.labels,
        };
        Ok(surgforge_segment::stage::run(&inputs, &params, ctx.out_dir)?)
    }
}

/// Reads a label map written by an upstream stage.
pub(crate) fn read_label_map(path: &Path) -> anyhow::Result<surgforge_ct::LabelMap> {
    surgforge_ct::nifti::read(path)?.to_labels().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// `mesh`: one closed surface per organ of the manifest's `[labels]`, from the segment stage's labels.
pub struct MeshStage;

impl Stage for MeshStage {
    fn name(&self) -> &'static str {
        surgforge_mesh::STAGE
    }
    fn version(&self) -> u32 {
        surgforge_mesh::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &["segment"]
    }
    fn params(&self, table: &toml::Table, _patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_mesh::MeshParams = typed(table)?;
        p.validate().map_err(|e| e.to_string())?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn input_files(
        &self,
        _manifest: &Manifest,
        _patient: &Patient,
        _params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        Vec::new()
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let params: surgforge_mesh::MeshParams = serde_json::from_value(ctx.params.clone())?;
        let labels_path = ctx.upstream["segment"].join(surgforge_segment::stage::LABELS_FILE);
        let labels = read_label_map(&labels_path)?;
        mesh_labels(&labels, &ctx.manifest.labels, &params, ctx.out_dir)
            .map_err(|e| anyhow::anyhow!("{}: {e}", labels_path.display()))
    }
}

/// Meshes every organ of `organs` found in `labels` into `out_dir/<organ>.<ext>`; organs absent from
/// the label map (or only specks) are noted in the metrics, and it is an error only when no organ at
/// all gives a mesh.
pub fn mesh_labels(
    labels: &surgforge_ct::LabelMap,
    organs: &BTreeMap<String, u8>,
    params: &surgforge_mesh::MeshParams,
    out_dir: &Path,
) -> Result<serde_json::Value, String> {
    use surgforge_mesh::MeshError;
    let mut meshes = serde_json::Map::new();
    let mut skipped = serde_json::Map::new();
    for (organ, &value) in organs {
        match surgforge_mesh::mesh_organ(labels, value, params) {
            Ok(m) => {
                let mut files = Vec::new();
                for &format in &params.formats {
                    let name = format!("{organ}.{}", format.extension());
                    surgforge_mesh::write_mesh(&out_dir.join(&name), &m.mesh, format).map_err(|e| e.to_string())?;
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

/// `scene`: the tumour-bearing kidney at the origin, tumour pose and cutting path, camera, tools,
/// materials, scene.json and a SOFA scene, from the ct stage's labels and the mesh stage's surfaces.
pub struct SceneStage;

impl Stage for SceneStage {
    fn name(&self) -> &'static str {
        surgforge_scene::NAME
    }
    fn version(&self) -> u32 {
        surgforge_scene::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &["segment", "mesh"]
    }
    fn params(&self, table: &toml::Table, _patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_scene::SceneParams = typed(table)?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn input_files(
        &self,
        _manifest: &Manifest,
        _patient: &Patient,
        _params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        Vec::new()
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let params: surgforge_scene::SceneParams = serde_json::from_value(ctx.params.clone())?;
        let labels = read_label_map(&ctx.upstream["segment"].join(surgforge_segment::stage::LABELS_FILE))?;
        let mut meshes = BTreeMap::new();
        for organ in ctx.manifest.labels.keys() {
            let path = ctx.upstream["mesh"].join(format!("{organ}.ply"));
            if path.exists() {
                meshes.insert(organ.clone(), surgforge_scene::read_ply(&path)?);
            }
        }
        surgforge_scene::build_scene(&labels, &meshes, &ctx.manifest.labels, &params, ctx.out_dir)
            .map_err(|e| anyhow::anyhow!("{}: {e}", ctx.upstream["mesh"].display()))
    }
}

/// `demos`: the patient's recordings (ROS 2 bags in MCAP, rosbag2 folders, ROS 1 bags, recording
/// folders, JIGSAWS trials) → episodes on the camera clock, one directory each under `episodes/`.
/// A recording that cannot be ingested is a warning naming it; the others go on.
pub struct DemosStage;

impl Stage for DemosStage {
    fn name(&self) -> &'static str {
        "demos"
    }
    fn version(&self) -> u32 {
        surgforge_demos::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &["expert"]
    }
    fn params(&self, table: &toml::Table, _patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_demos::DemoParams = typed(table)?;
        p.resolved_mapping()?;
        serde_json::to_value(p).map_err(|e| e.to_string())
    }
    fn input_files(
        &self,
        _manifest: &Manifest,
        patient: &Patient,
        _params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        patient.demos.iter().enumerate().map(|(n, p)| (format!("demo:{n:04}"), p.clone())).collect()
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let params: surgforge_demos::DemoParams = serde_json::from_value(ctx.params.clone())?;
        let episodes_dir = ctx.out_dir.join("episodes");
        std::fs::create_dir_all(&episodes_dir)?;
        let scene_id = format!("{}_base", ctx.patient.id);
        let mut episodes = Vec::new();
        let mut failed = Vec::new();
        let mut warnings = Vec::new();
        let mut sources = ctx.patient.demos.clone();
        sources.extend(synthetic_bags(&ctx.upstream["expert"])?);
        for source in &sources {
            // Straight into episodes/ (PNG encoding overlaps the reading), all or nothing per recording.
            let id = format!("{}_{}", ctx.patient.id, surgforge_demos::recording_id(source));
            match surgforge_demos::ingest_to_dir_as(source, &params, &episodes_dir, &id) {
                Ok(written) => {
                    for ep in written {
                        episodes.push(serde_json::json!({
                            "id": ep.id,
                            "source": source,
                            "scene_id": scene_id,
                            "frames": ep.timestamps_ns.len(),
                            "report": ep.report,
                        }));
                    }
                }
                // Writing our own output failed (disk full, ...): that is the stage failing, not the recording.
                Err(surgforge_demos::DemoError::Io { path, source: err }) if path.starts_with(&episodes_dir) => {
                    return Err(anyhow::Error::new(err).context(format!("writing {}", path.display())));
                }
                Err(e) => {
                    warnings.push(format!("recording not ingested: {e}"));
                    failed.push(serde_json::json!({ "source": source, "error": e.to_string() }));
                }
            }
        }
        if sources.is_empty() {
            warnings.push("no demonstrations listed for this patient (`demos` in the manifest)".to_string());
        }
        Ok(serde_json::json!({ "episodes": episodes, "failed": failed, "warnings": warnings }))
    }
}

/// The rosbag2 folders the expert stage wrote, sorted.
fn synthetic_bags(expert_dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let bags = expert_dir.join("bags");
    if !bags.exists() {
        return Ok(Vec::new());
    }
    let mut v: Vec<PathBuf> = std::fs::read_dir(&bags)?.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
    v.sort();
    Ok(v)
}

/// `expert`: scripted tumour-removal demonstrations of the patient's scene, rendered as RGB-D and
/// written as ROS 2 bags, when the manifest asks for them (`demos = { synthetic = { ... } }`);
/// otherwise it writes nothing.
pub struct ExpertStage;

impl Stage for ExpertStage {
    fn name(&self) -> &'static str {
        surgforge_expert::NAME
    }
    fn version(&self) -> u32 {
        surgforge_expert::VERSION
    }
    fn deps(&self) -> &'static [&'static str] {
        &["scene"]
    }
    fn params(&self, table: &toml::Table, patient: &Patient) -> Result<serde_json::Value, String> {
        let p: surgforge_expert::ExpertParams = typed(table)?;
        p.validate().map_err(|e| e.to_string())?;
        Ok(serde_json::json!({ "expert": p, "synthetic": patient.synthetic }))
    }
    fn input_files(
        &self,
        _manifest: &Manifest,
        _patient: &Patient,
        _params: &serde_json::Value,
    ) -> Vec<(String, PathBuf)> {
        Vec::new()
    }
    fn run(&self, ctx: &StageContext) -> anyhow::Result<serde_json::Value> {
        let Some(spec) = &ctx.patient.synthetic else {
            return Ok(serde_json::json!({ "episodes": [] }));
        };
        let params: surgforge_expert::ExpertParams = serde_json::from_value(ctx.params["expert"].clone())?;
        let bags = ctx.out_dir.join("bags");
        std::fs::create_dir_all(&bags)?;
        let made = surgforge_expert::synth_demos(&ctx.upstream["scene"], spec.episodes, spec.seed, &params, &bags)?;
        let episodes: Vec<serde_json::Value> = made
            .iter()
            .map(|e| serde_json::json!({ "id": e.id, "frames": e.frames, "messages": e.messages, "bytes": e.bytes }))
            .collect();
        Ok(serde_json::json!({ "episodes": episodes }))
    }
}

/// Every stage, in an order where each comes after its dependencies.
pub fn all() -> Vec<&'static dyn Stage> {
    vec![&CtStage, &SegmentStage, &MeshStage, &SceneStage, &ExpertStage, &DemosStage]
}

/// `name` and everything it depends on, in run order.
pub fn closure(name: &str) -> Option<Vec<&'static dyn Stage>> {
    let stages = all();
    stages.iter().find(|s| s.name() == name)?;
    let mut wanted = vec![name.to_string()];
    let mut i = 0;
    while i < wanted.len() {
        let s = stages.iter().find(|s| s.name() == wanted[i])?;
        for d in s.deps() {
            if !wanted.iter().any(|w| w == d) {
                wanted.push(d.to_string());
            }
        }
        i += 1;
    }
    Some(stages.into_iter().filter(|s| wanted.iter().any(|w| w == s.name())).collect())
}
