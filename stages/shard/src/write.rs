//! [`write_dataset`]: episodes → one dataset version directory.
//!
//! ```text
//! <version_dir>/dataset.json
//! <version_dir>/SHA256SUMS                       every other file, `sha256sum -c` format
//! <version_dir>/data/<split>/<patient>.parquet   one shard per patient, whole episodes
//! <version_dir>/mcap/<patient>/<episode>.mcap
//! <version_dir>/meta/{splits,stats,episodes}.json
//! <version_dir>/<extra files>                    e.g. scenes/<patient>/scene.json, as given
//! ```
//!
//! The directory is written beside its final place and renamed in; a previous version (which may
//! be the same directory) lends every shard and MCAP whose content key is unchanged, byte for byte.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::checksummed_file::{Checksum, ChecksummedFile};
use crate::error::{Result, ShardError, io_err};
use crate::features::frame_features;
use crate::files::{replace_dir, sha256sums, write_file};
use crate::input::{EpisodeInput, EpisodeMeta, PatientEpisodes, hex, is_safe_id, sha256_hex};
use crate::manifest::{
    DatasetInfo, DatasetManifest, EpisodeEntry, FORMAT, FileEntry, Provenance, SCHEMA_VERSION, Totals, to_json_bytes,
};
use crate::params::ShardParams;
use crate::parquet_shard::{ShardEpisode, write_shard};
use crate::split::assign_splits;
use crate::stats::{Moments, QuantileSearch};

/// A file copied into the version as is (scene files, meshes …).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtraFile {
    /// Relative `/`-separated destination, e.g. `scenes/case_00001/scene.json`.
    pub dest: String,
    pub source: PathBuf,
}

/// Everything a dataset version is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetInputs {
    pub info: DatasetInfo,
    pub provenance: Provenance,
    /// Each patient once; episodes are read patient by patient while the version is written.
    pub patients: Vec<PatientEpisodes>,
    pub extra_files: Vec<ExtraFile>,
    /// Manifest patients left out of the version, and why (listed in dataset.json and the card).
    pub left_out: Vec<crate::manifest::LeftOut>,
}

/// What [`write_dataset`] did (this is the stage's metrics record; timings are the caller's).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetSummary {
    pub dir: PathBuf,
    pub version: String,
    pub patients: u64,
    pub episodes: u64,
    pub frames: u64,
    /// Paths of shards and MCAPs written anew.
    pub written: Vec<String>,
    /// Paths reused byte for byte from the previous version.
    pub reused: Vec<String>,
    pub bytes: u64,
}

fn entry(path: &str, kind: &str, bytes: &[u8]) -> FileEntry {
    entry_of(path, kind, Checksum { sha256: sha256_hex(bytes), size: bytes.len() as u64 })
}

fn entry_of(path: &str, kind: &str, sum: Checksum) -> FileEntry {
    FileEntry {
        path: path.into(),
        kind: kind.into(),
        sha256: sum.sha256,
        size: sum.size,
        rows: 0,
        episodes: vec![],
        patient_id: None,
        split: None,
        content_key: None,
    }
}

/// What a new version takes from the previous one: its files, to reuse those whose content key is
/// unchanged, and its episodes, to keep their ids. The rest of its dataset.json (provenance, stats)
/// is not read, so memory does not carry a second copy of the index.
struct PreviousVersion {
    dir: PathBuf,
    files: BTreeMap<String, FileEntry>,
    episodes: Vec<EpisodeEntry>,
}

#[derive(serde::Deserialize)]
struct PreviousIndex {
    files: Vec<FileEntry>,
    episodes: Vec<EpisodeEntry>,
}

/// Reads the previous version's index, if there is a readable one.
fn read_prev(dir: Option<&Path>) -> Option<PreviousVersion> {
    let dir = dir?;
    let file = std::fs::File::open(dir.join("dataset.json")).ok()?;
    let index: PreviousIndex = serde_json::from_reader(std::io::BufReader::new(file)).ok()?;
    Some(PreviousVersion {
        dir: dir.to_path_buf(),
        files: index.files.into_iter().map(|f| (f.path.clone(), f)).collect(),
        episodes: index.episodes,
    })
}

/// Copies the previous version's `path` to `dest` when it was made from the same `key` and is
/// intact (its sha256 is checked on the copy's bytes as they are written); `None` otherwise,
/// leaving no file at `dest`.
fn reuse(prev: Option<&PreviousVersion>, path: &str, key: &str, dest: &Path) -> Option<Checksum> {
    let prev = prev?;
    let e = prev.files.get(path).filter(|f| f.content_key.as_deref() == Some(key))?;
    let mut src = std::fs::File::open(prev.dir.join(path)).ok()?;
    let copied = ChecksummedFile::create(dest).ok().and_then(|mut out| {
        std::io::copy(&mut src, &mut out).ok()?;
        out.finish().ok()
    });
    match copied {
        Some(sum) if sum.sha256 == e.sha256 && sum.size == e.size => Some(sum),
        _ => {
            let _ = std::fs::remove_file(dest);
            None
        }
    }
}

fn key_of(parts: &[&[u8]]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    hex(&h.finalize())
}

/// An episode's MCAP: path, content key, checksum, whether reused; `None` without MCAPs.
type McapOut = Option<(String, String, Checksum, bool)>;
/// A patient's episodes with their (episode_index, index_start).
type EpisodesWithIds<'a> = Vec<(&'a EpisodeInput, (i64, i64))>;

struct PatientResult {
    moments: Moments,
    files: Vec<FileEntry>,
    episodes: Vec<EpisodeEntry>,
    written: Vec<String>,
    reused: Vec<String>,
}

/// Stable ids: an episode that keeps its key and length keeps its `episode_index` and `index`
/// range from the previous version; others are numbered after the previous maximum. In a fresh
/// build they are contiguous in (patient, episode) order.
fn allocate_ids(sorted: &[(&str, &EpisodeMeta)], prev: Option<&PreviousVersion>) -> Vec<(i64, i64)> {
    let old: BTreeMap<&str, &EpisodeEntry> =
        prev.map(|m| m.episodes.iter().map(|e| (e.key.as_str(), e)).collect()).unwrap_or_default();
    let mut next_ep = old.values().map(|e| e.episode_index + 1).max().unwrap_or(0);
    let mut next_ix = old.values().map(|e| e.index_start + e.length as i64).max().unwrap_or(0);
    sorted
        .iter()
        .map(|(patient, ep)| {
            let key = format!("{patient}/{}", ep.episode_id);
            match old.get(key.as_str()) {
                Some(e) if e.length == ep.frames as u64 => (e.episode_index, e.index_start),
                _ => {
                    let ids = (next_ep, next_ix);
                    next_ep += 1;
                    next_ix += ep.frames as i64;
                    ids
                }
            }
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn shard_patient(
    patient: &str,
    split: &str,
    eps: &[(&EpisodeInput, (i64, i64))],
    params: &ShardParams,
    camera_pose: bool,
    prev: Option<&PreviousVersion>,
    tmp: &Path,
) -> Result<PatientResult> {
    let moments = Moments::of(eps.iter().map(|(e, _)| *e));
    let loaded: Vec<_> = eps.iter().map(|(e, _)| e.load_images()).collect::<Result<_>>()?;
    let hashes: Vec<String> = eps.par_iter().zip(&loaded).map(|((e, _), im)| e.content_hash(im)).collect();
    let version = crate::VERSION.to_le_bytes();
    let pq_params = format!(
        "{}:{}:{:?}:{}{}",
        params.row_group_rows,
        params.zstd_level,
        params.image_encoding,
        params.compress_images,
        if camera_pose { ":camera_pose" } else { "" }
    );
    let mut parts: Vec<Vec<u8>> = vec![version.to_vec(), pq_params.into_bytes(), patient.into(), split.into()];
    for ((_, (ei, ix)), h) in eps.iter().zip(&hashes) {
        parts.push(format!("{ei}:{ix}:{h}").into_bytes());
    }
    let shard_key = key_of(&parts.iter().map(Vec::as_slice).collect::<Vec<_>>());
    let shard_path = format!("data/{split}/{patient}.parquet");
    let mut res = PatientResult { moments, files: vec![], episodes: vec![], written: vec![], reused: vec![] };

    // The shard and each MCAP are written (and hashed on the way) by their own task, so files of
    // one patient are encoded side by side; no file is held whole in memory.
    let (shard, mcaps) = rayon::join(
        || -> Result<(Checksum, bool)> {
            let dest = tmp.join(&shard_path);
            if let Some(sum) = reuse(prev, &shard_path, &shard_key, &dest) {
                return Ok((sum, true));
            }
            let rows: Vec<ShardEpisode> = eps
                .iter()
                .zip(&loaded)
                .map(|((e, (ei, ix)), im)| ShardEpisode {
                    input: e,
                    images: im,
                    episode_index: *ei,
                    index_start: *ix,
                    split,
                })
                .collect();
            let file = write_shard(&rows, params, camera_pose, ChecksummedFile::create(&dest)?)
                .map_err(|reason| ShardError::Parquet { path: dest.clone(), reason })?;
            Ok((file.finish()?, false))
        },
        || -> Result<Vec<McapOut>> {
            if !params.write_mcap {
                return Ok(vec![None; eps.len()]);
            }
            let mc_params = format!("{}:{}", params.mcap_chunk_bytes, params.mcap_zstd_level);
            eps.par_iter()
                .zip(&loaded)
                .zip(&hashes)
                .map(|(((e, _), im), h)| {
                    let path = format!("mcap/{patient}/{}.mcap", e.episode_id);
                    let key = key_of(&[&version[..], mc_params.as_bytes(), split.as_bytes(), h.as_bytes()]);
                    let dest = tmp.join(&path);
                    if let Some(sum) = reuse(prev, &path, &key, &dest) {
                        return Ok(Some((path, key, sum, true)));
                    }
                    let file =
                        crate::mcap_episode::write_episode_mcap(e, im, split, params, ChecksummedFile::create(&dest)?)
                            .map_err(|reason| ShardError::Mcap { path: dest.clone(), reason })?;
                    Ok(Some((path, key, file.finish()?, false)))
                })
                .collect()
        },
    );
    let (shard, shard_reused) = shard?;
    let keys: Vec<String> = eps.iter().map(|(e, _)| format!("{patient}/{}", e.episode_id)).collect();
    let total: u64 = eps.iter().map(|(e, _)| e.frames() as u64).sum();
    res.files.push(FileEntry {
        rows: total,
        episodes: keys.clone(),
        patient_id: Some(patient.into()),
        split: Some(split.into()),
        content_key: Some(shard_key),
        ..entry_of(&shard_path, "parquet", shard)
    });
    (if shard_reused { &mut res.reused } else { &mut res.written }).push(shard_path.clone());

    let mut row = 0u64;
    for (i, (((e, (ei, ix)), h), mc)) in eps.iter().zip(&hashes).zip(mcaps?).enumerate() {
        let mut mcap_path = None;
        if let Some((path, key, sum, reused)) = mc {
            res.files.push(FileEntry {
                rows: e.frames() as u64,
                episodes: vec![keys[i].clone()],
                patient_id: Some(patient.into()),
                split: Some(split.into()),
                content_key: Some(key),
                ..entry_of(&path, "mcap", sum)
            });
            (if reused { &mut res.reused } else { &mut res.written }).push(path.clone());
            mcap_path = Some(path);
        }
        res.episodes.push(EpisodeEntry {
            episode_index: *ei,
            key: keys[i].clone(),
            episode_id: e.episode_id.clone(),
            patient_id: patient.into(),
            scene_id: e.scene_id.clone(),
            split: split.into(),
            length: e.frames() as u64,
            file: shard_path.clone(),
            row_start: row,
            index_start: *ix,
            mcap: mcap_path,
            first_timestamp_ns: e.timestamps_ns[0],
            last_timestamp_ns: *e.timestamps_ns.last().unwrap_or(&0),
            has_depth: e.has_depth(),
            content_hash: h.clone(),
        });
        row += e.frames() as u64;
    }
    Ok(res)
}

/// A patient's episodes, read now, checked against the ids and lengths the version was planned
/// from (a directory that changed in between fails the write rather than mislabel rows).
fn load_as_planned(p: &PatientEpisodes, meta: &[EpisodeMeta], with_scene: bool) -> Result<Vec<EpisodeInput>> {
    let eps = p.load(with_scene)?;
    let same = eps.len() == meta.len()
        && eps.iter().zip(meta).all(|(e, m)| e.episode_id == m.episode_id && e.frames() == m.frames);
    if !same {
        return Err(ShardError::Params(format!(
            "the episodes of patient {} changed while the dataset was written",
            p.patient_id
        )));
    }
    for e in &eps {
        if e.patient_id != p.patient_id {
            return Err(e.err(format!("episode given under patient {}", p.patient_id)));
        }
        e.check()?;
    }
    Ok(eps)
}

/// Writes the dataset version `inputs` into `version_dir` (see the module doc); returns what was
/// written and what was reused from `prev_version_dir`. Same inputs and parameters, same bytes.
pub fn write_dataset(
    inputs: &DatasetInputs,
    params: &ShardParams,
    prev_version_dir: Option<&Path>,
    version_dir: &Path,
) -> Result<DatasetSummary> {
    params.validate().map_err(ShardError::Params)?;
    // Episodes in memory are checked before anything is written; directories as they are read.
    for p in &inputs.patients {
        if let crate::input::EpisodeSource::Memory(eps) = &p.source {
            eps.iter().try_for_each(EpisodeInput::check)?;
        }
    }
    for x in &inputs.extra_files {
        let ok = !x.dest.is_empty()
            && x.dest.split('/').all(is_safe_id)
            && !["dataset.json", "SHA256SUMS"].contains(&x.dest.as_str())
            && !["data", "mcap", "meta"].contains(&x.dest.split('/').next().unwrap_or(""));
        if !ok {
            return Err(ShardError::Params(format!(
                "extra file destination {:?} is not a safe relative path outside data/, mcap/, meta/",
                x.dest
            )));
        }
    }
    // The plan comes from the episodes' ids and lengths (episode.json files), not their frames.
    let mut patients: Vec<&PatientEpisodes> = inputs.patients.iter().collect();
    patients.sort_by(|a, b| a.patient_id.cmp(&b.patient_id));
    if let Some(w) = patients.windows(2).find(|w| w[0].patient_id == w[1].patient_id) {
        return Err(ShardError::Params(format!("patient {} is given twice", w[0].patient_id)));
    }
    let metas: Vec<Vec<EpisodeMeta>> = patients
        .par_iter()
        .map(|p| {
            let mut m = p.meta()?;
            m.sort_by(|a, b| a.episode_id.cmp(&b.episode_id));
            if let Some(w) = m.windows(2).find(|w| w[0].episode_id == w[1].episode_id) {
                return Err(ShardError::Input {
                    patient: p.patient_id.clone(),
                    episode: w[0].episode_id.clone(),
                    reason: "episode id appears twice for this patient".into(),
                });
            }
            Ok(m)
        })
        .collect::<Result<_>>()?;
    let work: Vec<(&PatientEpisodes, &[EpisodeMeta])> =
        patients.iter().zip(&metas).filter(|(_, m)| !m.is_empty()).map(|(p, m)| (*p, m.as_slice())).collect();
    let patient_ids: Vec<String> = work.iter().map(|(p, _)| p.patient_id.clone()).collect();
    let splits = assign_splits(&patient_ids, params);
    // One schema for every shard: the camera pose column when any episode records one.
    let camera_pose = metas.iter().flatten().any(|m| m.has_camera_pose);
    let prev = read_prev(prev_version_dir);
    let flat: Vec<(&str, &EpisodeMeta)> =
        work.iter().flat_map(|(p, m)| m.iter().map(move |e| (p.patient_id.as_str(), e))).collect();
    let ids = allocate_ids(&flat, prev.as_ref());

    let parent = version_dir.parent().unwrap_or(Path::new("."));
    let base = version_dir.file_name().and_then(|s| s.to_str()).unwrap_or("dataset");
    let tmp = crate::files::fresh_tmp(parent, base)?;
    let result = (|| -> Result<DatasetSummary> {
        let mut starts = Vec::with_capacity(work.len());
        let mut at = 0;
        for (_, m) in &work {
            starts.push(at);
            at += m.len();
        }
        // A few patients' frames are in memory at a time: each is read, written and let go.
        let results: Vec<PatientResult> = work
            .par_iter()
            .zip(&starts)
            .map(|((p, meta), &start)| {
                let eps = load_as_planned(p, meta, true)?;
                let split = splits.split_of(&p.patient_id).unwrap_or("train");
                let with_ids: EpisodesWithIds =
                    eps.iter().zip(ids[start..start + meta.len()].iter().copied()).collect();
                shard_patient(&p.patient_id, split, &with_ids, params, camera_pose, prev.as_ref(), &tmp)
            })
            .collect::<Result<_>>()?;

        // Statistics: the moments from the shards' pass, then passes over the states (read again,
        // patient by patient) until every order statistic is exact.
        let mut search = QuantileSearch::new(Moments::merge(results.iter().map(|r| &r.moments)));
        while search.wants_pass() {
            // One tally per thread, over a contiguous run of patients each.
            let chunk = work.len().div_ceil(rayon::current_num_threads().max(1)).max(1);
            let tallies: Vec<_> = work
                .par_chunks(chunk)
                .enumerate()
                .map(|(c, part)| {
                    let mut t = search.empty_tally();
                    for (j, (p, meta)) in part.iter().enumerate() {
                        search.tally(&mut t, c * chunk + j, &load_as_planned(p, meta, false)?);
                    }
                    Ok(t)
                })
                .collect::<Result<_>>()?;
            let tally = tallies.into_iter().reduce(QuantileSearch::merge_tallies);
            search.finish_pass(tally.unwrap_or_else(|| search.empty_tally()));
        }
        let stats = search.stats();

        let mut files = vec![];
        let mut episodes = vec![];
        let (mut written, mut reused) = (vec![], vec![]);
        for r in results {
            files.extend(r.files);
            episodes.extend(r.episodes);
            written.extend(r.written);
            reused.extend(r.reused);
        }
        for x in &inputs.extra_files {
            let bytes = std::fs::read(&x.source).map_err(io_err(&x.source))?;
            write_file(&tmp.join(&x.dest), &bytes)?;
            files.push(entry(&x.dest, "extra", &bytes));
        }
        episodes.sort_by_key(|e| e.episode_index);

        let mut frames_per_split = BTreeMap::new();
        for e in &episodes {
            *frames_per_split.entry(e.split.clone()).or_insert(0) += e.length;
        }
        let totals = Totals {
            patients: patient_ids.len() as u64,
            episodes: episodes.len() as u64,
            frames: episodes.iter().map(|e| e.length).sum(),
            frames_per_split,
        };
        for (name, bytes) in [
            ("meta/splits.json", to_json_bytes(&splits)),
            ("meta/stats.json", to_json_bytes(&stats)),
            ("meta/episodes.json", to_json_bytes(&episodes)),
        ] {
            write_file(&tmp.join(name), &bytes)?;
            files.push(entry(name, "json", &bytes));
        }
        files.sort_by(|a, b| a.path.cmp(&b.path));
        let info: &DatasetInfo = &inputs.info;
        let manifest = DatasetManifest {
            format: FORMAT.into(),
            schema_version: SCHEMA_VERSION,
            shard_version: crate::VERSION,
            name: info.name.clone(),
            version: info.version.clone(),
            description: info.description.clone(),
            license: info.license.clone(),
            creators: info.creators.clone(),
            url: info.url.clone(),
            provenance: inputs.provenance.clone(),
            parameters: params.clone(),
            features: frame_features(camera_pose),
            splits,
            stats,
            totals: totals.clone(),
            files,
            episodes,
            left_out: inputs.left_out.clone(),
        };
        // Streamed into the file and hashed on the way (the same bytes as `to_json_bytes`).
        let dj_path = tmp.join("dataset.json");
        let mut out = std::io::BufWriter::new(ChecksummedFile::create(&dj_path)?);
        serde_json::to_writer_pretty(&mut out, &manifest)
            .map_err(std::io::Error::from)
            .and_then(|()| out.write_all(b"\n"))
            .map_err(io_err(&dj_path))?;
        let dj = out.into_inner().map_err(|e| io_err(&dj_path)(e.into_error()))?.finish()?;
        let files = manifest.files;
        let mut sums: Vec<(String, String)> = files.iter().map(|f| (f.path.clone(), f.sha256.clone())).collect();
        sums.push(("dataset.json".into(), dj.sha256));
        write_file(&tmp.join("SHA256SUMS"), sha256sums(sums).as_bytes())?;
        written.sort();
        reused.sort();
        Ok(DatasetSummary {
            dir: version_dir.to_path_buf(),
            version: info.version.clone(),
            patients: totals.patients,
            episodes: totals.episodes,
            frames: totals.frames,
            written,
            reused,
            bytes: files.iter().map(|f| f.size).sum::<u64>() + dj.size,
        })
    })();
    match result {
        Ok(summary) => {
            replace_dir(&tmp, version_dir)?;
            Ok(summary)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}
