//! The manifest: one TOML file that names the dataset, its labels, every stage's parameters and the
//! patients. Unknown keys are errors that name the key with its line and column.

use schemars::JsonSchema;
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use surgforge_ct::stage::CtParams;
use toml::Spanned;

/// A manifest that could not be used: the file, and where and what in it is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", file.display())]
pub struct ManifestError {
    pub file: PathBuf,
    pub message: String,
}

#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(
    title = "surgforge manifest",
    description = "A surgforge manifest (TOML), as parsed by pipeline/src/manifest.rs. Paths are relative to the manifest.",
    extend("$id" = "https://surgforge.invalid/schemas/manifest.schema.json")
)]
struct RawManifest {
    dataset: RawDataset,
    /// Organ name → label value, 1..=255 and each value once (KiTS: kidney 1, tumor 2, cyst 3).
    #[serde(default)]
    #[schemars(extend("additionalProperties" = {"type": "integer", "minimum": 1, "maximum": 255}))]
    labels: BTreeMap<String, u8>,
    /// Parsed to reject unknown stages and keys with their positions; the values come from the raw table.
    #[serde(default)]
    #[allow(dead_code)]
    #[schemars(description = "Each stage's parameters; every key has a default.")]
    stages: RawStages,
    #[serde(default)]
    patients: Vec<RawPatient>,
    #[serde(default)]
    patient_sets: Vec<RawPatientSet>,
    /// What `pipeline release` packages besides the dataset itself.
    #[serde(default)]
    release: Release,
}

/// `[release]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Release {
    /// Other forms of the data, each in a folder of the release: `lerobot` (a LeRobot v3.0 dataset).
    #[serde(default)]
    pub formats: Vec<ReleaseFormatName>,
    /// The LeRobot export's parameters (`images = "parquet"` or `"video"`, `depth`, `fps`, `task`, …).
    #[serde(default)]
    pub lerobot: surgforge_export::LeRobotParams,
}

/// A `[release] formats` entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ReleaseFormatName {
    Lerobot,
}

/// `[dataset]`.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "Dataset")]
struct RawDataset {
    /// Also the default output directory's name.
    #[schemars(with = "String", regex(pattern = ID_PATTERN))]
    name: Spanned<String>,
    /// Semantic version (MAJOR.MINOR.PATCH).
    #[schemars(with = "String", regex(pattern = surgforge_shard::manifest::SEMVER_PATTERN))]
    version: Spanned<String>,
    #[serde(default)]
    description: String,
    /// SPDX identifier of the dataset's license.
    #[serde(default)]
    license: String,
    /// The output root; default `build/<name>` beside the manifest.
    out: Option<String>,
}

/// `[stages.*]`: typed here only to reject unknown stages and keys with their positions; the values
/// that are merged and hashed come from the raw table.
#[derive(Debug, Default, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "Stages", description = "Each stage's parameters (`[stages.<stage>]`); every key has a default.")]
struct RawStages {
    #[allow(dead_code)]
    ct: Option<CtParams>,
    #[allow(dead_code)]
    segment: Option<surgforge_segment::SegmentParams>,
    #[allow(dead_code)]
    mesh: Option<surgforge_mesh::MeshParams>,
    #[allow(dead_code)]
    scene: Option<surgforge_scene::SceneParams>,
    #[allow(dead_code)]
    demos: Option<surgforge_demos::DemoParams>,
    #[allow(dead_code)]
    shard: Option<surgforge_shard::ShardParams>,
    #[allow(dead_code)]
    expert: Option<surgforge_expert::ExpertParams>,
    /// Present: a camera-guidance model is fitted over the dataset version (`<out>/guidance/<version>/`).
    #[allow(dead_code)]
    guidance: Option<surgforge_guidance::GuidanceParams>,
}

/// `[[patients]]`: one patient.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "Patient")]
struct RawPatient {
    #[schemars(with = "String", regex(pattern = ID_PATTERN))]
    id: Spanned<String>,
    /// The CT: a NIfTI-1 file (.nii, .nii.gz) or a DICOM series folder.
    #[schemars(with = "String")]
    ct: Spanned<String>,
    /// The label map on the CT's grid.
    #[schemars(with = "Option<String>")]
    labels: Option<Spanned<String>>,
    #[serde(default)]
    demos: RawDemos,
    /// Overrides of `[stages.<stage>]` for this patient, key by key.
    #[serde(default)]
    #[allow(dead_code)]
    stages: RawStages,
}

/// `demos = ["a.mcap", "bags/*"]`, or `demos = { paths = [...], synthetic = { episodes = N, seed = S } }`.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(untagged)]
#[schemars(rename = "Demos")]
enum RawDemos {
    Paths(Vec<String>),
    Spec(RawDemoSpec),
}

impl Default for RawDemos {
    fn default() -> Self {
        RawDemos::Paths(Vec::new())
    }
}

#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "DemoSpec")]
struct RawDemoSpec {
    /// Recordings: paths or globs.
    #[serde(default)]
    paths: Vec<String>,
    synthetic: Option<SyntheticDemos>,
}

/// Scripted-expert demonstrations to make for a patient as part of the run.
pub use surgforge_contract::SyntheticDemos;

/// `[[patient_sets]]`: one patient per CT a glob matches.
#[derive(Debug, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(rename = "PatientSet")]
struct RawPatientSet {
    /// CT files; the matches are sorted.
    #[schemars(with = "String")]
    glob: Spanned<String>,
    /// `{parent}` (the CT's folder name) or `{stem}` (its file name without .nii/.nii.gz), with any text
    /// around them.
    #[serde(default = "default_id_from")]
    id_from: String,
    /// The label map beside each CT: `{dir}` is the CT's folder, `{parent}` and `{stem}` as in id_from.
    labels: Option<String>,
    /// What to do with a CT whose `labels` file does not exist: `fail` (the default: the ct stage fails
    /// for it), `skip` (leave the case out of the manifest) or `unet` (no labels; the segment stage
    /// runs `method = "unet"` for it, with `[stages.segment] model`).
    #[serde(default)]
    without_labels: WithoutLabels,
    /// Each patient's demonstrations, as for `[[patients]]`; paths and globs are templates where `{id}`
    /// is the patient id and `{dir}`, `{parent}`, `{stem}` are as in `labels`.
    #[serde(default)]
    demos: RawDemos,
    /// Patient ids (as `id_from` gives them) to leave out.
    #[serde(default)]
    exclude: Vec<String>,
    /// Overrides of `[stages.<stage>]` for every patient of the set, key by key (a `[[patients]]`
    /// entry's own overrides are the way to change one patient).
    #[serde(default)]
    #[allow(dead_code)]
    stages: RawStages,
}

/// `without_labels` of a patient set.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
enum WithoutLabels {
    #[default]
    Fail,
    Skip,
    Unet,
}

fn default_id_from() -> String {
    "{parent}".to_string()
}

/// `[dataset]`.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub name: String,
    pub version: String,
    pub description: String,
    pub license: String,
}

/// One patient, with its inputs as absolute paths and its stage parameter overrides.
#[derive(Debug, Clone)]
pub struct Patient {
    pub id: String,
    pub ct: PathBuf,
    pub labels: Option<PathBuf>,
    pub demos: Vec<PathBuf>,
    /// Scripted-expert demonstrations to make (`demos = { synthetic = { ... } }`).
    pub synthetic: Option<SyntheticDemos>,
    /// Per-stage overrides of `[stages.<stage>]`, key by key.
    pub overrides: BTreeMap<String, toml::Table>,
    /// Where in the manifest the patient is defined ("line 12" or "patient_sets[0], line 30").
    pub origin: String,
}

/// A parsed, checked manifest.
#[derive(Debug, Clone)]
pub struct Manifest {
    pub path: PathBuf,
    /// blake3 of the manifest's bytes.
    pub hash: String,
    pub dataset: Dataset,
    pub labels: BTreeMap<String, u8>,
    /// `[stages.<stage>]` as written.
    pub stages: BTreeMap<String, toml::Table>,
    pub patients: Vec<Patient>,
    /// The output root: `dataset.out`, or `build/<name>` beside the manifest.
    pub out: PathBuf,
    /// `[release]`.
    pub release: Release,
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(before.len(), |n| before.len() - n - 1) + 1;
    (line, col)
}

impl Manifest {
    /// Reads and checks the manifest: syntax, keys, values, patient ids and paths (not the files).
    pub fn load(path: &Path) -> Result<Manifest, ManifestError> {
        let fail = |message: String| ManifestError { file: path.to_path_buf(), message };
        let text = std::fs::read_to_string(path).map_err(|e| fail(format!("cannot read: {e}")))?;
        let raw: RawManifest = toml::from_str(&text).map_err(|e| fail(e.to_string().trim_end().to_string()))?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| fail(e.to_string()))?;
        let at = |span: std::ops::Range<usize>| {
            let (l, c) = line_col(&text, span.start);
            format!("line {l}, column {c}")
        };
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let abs_base = std::path::absolute(&base).unwrap_or(base);
        let resolve = |p: &str| abs_base.join(p);

        let version = raw.dataset.version.get_ref();
        if semver::Version::parse(version).is_err() {
            return Err(fail(format!(
                "{}: key `dataset.version` = {version:?} is not a semantic version (MAJOR.MINOR.PATCH)",
                at(raw.dataset.version.span())
            )));
        }
        check_id(raw.dataset.name.get_ref())
            .map_err(|e| fail(format!("{}: key `dataset.name`: {e}", at(raw.dataset.name.span()))))?;
        let mut seen_values = BTreeMap::new();
        for (name, &value) in &raw.labels {
            if value == 0 {
                return Err(fail(format!("key `labels.{name}` = 0: 0 is the background")));
            }
            if let Some(other) = seen_values.insert(value, name) {
                return Err(fail(format!("keys `labels.{other}` and `labels.{name}` both have the value {value}")));
            }
        }

        let raw_stages = |t: Option<&toml::Value>| -> BTreeMap<String, toml::Table> {
            t.and_then(|v| v.as_table())
                .map(|t| t.iter().filter_map(|(k, v)| v.as_table().map(|t| (k.clone(), t.clone()))).collect())
                .unwrap_or_default()
        };
        let stages = raw_stages(table.get("stages"));
        let raw_patient_tables = table.get("patients").and_then(|v| v.as_array()).cloned().unwrap_or_default();

        let mut patients = Vec::new();
        let mut ids = BTreeSet::new();
        for (n, p) in raw.patients.iter().enumerate() {
            let id = p.id.get_ref().clone();
            check_id(&id).map_err(|e| fail(format!("{}: key `patients[{n}].id`: {e}", at(p.id.span()))))?;
            let overrides = raw_stages(raw_patient_tables.get(n).and_then(|t| t.get("stages")));
            patients.push(Patient {
                id,
                ct: resolve(p.ct.get_ref()),
                labels: p.labels.as_ref().map(|l| resolve(l.get_ref())),
                demos: expand_demos(
                    match &p.demos {
                        RawDemos::Paths(v) => v,
                        RawDemos::Spec(spec) => &spec.paths,
                    },
                    &resolve,
                )
                .map_err(|e| fail(format!("patients[{n}].demos: {e}")))?,
                synthetic: match &p.demos {
                    RawDemos::Spec(spec) => spec.synthetic,
                    RawDemos::Paths(_) => None,
                },
                overrides,
                origin: at(p.id.span()),
            });
        }
        let raw_set_tables = table.get("patient_sets").and_then(|v| v.as_array()).cloned().unwrap_or_default();
        for (n, set) in raw.patient_sets.iter().enumerate() {
            let pattern = resolve(set.glob.get_ref());
            let where_ = format!("patient_sets[{n}] ({})", at(set.glob.span()));
            let entries = glob::glob(&pattern.to_string_lossy())
                .map_err(|e| fail(format!("{where_}: key `glob` = {:?}: {e}", set.glob.get_ref())))?;
            let mut cts: Vec<PathBuf> = entries.filter_map(Result::ok).collect();
            cts.sort();
            let set_overrides = raw_stages(raw_set_tables.get(n).and_then(|t| t.get("stages")));
            let mut excluded: BTreeSet<&str> = set.exclude.iter().map(String::as_str).collect();
            for ct in cts {
                let id = expand(&set.id_from, &ct);
                check_id(&id)
                    .map_err(|e| fail(format!("{where_}: key `id_from` gives {id:?} for {}: {e}", ct.display())))?;
                if excluded.remove(id.as_str()) {
                    continue;
                }
                let mut overrides = set_overrides.clone();
                let labels = set.labels.as_ref().map(|l| {
                    let l = PathBuf::from(expand(l, &ct));
                    if l.is_absolute() { l } else { resolve(&l.to_string_lossy()) }
                });
                let labels = match labels {
                    Some(l) if !l.exists() && set.without_labels == WithoutLabels::Skip => continue,
                    Some(l) if !l.exists() && set.without_labels == WithoutLabels::Unet => {
                        overrides
                            .entry("segment".to_string())
                            .or_default()
                            .insert("method".into(), toml::Value::String("unet".into()));
                        None
                    }
                    other => other,
                };
                let demo_template = |t: &String| expand(&t.replace("{id}", &id), &ct);
                let (paths, synthetic) = match &set.demos {
                    RawDemos::Paths(v) => (v.iter().map(demo_template).collect::<Vec<_>>(), None),
                    RawDemos::Spec(spec) => (spec.paths.iter().map(demo_template).collect(), spec.synthetic),
                };
                patients.push(Patient {
                    demos: expand_demos(&paths, &resolve).map_err(|e| fail(format!("{where_}: demos of {id}: {e}")))?,
                    id,
                    labels,
                    ct,
                    synthetic,
                    overrides,
                    origin: where_.clone(),
                });
            }
            if let Some(id) = excluded.first() {
                return Err(fail(format!("{where_}: key `exclude` names {id:?}, which the glob does not give")));
            }
        }
        for p in &patients {
            if !ids.insert(p.id.clone()) {
                return Err(fail(format!("{}: patient id {:?} appears twice", p.origin, p.id)));
            }
        }
        let name = raw.dataset.name.into_inner();
        let out = match &raw.dataset.out {
            Some(o) => resolve(o),
            None => resolve(&format!("build/{name}")),
        };
        Ok(Manifest {
            path: path.to_path_buf(),
            hash: blake3::hash(text.as_bytes()).to_hex().to_string(),
            dataset: Dataset {
                name,
                version: raw.dataset.version.into_inner(),
                description: raw.dataset.description,
                license: raw.dataset.license,
            },
            labels: raw.labels,
            stages,
            patients,
            out,
            release: raw.release,
        })
    }

    /// The directory relative paths in the manifest are resolved against (absolute).
    pub fn base_dir(&self) -> PathBuf {
        let base = self.path.parent().unwrap_or(Path::new(".")).to_path_buf();
        std::path::absolute(&base).unwrap_or(base)
    }

    /// The parameters of `stage` for `patient`: `[stages.<stage>]` with the patient's overrides on top.
    pub fn stage_table(&self, stage: &str, patient: &Patient) -> toml::Table {
        let mut t = self.stages.get(stage).cloned().unwrap_or_default();
        if let Some(o) = patient.overrides.get(stage) {
            for (k, v) in o {
                t.insert(k.clone(), v.clone());
            }
        }
        t
    }
}

/// Demonstration paths, with globs expanded (sorted); a glob may match nothing (the demos stage then
/// warns that the patient has no demonstrations).
fn expand_demos(entries: &[String], resolve: &dyn Fn(&str) -> PathBuf) -> Result<Vec<PathBuf>, String> {
    let mut out = Vec::new();
    for entry in entries {
        let path = resolve(entry);
        let text = path.to_string_lossy();
        if text.contains(['*', '?', '[']) {
            let mut found: Vec<PathBuf> =
                glob::glob(&text).map_err(|e| format!("{entry:?}: {e}"))?.filter_map(Result::ok).collect();
            found.sort();
            out.extend(found);
        } else {
            out.push(path);
        }
    }
    Ok(out)
}

/// What [`check_id`] accepts, for the schema.
const ID_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9._-]*$";

/// The JSON Schema of a manifest as [`Manifest::load`] reads it, with the checks it makes beyond
/// serde's that a schema can say (ids, the version, label values): schemas/manifest.schema.json.
/// TOML has no null, so absent-able keys are just optional.
pub fn json_schema() -> schemars::Schema {
    schemars::generate::SchemaSettings::draft2020_12()
        .for_deserialize()
        .with_transform(schemars::transform::RecursiveTransform(drop_null))
        .into_generator()
        .into_root_schema_for::<RawManifest>()
}

/// `Option<T>`'s schema is T's or null's: keeps T's, and drops absent values from defaults.
fn drop_null(schema: &mut schemars::Schema) {
    use serde_json::Value;
    fn absent_keys_out(v: &mut Value) {
        match v {
            Value::Object(m) => {
                m.retain(|_, x| !x.is_null());
                m.values_mut().for_each(absent_keys_out);
            }
            Value::Array(a) => a.iter_mut().for_each(absent_keys_out),
            _ => {}
        }
    }
    let Some(obj) = schema.as_object_mut() else { return };
    match obj.get_mut("default") {
        Some(Value::Null) => _ = obj.remove("default"),
        Some(d) => absent_keys_out(d),
        None => {}
    }
    if let Some(Value::Array(types)) = obj.get_mut("type") {
        types.retain(|t| t != "null");
        if let [only] = types.as_slice() {
            let only = only.clone();
            obj.insert("type".into(), only);
        }
    }
    let null = serde_json::json!({"type": "null"});
    if let Some(Value::Array(any)) = obj.get("anyOf")
        && any.len() == 2
        && any.contains(&null)
        && let Some(Value::Object(other)) = any.iter().find(|s| **s != null).cloned()
    {
        obj.remove("anyOf");
        for (k, v) in other {
            obj.entry(k).or_insert(v);
        }
    }
}

/// Patient ids and dataset names become directory names: keep them portable.
fn check_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.starts_with('.') || !id.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b)) {
        return Err(format!("{id:?} must be non-empty, not start with '.', and use only A-Z a-z 0-9 . _ -"));
    }
    Ok(())
}

/// Fills `{parent}`, `{dir}` and `{stem}` from a CT path.
fn expand(template: &str, ct: &Path) -> String {
    let dir = ct.parent().unwrap_or(Path::new(""));
    let parent = dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = ct.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.trim_end_matches(".gz").trim_end_matches(".nii").to_string();
    template.replace("{parent}", &parent).replace("{dir}", &dir.to_string_lossy()).replace("{stem}", &stem)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<Manifest, ManifestError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.toml");
        std::fs::write(&p, text).unwrap();
        Manifest::load(&p)
    }

    const HEAD: &str = "[dataset]\nname = \"t\"\nversion = \"0.1.0\"\n";

    #[test]
    fn unknown_keys_name_key_line_and_column() {
        let e = load(&format!("{HEAD}[stages.ct]\nspacingg = [1.0, 1.0, 1.0]\n")).unwrap_err().to_string();
        assert!(e.contains("m.toml") && e.contains("line 5") && e.contains("spacingg"), "{e}");
        let e = load(&format!("{HEAD}[[patients]]\nid = \"a\"\nct = \"a.nii\"\ncolor = 1\n")).unwrap_err().to_string();
        assert!(e.contains("line 7") && e.contains("color"), "{e}");
        let e = load(&format!("{HEAD}[stages.nope]\n")).unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }

    #[test]
    fn overrides_merge_key_by_key() {
        let m = load(&format!(
            "{HEAD}[stages.ct]\nhu_clip = [-100, 100]\ngrid_tolerance_mm = 0.1\n[[patients]]\nid = \"a\"\nct = \"a.nii\"\n[patients.stages.ct]\nhu_clip = [-5, 5]\n"
        ))
        .unwrap();
        let t = m.stage_table("ct", &m.patients[0]);
        assert_eq!(t["hu_clip"].as_array().unwrap()[0].as_integer(), Some(-5));
        assert_eq!(t["grid_tolerance_mm"].as_float(), Some(0.1));
    }

    #[test]
    fn bad_values_are_named() {
        let e = load("[dataset]\nname = \"t\"\nversion = \"1.0\"\n").unwrap_err().to_string();
        assert!(e.contains("dataset.version") && e.contains("line 3"), "{e}");
        let e = load(&format!("{HEAD}[[patients]]\nid = \"a b\"\nct = \"a.nii\"\n")).unwrap_err().to_string();
        assert!(e.contains("patients[0].id"), "{e}");
        let e = load(&format!("{HEAD}[[patients]]\nid = \"a\"\nct = \"a\"\n[[patients]]\nid = \"a\"\nct = \"b\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("appears twice"), "{e}");
    }

    #[test]
    fn patient_sets_expand_sorted_with_ids_and_labels() {
        let dir = tempfile::tempdir().unwrap();
        for case in ["case_00002", "case_00001"] {
            std::fs::create_dir_all(dir.path().join("kits/dataset").join(case)).unwrap();
            std::fs::write(dir.path().join("kits/dataset").join(case).join("imaging.nii.gz"), b"x").unwrap();
        }
        let p = dir.path().join("m.toml");
        std::fs::write(
            &p,
            format!("{HEAD}[[patient_sets]]\nglob = \"kits/dataset/case_*/imaging.nii.gz\"\nid_from = \"{{parent}}\"\nlabels = \"{{dir}}/segmentation.nii.gz\"\n"),
        )
        .unwrap();
        let m = Manifest::load(&p).unwrap();
        let ids: Vec<_> = m.patients.iter().map(|p| p.id.as_str()).collect();
        assert_eq!(ids, ["case_00001", "case_00002"]);
        assert!(m.patients[0].labels.as_ref().unwrap().ends_with("case_00001/segmentation.nii.gz"));
    }

    #[test]
    fn patient_sets_carry_demos_overrides_exclusions_and_unlabelled_cases() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for case in ["case_00000", "case_00001", "case_00002", "case_00003"] {
            std::fs::create_dir_all(d.join("kits").join(case)).unwrap();
            std::fs::write(d.join("kits").join(case).join("imaging.nii.gz"), b"x").unwrap();
            std::fs::create_dir_all(d.join("rec").join(case)).unwrap();
            std::fs::write(d.join("rec").join(case).join("a.mcap"), b"x").unwrap();
        }
        for case in ["case_00000", "case_00001", "case_00002"] {
            std::fs::write(d.join("kits").join(case).join("segmentation.nii.gz"), b"x").unwrap();
        }
        let set = "[[patient_sets]]\nglob = \"kits/case_*/imaging.nii.gz\"\nlabels = \"{dir}/segmentation.nii.gz\"\n";
        let write = |extra: &str| {
            let p = d.join("m.toml");
            std::fs::write(&p, format!("{HEAD}{set}{extra}")).unwrap();
            Manifest::load(&p)
        };
        let m = write(
            "demos = [\"rec/{id}/*.mcap\"]\nexclude = [\"case_00001\"]\nwithout_labels = \"unet\"\n\
             [patient_sets.stages.mesh]\ndecimate_ratio = 0.3\n",
        )
        .unwrap();
        let ids: Vec<_> = m.patients.iter().map(|p| p.id.as_str()).collect();
        assert_eq!(ids, ["case_00000", "case_00002", "case_00003"]);
        assert!(m.patients[1].demos == [d.join("rec/case_00002/a.mcap")], "{:?}", m.patients[1].demos);
        assert_eq!(m.stage_table("mesh", &m.patients[0])["decimate_ratio"].as_float(), Some(0.3));
        let unlabelled = &m.patients[2];
        assert!(unlabelled.labels.is_none());
        assert_eq!(m.stage_table("segment", unlabelled)["method"].as_str(), Some("unet"));
        assert!(m.stage_table("segment", &m.patients[0]).get("method").is_none());

        let m = write("without_labels = \"skip\"\ndemos = { synthetic = { episodes = 2, seed = 5 } }\n").unwrap();
        assert_eq!(m.patients.len(), 3);
        assert_eq!(m.patients[0].synthetic.as_ref().map(|s| s.episodes), Some(2));
        let m = write("").unwrap();
        assert!(m.patients[3].labels.as_ref().is_some_and(|l| !l.exists()), "fail (the default) keeps the case");

        let e = write("exclude = [\"case_09999\"]\n").unwrap_err().to_string();
        assert!(e.contains("case_09999") && e.contains("exclude"), "{e}");
        let e = write("without_labels = \"maybe\"\n").unwrap_err().to_string();
        assert!(e.contains("maybe"), "{e}");
        let e = write("[patient_sets.stages.mesh]\ndecimate_ratioo = 0.3\n").unwrap_err().to_string();
        assert!(e.contains("decimate_ratioo"), "{e}");
    }
}
