//! [`verify`]: checks a dataset version or a release directory against its manifests and lists
//! every problem: SHA256SUMS (every file listed, every listed file present and intact),
//! dataset.json's structure, each file's size and sha256, each shard's schema, row count, row
//! groups and ids against the episode index, each MCAP's summary and message counts, the meta/
//! files, splits and totals, and in a release croissant.json and README.md.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;

use arrow_array::{Array, Int64Array, StringArray};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::Serialize;

use crate::croissant::croissant;
use crate::files::walk;
use crate::input::sha256_hex;
use crate::manifest::{DatasetManifest, FORMAT, SCHEMA_VERSION};
use crate::parquet_shard::frame_schema;

/// One thing wrong, with the file it concerns (relative to the directory checked).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct Problem {
    pub path: String,
    pub what: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.what)
    }
}

struct Problems(Vec<Problem>);

impl Problems {
    fn add(&mut self, path: &str, what: impl Into<String>) {
        self.0.push(Problem { path: path.into(), what: what.into() });
    }
}

/// Parses SHA256SUMS; problems for malformed lines.
fn parse_sums(text: &str, pr: &mut Problems) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let ok = line.len() > 66
            && line.as_bytes()[..64].iter().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(b))
            && &line[64..66] == "  ";
        if !ok {
            pr.add("SHA256SUMS", format!("line {}: not `<64 hex>  <path>`", i + 1));
            continue;
        }
        if out.insert(line[66..].to_string(), line[..64].to_string()).is_some() {
            pr.add("SHA256SUMS", format!("line {}: {} listed twice", i + 1, &line[66..]));
        }
    }
    if !text.is_empty() && !text.ends_with('\n') {
        pr.add("SHA256SUMS", "does not end with a newline");
    }
    out
}

/// `t` with every nested field made nullable: shards before version 4 declared their fields
/// `not null`; the columns are the same.
fn nullable(t: &arrow_schema::DataType) -> arrow_schema::DataType {
    use arrow_schema::DataType;
    let field = |f: &arrow_schema::Field| {
        std::sync::Arc::new(f.clone().with_data_type(nullable(f.data_type())).with_nullable(true))
    };
    match t {
        DataType::FixedSizeList(f, n) => DataType::FixedSizeList(field(f), *n),
        DataType::List(f) => DataType::List(field(f)),
        DataType::Struct(fs) => DataType::Struct(fs.iter().map(|f| field(f)).collect()),
        other => other.clone(),
    }
}

fn check_parquet(bytes: Vec<u8>, path: &str, m: &DatasetManifest, pr: &mut Problems) {
    let builder = match ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)) {
        Ok(b) => b,
        Err(e) => return pr.add(path, format!("not readable as parquet: {e}")),
    };
    let want = frame_schema(crate::features::has_camera_pose(&m.features));
    let got = builder.schema();
    if got.fields().len() != want.fields().len()
        || got
            .fields()
            .iter()
            .zip(want.fields())
            .any(|(a, b)| a.name() != b.name() || nullable(a.data_type()) != nullable(b.data_type()))
    {
        pr.add(path, "schema differs from the documented frame schema");
        return;
    }
    let md = builder.metadata().clone();
    let kv = md.file_metadata().key_value_metadata();
    if !kv.is_some_and(|kv| kv.iter().any(|k| k.key == "huggingface")) {
        pr.add(path, "no `huggingface` key-value metadata");
    }
    let rows = md.file_metadata().num_rows() as u64;
    let expect_rows = m.files.iter().find(|f| f.path == path).map_or(0, |f| f.rows);
    if rows != expect_rows {
        pr.add(path, format!("{rows} rows, dataset.json says {expect_rows}"));
    }
    if let Some(rg) = md.row_groups().iter().find(|rg| rg.num_rows() as usize > m.parameters.row_group_rows) {
        pr.add(path, format!("a row group of {} rows > row_group_rows {}", rg.num_rows(), m.parameters.row_group_rows));
    }
    // ids column by column against the episode index
    let cols = ["index", "episode_index", "frame_index", "episode_id", "split"];
    let idx: Vec<usize> = cols.iter().filter_map(|c| want.index_of(c).ok()).collect();
    let mask = ProjectionMask::roots(md.file_metadata().schema_descr(), idx);
    let reader = match builder.with_projection(mask).build() {
        Ok(r) => r,
        Err(e) => return pr.add(path, format!("cannot read: {e}")),
    };
    let (mut index, mut epi, mut frame, mut eid, mut split) = (vec![], vec![], vec![], vec![], vec![]);
    for b in reader {
        let b = match b {
            Ok(b) => b,
            Err(e) => return pr.add(path, format!("cannot decode: {e}")),
        };
        let i64s = |name: &str| b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<Int64Array>()).cloned();
        let strs = |name: &str| b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<StringArray>()).cloned();
        let (Some(a), Some(e), Some(f), Some(id), Some(s)) =
            (i64s("index"), i64s("episode_index"), i64s("frame_index"), strs("episode_id"), strs("split"))
        else {
            return pr.add(path, "id columns have unexpected types");
        };
        index.extend(a.values().iter().copied());
        epi.extend(e.values().iter().copied());
        frame.extend(f.values().iter().copied());
        eid.extend((0..id.len()).map(|i| id.value(i).to_string()));
        split.extend((0..s.len()).map(|i| s.value(i).to_string()));
    }
    for ep in m.episodes.iter().filter(|e| e.file == path) {
        let (r0, n) = (ep.row_start as usize, ep.length as usize);
        if r0 + n > index.len() {
            pr.add(path, format!("episode {} rows {}..{} past the end ({} rows)", ep.key, r0, r0 + n, index.len()));
            continue;
        }
        let ok = (0..n).all(|k| {
            index[r0 + k] == ep.index_start + k as i64
                && epi[r0 + k] == ep.episode_index
                && frame[r0 + k] == k as i64
                && eid[r0 + k] == ep.episode_id
                && split[r0 + k] == ep.split
        });
        if !ok {
            pr.add(path, format!("rows {}..{} do not match episode {} of the episode index", r0, r0 + n, ep.key));
        }
    }
}

fn check_manifest(dir: &Path, m: &DatasetManifest, pr: &mut Problems) {
    if m.format != FORMAT || m.schema_version != SCHEMA_VERSION {
        pr.add(
            "dataset.json",
            format!("format {:?} schema {}, expected {FORMAT:?} {SCHEMA_VERSION}", m.format, m.schema_version),
        );
    }
    let mut paths = BTreeSet::new();
    for f in &m.files {
        if !paths.insert(f.path.as_str()) {
            pr.add("dataset.json", format!("file {} listed twice", f.path));
        }
        let bytes = match std::fs::read(dir.join(&f.path)) {
            Ok(b) => b,
            Err(e) => {
                pr.add(&f.path, format!("listed in dataset.json but cannot be read: {e}"));
                continue;
            }
        };
        if bytes.len() as u64 != f.size {
            pr.add(&f.path, format!("{} bytes, dataset.json says {}", bytes.len(), f.size));
        }
        if sha256_hex(&bytes) != f.sha256 {
            pr.add(&f.path, "sha256 differs from dataset.json");
            continue; // its content checks would only repeat the news
        }
        match f.kind.as_str() {
            "parquet" => check_parquet(bytes, &f.path, m, pr),
            "mcap" => match crate::mcap_episode::summary_counts(&bytes) {
                Ok(counts) => {
                    let n = counts.get("/camera/color").copied().unwrap_or(0);
                    if n != f.rows {
                        pr.add(&f.path, format!("{n} colour frames, dataset.json says {}", f.rows));
                    }
                }
                Err(e) => pr.add(&f.path, format!("MCAP: {e}")),
            },
            _ => {}
        }
    }
    // the episode index
    let mut keys = BTreeSet::new();
    let mut eidx = BTreeSet::new();
    let mut ranges: Vec<(i64, i64, &str)> = vec![];
    let mut per_file: BTreeMap<&str, u64> = BTreeMap::new();
    for e in &m.episodes {
        if !keys.insert(e.key.as_str()) {
            pr.add("dataset.json", format!("episode {} listed twice", e.key));
        }
        if !eidx.insert(e.episode_index) {
            pr.add("dataset.json", format!("episode_index {} used twice", e.episode_index));
        }
        ranges.push((e.index_start, e.index_start + e.length as i64, e.key.as_str()));
        let shard = m.files.iter().find(|f| f.path == e.file && f.kind == "parquet");
        match shard {
            None => {
                pr.add("dataset.json", format!("episode {} points at {}, which is not a listed shard", e.key, e.file))
            }
            Some(f) if !f.episodes.contains(&e.key) => {
                pr.add("dataset.json", format!("shard {} does not list episode {}", f.path, e.key))
            }
            _ => {}
        }
        if let Some(mc) = &e.mcap
            && !m.files.iter().any(|f| &f.path == mc && f.kind == "mcap")
        {
            pr.add("dataset.json", format!("episode {} points at {mc}, which is not a listed MCAP", e.key));
        }
        if m.splits.split_of(&e.patient_id) != Some(e.split.as_str()) {
            pr.add("dataset.json", format!("episode {} is in split {} but its patient is not", e.key, e.split));
        }
        *per_file.entry(e.file.as_str()).or_default() += e.length;
    }
    ranges.sort();
    for w in ranges.windows(2) {
        if w[1].0 < w[0].1 {
            pr.add("dataset.json", format!("index ranges of {} and {} overlap", w[0].2, w[1].2));
        }
    }
    for f in m.files.iter().filter(|f| f.kind == "parquet") {
        if per_file.get(f.path.as_str()).copied().unwrap_or(0) != f.rows {
            pr.add("dataset.json", format!("episode lengths of {} do not add up to its {} rows", f.path, f.rows));
        }
    }
    let frames: u64 = m.episodes.iter().map(|e| e.length).sum();
    if frames != m.totals.frames || m.episodes.len() as u64 != m.totals.episodes {
        pr.add("dataset.json", "totals do not match the episode index");
    }
    // meta/ mirrors dataset.json
    // (compared as parsed values: serde_json's float parsing is not always the shortest round trip)
    for (name, want) in [
        ("meta/splits.json", crate::manifest_value(&m.splits)),
        ("meta/stats.json", crate::manifest_value(&m.stats)),
        ("meta/episodes.json", crate::manifest_value(&m.episodes)),
    ] {
        if let Ok(b) = std::fs::read(dir.join(name))
            && serde_json::from_slice::<serde_json::Value>(&b).ok() != Some(want)
        {
            pr.add(name, "differs from the same section of dataset.json");
        }
    }
}

fn check_release_extras(dir: &Path, m: &DatasetManifest, dj: &[u8], pr: &mut Problems) {
    if !dir.join("README.md").is_file() {
        pr.add("README.md", "missing from a release");
    }
    match std::fs::read(dir.join("croissant.json")) {
        Err(e) => pr.add("croissant.json", format!("cannot be read: {e}")),
        Ok(b) => match serde_json::from_slice::<serde_json::Value>(&b) {
            Err(e) => pr.add("croissant.json", format!("not JSON: {e}")),
            Ok(v) => {
                if v != crate::manifest_value(&croissant(m, &sha256_hex(dj))) {
                    pr.add("croissant.json", "does not match dataset.json");
                }
            }
        },
    }
}

/// Every problem of the dataset version or release in `dir`; empty when it is intact.
pub fn verify(dir: &Path) -> Vec<Problem> {
    let mut pr = Problems(vec![]);
    let sums_text = match std::fs::read(dir.join("SHA256SUMS")) {
        Ok(b) => match String::from_utf8(b) {
            Ok(t) => Some(t),
            Err(_) => {
                pr.add("SHA256SUMS", "not UTF-8");
                None
            }
        },
        Err(e) => {
            pr.add("SHA256SUMS", format!("cannot be read: {e}"));
            None
        }
    };
    let sums = sums_text.as_deref().map(|t| parse_sums(t, &mut pr)).unwrap_or_default();
    let mut present = vec![];
    walk(dir, dir, &mut present);
    present.retain(|p| p != "SHA256SUMS");
    present.sort();
    for p in &present {
        match sums.get(p) {
            None if sums_text.is_some() => pr.add(p, "not listed in SHA256SUMS"),
            None => {}
            Some(h) => match std::fs::read(dir.join(p)) {
                Ok(b) if &sha256_hex(&b) == h => {}
                Ok(_) => pr.add(p, "sha256 differs from SHA256SUMS"),
                Err(e) => pr.add(p, format!("cannot be read: {e}")),
            },
        }
    }
    for p in sums.keys() {
        if !present.contains(p) {
            pr.add(p, "listed in SHA256SUMS but missing");
        }
    }
    let dj = match std::fs::read(dir.join("dataset.json")) {
        Ok(b) => b,
        Err(e) => {
            pr.add("dataset.json", format!("cannot be read: {e}"));
            return finish(pr);
        }
    };
    let m: DatasetManifest = match serde_json::from_slice(&dj) {
        Ok(m) => m,
        Err(e) => {
            pr.add("dataset.json", format!("does not follow the dataset schema: {e}"));
            return finish(pr);
        }
    };
    for f in &m.files {
        if let Some(h) = sums.get(&f.path)
            && h != &f.sha256
        {
            pr.add(&f.path, "SHA256SUMS and dataset.json disagree");
        }
    }
    check_manifest(dir, &m, &mut pr);
    if dir.join("croissant.json").exists() || dir.join("README.md").exists() {
        check_release_extras(dir, &m, &dj, &mut pr);
    }
    finish(pr)
}

fn finish(pr: Problems) -> Vec<Problem> {
    let mut v = pr.0;
    v.sort();
    v.dedup();
    v
}
