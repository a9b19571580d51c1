//! Reading one patient's shard of a surgforge dataset version: the columns the export needs.

use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type};
use arrow_array::{Array, RecordBatch, StructArray};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::error::{ExportError, Result, io_err};

/// The rows of a shard, column by column.
#[derive(Default)]
pub(crate) struct ShardRows {
    pub episode_index: Vec<i64>,
    pub frame_index: Vec<i64>,
    pub timestamp_ns: Vec<i64>,
    pub state: Vec<[f32; 16]>,
    pub action: Vec<[f32; 16]>,
    pub color: Vec<Vec<u8>>,
    pub depth: Vec<Option<Vec<u8>>>,
    /// `observation.camera_pose` per row, in datasets that have the column (else empty).
    pub camera_pose: Vec<Option<[f64; 7]>>,
}

const COLUMNS: [&str; 7] = [
    "episode_index",
    "frame_index",
    "timestamp_ns",
    "observation.image",
    "observation.depth",
    "observation.state",
    "action",
];

/// The columns [`read_shard_columns`] leaves out without `images`.
const IMAGE_COLUMNS: [&str; 2] = ["observation.image", "observation.depth"];

fn perr(path: &Path, reason: impl ToString) -> ExportError {
    ExportError::Parquet { path: path.to_path_buf(), reason: reason.to_string() }
}

fn blobs(col: &StructArray, path: &Path, what: &str) -> Result<Vec<Option<Vec<u8>>>> {
    let bytes = col
        .column_by_name("bytes")
        .and_then(|c| c.as_binary_opt::<i32>())
        .ok_or_else(|| perr(path, format!("{what} has no binary `bytes` field")))?;
    Ok((0..col.len()).map(|i| (col.is_valid(i) && bytes.is_valid(i)).then(|| bytes.value(i).to_vec())).collect())
}

fn list16(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<[f32; 16]>> {
    let col = batch
        .column_by_name(name)
        .and_then(|c| c.as_fixed_size_list_opt())
        .filter(|l| l.value_length() == 16)
        .ok_or_else(|| perr(path, format!("`{name}` is not a fixed-size list of 16")))?;
    let values = col
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| perr(path, format!("`{name}` items are not float32")))?;
    let v = values.values();
    Ok((0..col.len())
        .map(|i| {
            let o = col.value_offset_at(i);
            let mut a = [0f32; 16];
            a.copy_from_slice(&v[o..o + 16]);
            a
        })
        .collect())
}

/// Reads the shard at `path`, whose sha256 must be `sha256` (dataset.json's): the bytes are hashed
/// as they are read, so a damaged shard is refused without a second pass over the dataset.
pub(crate) fn read_shard(path: &Path, sha256: &str) -> Result<ShardRows> {
    read_shard_columns(path, sha256, true)
}

/// [`read_shard`], with the image columns left undecoded (`color` and `depth` empty) unless `images`.
fn read_shard_columns(path: &Path, sha256: &str, images: bool) -> Result<ShardRows> {
    let bytes = bytes::Bytes::from(std::fs::read(path).map_err(io_err(path))?);
    // Hash and decode side by side; the rows are used only when the hash matches.
    let (hash, rows) =
        rayon::join(|| surgforge_shard::input::sha256_hex(&bytes), || decode(path, bytes.clone(), images));
    if hash != sha256 {
        return Err(ExportError::Dataset {
            path: path.to_path_buf(),
            reason: "does not verify: its sha256 differs from dataset.json's (run `pipeline verify`)".into(),
        });
    }
    rows
}

/// `observation.camera_pose`'s values: a fixed-size list of 7 float64, null where none was recorded.
fn camera_poses(batch: &RecordBatch, path: &Path) -> Result<Vec<Option<[f64; 7]>>> {
    let col = batch
        .column_by_name(CAMERA_POSE)
        .and_then(|c| c.as_fixed_size_list_opt())
        .filter(|l| l.value_length() == 7)
        .ok_or_else(|| perr(path, format!("`{CAMERA_POSE}` is not a fixed-size list of 7")))?;
    let values = col
        .values()
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| perr(path, format!("`{CAMERA_POSE}` items are not float64")))?;
    let v = values.values();
    Ok((0..col.len())
        .map(|i| {
            col.is_valid(i).then(|| {
                let o = col.value_offset_at(i);
                std::array::from_fn(|k| v[o + k])
            })
        })
        .collect())
}

const CAMERA_POSE: &str = "observation.camera_pose";

fn decode(path: &Path, bytes: bytes::Bytes, images: bool) -> Result<ShardRows> {
    let builder = ParquetRecordBatchReaderBuilder::try_new(bytes).map_err(|e| perr(path, e))?;
    let camera_pose = builder.schema().index_of(CAMERA_POSE).ok();
    let roots: Vec<usize> = COLUMNS
        .iter()
        .filter(|name| images || !IMAGE_COLUMNS.contains(name))
        .map(|name| {
            builder
                .schema()
                .index_of(name)
                .map_err(|_| perr(path, format!("no column `{name}`: not a surgforge shard")))
        })
        .chain(camera_pose.map(Ok))
        .collect::<Result<_>>()?;
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder.with_projection(mask).build().map_err(|e| perr(path, e))?;
    let mut rows = ShardRows::default();
    for batch in reader {
        let batch = batch.map_err(|e| perr(path, e))?;
        let ints = |name: &str| -> Result<Vec<i64>> {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_primitive_opt::<Int64Type>())
                .map(|a| a.values().to_vec())
                .ok_or_else(|| perr(path, format!("`{name}` is not int64")))
        };
        rows.episode_index.extend(ints("episode_index")?);
        rows.frame_index.extend(ints("frame_index")?);
        rows.timestamp_ns.extend(ints("timestamp_ns")?);
        let image = |name: &str| -> Result<Vec<Option<Vec<u8>>>> {
            let col = batch
                .column_by_name(name)
                .and_then(|c| c.as_struct_opt())
                .ok_or_else(|| perr(path, format!("`{name}` is not an image struct")))?;
            blobs(col, path, name)
        };
        if images {
            for (i, c) in image("observation.image")?.into_iter().enumerate() {
                rows.color.push(c.ok_or_else(|| perr(path, format!("row {i} of a batch has no colour image")))?);
            }
            rows.depth.extend(image("observation.depth")?);
        }
        rows.state.extend(list16(&batch, "observation.state", path)?);
        rows.action.extend(list16(&batch, "action", path)?);
        if camera_pose.is_some() {
            rows.camera_pose.extend(camera_poses(&batch, path)?);
        }
    }
    Ok(rows)
}

/// What `dataset_dir/dataset.json` holds: its path, its bytes and the manifest; an error names it.
pub(crate) type DatasetJson = (std::path::PathBuf, Vec<u8>, surgforge_shard::DatasetManifest);

/// Reads `dataset_dir/dataset.json`.
pub(crate) fn read_dataset_json(dataset_dir: &Path) -> Result<DatasetJson> {
    let dj = dataset_dir.join("dataset.json");
    let bytes = std::fs::read(&dj).map_err(io_err(&dj))?;
    let m = serde_json::from_slice(&bytes)
        .map_err(|e| ExportError::Dataset { path: dj.clone(), reason: format!("not a surgforge dataset.json: {e}") })?;
    Ok((dj, bytes, m))
}

/// One episode of a dataset version, as its shard holds it (images left out).
#[derive(Debug, Clone)]
pub struct EpisodeRows {
    pub entry: surgforge_shard::EpisodeEntry,
    /// Camera stamps, ns.
    pub timestamp_ns: Vec<i64>,
    pub state: Vec<[f32; 16]>,
    pub action: Vec<[f32; 16]>,
    /// The camera's pose per frame (x, y, z mm, quaternion xyzw; scene frame) when the dataset has
    /// the `observation.camera_pose` column and every frame of this episode has one.
    pub camera_pose: Option<Vec<[f64; 7]>>,
    /// The colour PNGs, frame by frame ([`read_episodes_with_images`]; empty from [`read_episodes`]).
    pub color: Vec<Vec<u8>>,
    /// The 16-bit depth PNGs (mm), `None` where a frame has none; empty unless images were read.
    pub depth: Vec<Option<Vec<u8>>>,
}

/// The episodes of the version in `dataset_dir` whose keys (`<patient>/<episode>`) are in `keys`
/// (every episode when `keys` is empty), in dataset.json's order; each shard is checked against
/// dataset.json's sha256 as it is read. An unknown key is an error naming it.
pub fn read_episodes(dataset_dir: &Path, keys: &[String]) -> Result<Vec<EpisodeRows>> {
    read_episodes_columns(dataset_dir, keys, false)
}

/// [`read_episodes`] with each frame's colour and depth PNG bytes (not decoded).
pub fn read_episodes_with_images(dataset_dir: &Path, keys: &[String]) -> Result<Vec<EpisodeRows>> {
    read_episodes_columns(dataset_dir, keys, true)
}

fn read_episodes_columns(dataset_dir: &Path, keys: &[String], images: bool) -> Result<Vec<EpisodeRows>> {
    let (dj, _, m) = read_dataset_json(dataset_dir)?;
    for k in keys {
        if !m.episodes.iter().any(|e| &e.key == k || format!("{}/{}", e.patient_id, e.episode_id) == *k) {
            return Err(ExportError::Dataset {
                path: dj.clone(),
                reason: format!("no episode {k:?} (keys are <patient>/<episode>)"),
            });
        }
    }
    let wanted: Vec<&surgforge_shard::EpisodeEntry> =
        m.episodes.iter().filter(|e| keys.is_empty() || keys.contains(&e.key)).collect();
    let mut out = Vec::with_capacity(wanted.len());
    let mut cache: Option<(String, ShardRows)> = None;
    for e in wanted {
        if cache.as_ref().map(|(f, _)| f != &e.file).unwrap_or(true) {
            let sha = m.files.iter().find(|f| f.path == e.file).map(|f| f.sha256.clone()).ok_or_else(|| {
                ExportError::Dataset {
                    path: dj.clone(),
                    reason: format!("episode file {} is not in its `files`", e.file),
                }
            })?;
            cache = Some((e.file.clone(), read_shard_columns(&dataset_dir.join(&e.file), &sha, images)?));
        }
        let rows = &cache.as_ref().expect("read above").1;
        let (a, b) = row_range(e.row_start, e.length, rows.state.len()).map_err(|reason| ExportError::Episode {
            key: e.key.clone(),
            file: e.file.clone(),
            reason,
        })?;
        out.push(EpisodeRows {
            entry: e.clone(),
            timestamp_ns: rows.timestamp_ns[a..b].to_vec(),
            state: rows.state[a..b].to_vec(),
            action: rows.action[a..b].to_vec(),
            camera_pose: rows.camera_pose.get(a..b).and_then(|p| p.iter().copied().collect()),
            color: rows.color.get(a..b).map(|c| c.to_vec()).unwrap_or_default(),
            depth: rows.depth.get(a..b).map(|d| d.to_vec()).unwrap_or_default(),
        });
    }
    Ok(out)
}

/// dataset.json's rows `[row_start, row_start + length)` of a shard of `len` rows, checked to lie in it.
fn row_range(row_start: u64, length: u64, len: usize) -> std::result::Result<(usize, usize), String> {
    match row_start.checked_add(length) {
        Some(end) if end <= len as u64 => Ok((row_start as usize, end as usize)),
        Some(end) => Err(format!("rows {row_start}..{end} but the shard has {len}")),
        None => Err(format!("rows {row_start}.. ({length} of them) but the shard has {len}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lying_row_ranges_are_errors_not_panics() {
        assert_eq!(row_range(2, 3, 5), Ok((2, 5)));
        assert_eq!(row_range(2, 4, 5), Err("rows 2..6 but the shard has 5".into()));
        assert_eq!(row_range(u64::MAX, 0, 5), Err(format!("rows {0}..{0} but the shard has 5", u64::MAX)));
        assert_eq!(row_range(1, u64::MAX, 5), Err(format!("rows 1.. ({} of them) but the shard has 5", u64::MAX)));
    }
}
