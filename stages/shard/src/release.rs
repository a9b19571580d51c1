//! [`release`]: a dataset version → `releases/<name>-<version>/`, what a user downloads: the data,
//! dataset.json, a README.md dataset card, croissant.json (Croissant 1.1 with the RAI fields that
//! apply) and SHA256SUMS. Immutable: an existing release of the same version is left alone when
//! identical and refused when different.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::error::{Result, ShardError, io_err};
use crate::input::sha256_hex;
use crate::manifest::DatasetManifest;
use crate::write::{sha256sums, write_file};

/// What [`release`] did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReleaseSummary {
    pub dir: PathBuf,
    pub name: String,
    pub version: String,
    pub files: u64,
    pub bytes: u64,
    /// The same release was already there (nothing written).
    pub unchanged: bool,
}

/// Methods the dataset's stages follow, cited in the card and croissant.json.
pub const CITATIONS: &[&str] = &[
    "Heller N. et al. The KiTS21 Challenge: Automatic segmentation of kidneys, renal tumors, and renal cysts in corticomedullary-phase CT. arXiv:2307.01984 (2023). (KiTS23 label convention)",
    "Ronneberger O., Fischer P., Brox T. U-Net: Convolutional Networks for Biomedical Image Segmentation. MICCAI 2015.",
    "Lorensen W. E., Cline H. E. Marching cubes: A high resolution 3D surface construction algorithm. SIGGRAPH 1987.",
    "Taubin G. A signal processing approach to fair surface design. SIGGRAPH 1995.",
    "Garland M., Heckbert P. S. Surface simplification using quadric error metrics. SIGGRAPH 1997.",
    "Akhtar M. et al. Croissant: A Metadata Format for ML-Ready Datasets. NeurIPS 2024 Datasets and Benchmarks.",
];

/// Replaces `dest` by `tmp` with renames (the old one is removed afterwards).
pub(crate) fn replace_dir(tmp: &Path, dest: &Path) -> Result<()> {
    if dest.exists() {
        let base = dest.file_name().and_then(|s| s.to_str()).unwrap_or("dir");
        let old = dest.with_file_name(format!(".{base}.old-{}", std::process::id()));
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        std::fs::rename(dest, &old).map_err(io_err(dest))?;
        std::fs::rename(tmp, dest).map_err(io_err(dest))?;
        std::fs::remove_dir_all(&old).map_err(io_err(&old))
    } else {
        std::fs::rename(tmp, dest).map_err(io_err(dest))
    }
}

pub(crate) fn read_manifest(dir: &Path) -> Result<(Vec<u8>, DatasetManifest)> {
    let p = dir.join("dataset.json");
    let bytes = std::fs::read(&p).map_err(io_err(&p))?;
    let m = serde_json::from_slice(&bytes).map_err(|e| ShardError::Json { path: p.clone(), reason: e.to_string() })?;
    Ok((bytes, m))
}

fn spdx_url(id: &str) -> String {
    if id.is_empty() { "https://spdx.org/licenses/".into() } else { format!("https://spdx.org/licenses/{id}.html") }
}

/// The Croissant 1.1 JSON-LD @context (as mlcroissant 1.1 writes it).
fn croissant_context() -> Value {
    json!({
        "@language": "en", "@vocab": "https://schema.org/", "arrayShape": "cr:arrayShape", "citeAs": "cr:citeAs",
        "column": "cr:column", "conformsTo": "dct:conformsTo", "containedIn": "cr:containedIn",
        "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
        "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
        "dct": "http://purl.org/dc/terms/", "description": {"@container": "@language"},
        "equivalentProperty": "cr:equivalentProperty", "examples": {"@id": "cr:examples", "@type": "@json"},
        "extract": "cr:extract", "field": "cr:field", "fileProperty": "cr:fileProperty",
        "fileObject": "cr:fileObject", "fileSet": "cr:fileSet", "format": "cr:format", "includes": "cr:includes",
        "isArray": "cr:isArray", "isLiveDataset": "cr:isLiveDataset", "jsonPath": "cr:jsonPath", "key": "cr:key",
        "md5": "cr:md5", "name": {"@container": "@language"}, "parentField": "cr:parentField", "path": "cr:path",
        "recordSet": "cr:recordSet", "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated",
        "replace": "cr:replace", "samplingRate": "cr:samplingRate", "sc": "https://schema.org/",
        "separator": "cr:separator", "source": "cr:source", "subField": "cr:subField", "transform": "cr:transform"
    })
}

/// croissant.json of a release whose dataset.json is `m` (its own sha256 `dj_sha`).
pub fn croissant(m: &DatasetManifest, dj_sha: &str) -> Value {
    let mut dist = vec![json!({
        "@type": "cr:FileObject", "@id": "dataset.json", "name": "dataset.json",
        "description": "Dataset manifest: provenance, features, splits, stats, files, episode index.",
        "contentUrl": "dataset.json", "encodingFormat": "application/json", "sha256": dj_sha,
    })];
    for f in m.files.iter().filter(|f| f.kind == "parquet") {
        dist.push(json!({
            "@type": "cr:FileObject", "@id": f.path, "name": f.path, "contentUrl": f.path,
            "contentSize": format!("{} B", f.size), "encodingFormat": "application/x-parquet", "sha256": f.sha256,
        }));
    }
    dist.push(json!({
        "@type": "cr:FileSet", "@id": "parquet-shards", "name": "parquet-shards",
        "description": "One shard per patient: every synchronised frame of its episodes.",
        "encodingFormat": "application/x-parquet", "includes": "data/*/*.parquet",
    }));
    if m.files.iter().any(|f| f.kind == "mcap") {
        dist.push(json!({
            "@type": "cr:FileSet", "@id": "mcap-episodes", "name": "mcap-episodes",
            "description": "One MCAP per episode (Foxglove protobuf schemas) for Foxglove and Rerun.",
            "encodingFormat": "application/octet-stream", "includes": "mcap/*/*.mcap",
        }));
    }
    let fields: Vec<Value> = m
        .features
        .iter()
        .map(|f| {
            let dt = match f.dtype.as_str() {
                "int64" => "sc:Integer",
                "float32" | "float64" => "sc:Float",
                "image" => "sc:ImageObject",
                _ => "sc:Text",
            };
            let mut v = json!({
                "@type": "cr:Field", "@id": format!("frames/{}", f.name), "name": f.name,
                "description": match &f.unit { Some(u) => format!("{} [{u}]", f.description), None => f.description.clone() },
                "dataType": dt,
                "source": {"fileSet": {"@id": "parquet-shards"}, "extract": {"column": f.name}},
            });
            if f.dtype != "image" && f.shape != [1] {
                v["isArray"] = json!(true);
                v["arrayShape"] = json!(f.shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(","));
            }
            v
        })
        .collect();
    let mut c = json!({
        "@context": croissant_context(),
        "@type": "sc:Dataset",
        "conformsTo": "http://mlcommons.org/croissant/1.1",
        "name": m.name,
        "description": if m.description.is_empty() { format!("{} {}: surgical-robot imitation-learning frames", m.name, m.version) } else { m.description.clone() },
        "version": m.version,
        "license": spdx_url(&m.license),
        "citeAs": CITATIONS.join("\n"),
        "keywords": ["surgical robotics", "imitation learning", "RGB-D", "CT", "kidney"],
        "creator": m.creators.iter().map(|c| json!({"@type": "sc:Person", "name": c})).collect::<Vec<_>>(),
        "isLiveDataset": false,
        "distribution": dist,
        "recordSet": [{
            "@type": "cr:RecordSet", "@id": "frames", "name": "frames",
            "description": "One record per synchronised camera frame.",
            "key": {"@id": "frames/index"},
            "field": fields,
        }],
        "rai:dataCollection": "Per patient: CT volume (NIfTI/DICOM) → organ segmentation → meshes → simulation scene → demonstrations (recorded ROS bags or a scripted expert) synchronised onto the camera clock; frames sharded by patient.",
        "rai:dataCollectionType": ["Simulation", "Secondary data analysis (public CT scans)"],
        "rai:dataPreprocessingProtocol": format!("Tool states interpolated onto camera timestamps; actions are the next frame's state; images stored as PNG without re-encoding. Stage parameters: {}", serde_json::to_string(&m.provenance.stage_parameters).unwrap_or_default()),
        "rai:dataUseCases": "Training and evaluating imitation-learning policies for robotic kidney surgery in simulation. Not for clinical decisions.",
        "rai:dataLimitations": "Simulated scenes built from CT anatomy; tissue behaviour, lighting and tool dynamics are those of the simulator. Few patients make the test split small.",
        "rai:dataBiases": "Anatomy reflects the source CT cohort (e.g. KiTS23 patients); scripted demonstrations reflect one expert strategy.",
        "rai:personalSensitiveInformation": "Derived from de-identified CT scans; no images of people, names or dates are included. Patient ids are the source dataset's case ids.",
        "rai:hasSyntheticData": true,
        "rai:dataReleaseMaintenancePlan": "Versions are immutable; a change is a new semver version with a new release directory and `pipeline diff` between them.",
    });
    if let Some(u) = &m.url {
        c["url"] = json!(u);
    }
    c
}

fn stats_table(m: &DatasetManifest) -> String {
    let mut s = String::new();
    let names =
        m.features.iter().find(|f| f.name == "observation.state").and_then(|f| f.names.clone()).unwrap_or_default();
    for feat in ["observation.state", "action"] {
        let Some(st) = m.stats.get(feat) else { continue };
        s += &format!(
            "\n`{feat}` ({} frames)\n\n| element | min | max | mean | std | q01 | q99 |\n|---|---|---|---|---|---|---|\n",
            st.count
        );
        for i in 0..st.min.len() {
            s += &format!(
                "| {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
                names.get(i).map_or("?", String::as_str),
                st.min[i],
                st.max[i],
                st.mean[i],
                st.std[i],
                st.q01[i],
                st.q99[i]
            );
        }
    }
    s
}

/// The README.md dataset card.
pub fn dataset_card(m: &DatasetManifest) -> String {
    let mut s = format!("# {} {}\n\n", m.name, m.version);
    s += &format!(
        "{}\n\n",
        if m.description.is_empty() { "Surgical-robot imitation-learning dataset." } else { &m.description }
    );
    s += &format!(
        "- {} patients, {} episodes, {} frames (synchronised RGB-D + 16-value tool state + action)\n- license: {}\n- made by surgforge (code {}; manifest {}; shard format {}, dataset.json schema {})\n\n",
        m.totals.patients,
        m.totals.episodes,
        m.totals.frames,
        if m.license.is_empty() { "unspecified" } else { &m.license },
        m.provenance.code_version,
        m.provenance.manifest_hash,
        m.shard_version,
        m.schema_version
    );
    s += "## Contents\n\n```text\ndata/<split>/<patient>.parquet   one shard per patient, one row per frame\nmcap/<patient>/<episode>.mcap   one MCAP per episode (Foxglove protobuf schemas)\ndataset.json                    manifest: provenance, features, splits, stats, files, episodes\nmeta/{splits,stats,episodes}.json\ncroissant.json                  Croissant 1.1 metadata (with RAI fields)\nSHA256SUMS                      `sha256sum -c SHA256SUMS`\n```\n\n";
    s += "## Features\n\n| column | dtype | shape | unit | description |\n|---|---|---|---|---|\n";
    for f in &m.features {
        s += &format!(
            "| `{}` | {} | {:?} | {} | {} |\n",
            f.name,
            f.dtype,
            f.shape,
            f.unit.as_deref().unwrap_or(""),
            f.description
        );
    }
    s += "\nImages are Hugging Face `Image` structs (`bytes`, `path`) holding PNG bytes; depth is a 16-bit PNG in millimetres (0 = no return).\n\n## Splits (patient-level)\n\n";
    s += &format!("{} (seed {}).\n\n| split | patients | frames |\n|---|---|---|\n", m.splits.method, m.splits.seed);
    for (name, ps) in &m.splits.patients {
        s += &format!("| {name} | {} | {} |\n", ps.join(", "), m.totals.frames_per_split.get(name).unwrap_or(&0));
    }
    s += "\n## Statistics\n";
    s += &stats_table(m);
    s += "\n## How it was made\n\nCT → segmentation (U-Net or provided labels) → organ meshes (marching cubes, smoothing, decimation) → simulation scene → demonstrations synchronised on the camera clock → shards. Stage versions and parameters:\n\n```json\n";
    s += &serde_json::to_string_pretty(&json!({"stage_versions": m.provenance.stage_versions, "stage_parameters": m.provenance.stage_parameters, "shard": m.parameters})).unwrap_or_default();
    s += "\n```\n\n## Loading\n\n```python\nimport pyarrow.dataset as ds\nframes = ds.dataset(\"data\", format=\"parquet\").to_table()\n# or: datasets.load_dataset(\"parquet\", data_files={\"train\": \"data/train/*.parquet\", \"test\": \"data/test/*.parquet\"})\n```\n\nOpen any `mcap/<patient>/<episode>.mcap` in Foxglove or Rerun.\n\n## Citations\n\n";
    for c in CITATIONS {
        s += &format!("- {c}\n");
    }
    s
}

/// Writes `releases_dir/<name>-<version>/` from the dataset version in `dataset_dir` (which must
/// verify clean). Refuses, with [`ShardError::ReleaseExists`], to replace a release of the same
/// version with different content; an identical one is left as it is.
pub fn release(dataset_dir: &Path, releases_dir: &Path) -> Result<ReleaseSummary> {
    let problems = crate::verify::verify(dataset_dir);
    if !problems.is_empty() {
        let list: Vec<String> = problems.iter().take(5).map(|p| p.to_string()).collect();
        return Err(ShardError::Json {
            path: dataset_dir.to_path_buf(),
            reason: format!("dataset does not verify ({} problems): {}", problems.len(), list.join("; ")),
        });
    }
    let (dj, m) = read_manifest(dataset_dir)?;
    let name = format!("{}-{}", m.name, m.version);
    if !crate::input::is_safe_id(&name) {
        return Err(ShardError::Params(format!("release name {name:?} is not a safe directory name")));
    }
    std::fs::create_dir_all(releases_dir).map_err(io_err(releases_dir))?;
    let dest = releases_dir.join(&name);
    let tmp = releases_dir.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    let result = (|| -> Result<(String, u64, u64)> {
        let mut sums = vec![];
        let mut bytes_total = 0u64;
        for f in &m.files {
            let src = dataset_dir.join(&f.path);
            let bytes = std::fs::read(&src).map_err(io_err(&src))?;
            write_file(&tmp.join(&f.path), &bytes)?;
            sums.push((f.path.clone(), f.sha256.clone()));
            bytes_total += bytes.len() as u64;
        }
        let dj_sha = sha256_hex(&dj);
        write_file(&tmp.join("dataset.json"), &dj)?;
        sums.push(("dataset.json".into(), dj_sha.clone()));
        let card = dataset_card(&m);
        write_file(&tmp.join("README.md"), card.as_bytes())?;
        sums.push(("README.md".into(), sha256_hex(card.as_bytes())));
        let cr = crate::manifest::to_json_bytes(&croissant(&m, &dj_sha));
        write_file(&tmp.join("croissant.json"), &cr)?;
        sums.push(("croissant.json".into(), sha256_hex(&cr)));
        bytes_total += (dj.len() + card.len() + cr.len()) as u64;
        let n = sums.len() as u64;
        let text = sha256sums(sums);
        write_file(&tmp.join("SHA256SUMS"), text.as_bytes())?;
        Ok((text, n, bytes_total))
    })();
    let (text, files, bytes) = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    let summary = |unchanged| ReleaseSummary {
        dir: dest.clone(),
        name: m.name.clone(),
        version: m.version.clone(),
        files,
        bytes,
        unchanged,
    };
    if dest.exists() {
        let _ = std::fs::remove_dir_all(&tmp);
        let existing = std::fs::read_to_string(dest.join("SHA256SUMS")).unwrap_or_default();
        if existing != text {
            return Err(ShardError::ReleaseExists { path: dest.clone(), reason: "SHA256SUMS differ".into() });
        }
        let problems = crate::verify::verify(&dest);
        if !problems.is_empty() {
            return Err(ShardError::ReleaseExists {
                path: dest.clone(),
                reason: format!("the existing release does not verify: {}", problems[0]),
            });
        }
        return Ok(summary(true));
    }
    std::fs::rename(&tmp, &dest).map_err(io_err(&dest))?;
    Ok(summary(false))
}
