//! [`release`]: a dataset version → `releases/<name>-<version>/`, what a user downloads: the data,
//! dataset.json, a README.md dataset card, croissant.json (Croissant 1.1 with the RAI fields that
//! apply) and SHA256SUMS. Immutable: an existing release of the same version is left alone when
//! identical and refused when different.

use std::path::{Path, PathBuf};

use serde_json::json;

pub use crate::croissant::{CITATIONS, croissant};
use crate::error::{Result, ShardError, io_err};
use crate::files::{read_manifest, sha256sums, walk, write_file};
use crate::input::sha256_hex;
use crate::manifest::DatasetManifest;
use crate::verify::verify;

/// Another format of the same data that a release carries in a folder of its own (LeRobot v3.0:
/// `surgforge-export`). Its files are listed in SHA256SUMS like every other, so `verify` checks them.
pub trait ReleaseFormat: Sync {
    /// The folder inside the release (a safe name, e.g. `lerobot`).
    fn dir(&self) -> &str;
    /// Writes the format of the (verified) dataset version in `dataset_dir` into the empty folder
    /// `dest`. Must be a function of the dataset's bytes and its own parameters, so that a release
    /// stays reproducible.
    fn write(&self, dataset_dir: &Path, dest: &Path) -> std::result::Result<(), String>;
    /// A section for the dataset card (Markdown, starting with a `## ` heading).
    fn card(&self) -> String;
}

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
    if !m.left_out.is_empty() {
        s += "## Patients left out\n\nThis version was built without these patients of its manifest:\n\n| patient | why |\n|---|---|\n";
        for l in &m.left_out {
            s += &format!("| {} | {} |\n", l.patient, l.reason.replace('|', "\\|").replace('\n', " "));
        }
        s += "\n";
    }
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
/// version with different content; an identical one is left as it is. A version built without some
/// of its manifest's patients (dataset.json `left_out`) is refused with
/// [`ShardError::PatientsLeftOut`] unless `allow_missing`.
///
/// `formats` add other forms of the data, each in its folder (see [`ReleaseFormat`]).
pub fn release(
    dataset_dir: &Path,
    releases_dir: &Path,
    allow_missing: bool,
    formats: &[&dyn ReleaseFormat],
) -> Result<ReleaseSummary> {
    let problems = verify(dataset_dir);
    if !problems.is_empty() {
        let list: Vec<String> = problems.iter().take(5).map(|p| p.to_string()).collect();
        return Err(ShardError::Json {
            path: dataset_dir.to_path_buf(),
            reason: format!("dataset does not verify ({} problems): {}", problems.len(), list.join("; ")),
        });
    }
    let (dj, m) = read_manifest(dataset_dir)?;
    if !m.left_out.is_empty() && !allow_missing {
        return Err(ShardError::PatientsLeftOut {
            path: dataset_dir.join("dataset.json"),
            patients: m.left_out.iter().map(|l| format!("{} ({})", l.patient, l.reason)).collect(),
        });
    }
    let name = format!("{}-{}", m.name, m.version);
    if !crate::input::is_safe_id(&name) {
        return Err(ShardError::Params(format!("release name {name:?} is not a safe directory name")));
    }
    std::fs::create_dir_all(releases_dir).map_err(io_err(releases_dir))?;
    let dest = releases_dir.join(&name);
    let tmp = crate::files::fresh_tmp(releases_dir, &name)?;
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
        for fmt in formats {
            if !crate::input::is_safe_id(fmt.dir())
                || m.files.iter().any(|f| f.path.split('/').next() == Some(fmt.dir()))
            {
                return Err(ShardError::Params(format!(
                    "release format folder {:?} is not a free, safe name",
                    fmt.dir()
                )));
            }
            let dest = tmp.join(fmt.dir());
            std::fs::create_dir_all(&dest).map_err(io_err(&dest))?;
            fmt.write(dataset_dir, &dest).map_err(|reason| ShardError::Json {
                path: dest.clone(),
                reason: format!("release format {}: {reason}", fmt.dir()),
            })?;
            let mut files = vec![];
            walk(&tmp, &dest, &mut files);
            for rel in files {
                let p = tmp.join(&rel);
                let bytes = std::fs::read(&p).map_err(io_err(&p))?;
                bytes_total += bytes.len() as u64;
                sums.push((rel, sha256_hex(&bytes)));
            }
        }
        let dj_sha = sha256_hex(&dj);
        write_file(&tmp.join("dataset.json"), &dj)?;
        sums.push(("dataset.json".into(), dj_sha.clone()));
        let mut card = dataset_card(&m);
        for fmt in formats {
            card += "\n";
            card += &fmt.card();
        }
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
        let problems = verify(&dest);
        if !problems.is_empty() {
            return Err(ShardError::ReleaseExists {
                path: dest.clone(),
                reason: format!("the existing release does not verify: {}", problems[0]),
            });
        }
        return Ok(summary(true));
    }
    surgforge_contract::pause_before_commit();
    std::fs::rename(&tmp, &dest).map_err(io_err(&dest))?;
    Ok(summary(false))
}
