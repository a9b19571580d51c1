//! One patient's parquet shard: its episodes' frames, one row each, in (episode, frame) order.
//!
//! Fixed writer settings (zstd at the configured level, row groups of `row_group_rows`, page
//! statistics on the scalar columns, none and no dictionary on the PNG blobs) make the bytes a
//! function of the rows alone.

use std::io::Write;
use std::sync::Arc;

use arrow_array::builder::BinaryBuilder;
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_buffer::NullBuffer;
use arrow_schema::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use surgforge_demos::STATE_NAMES;

use crate::features::{CAMERA_POSE, frame_features, huggingface_metadata};
use crate::input::{EpisodeInput, LoadedImages};
use crate::params::ShardParams;

/// The episode's rows, as the shard writer takes them.
pub(crate) struct ShardEpisode<'a> {
    pub input: &'a EpisodeInput,
    pub images: &'a LoadedImages,
    pub episode_index: i64,
    /// `index` of its first frame.
    pub index_start: i64,
    pub split: &'a str,
}

fn image_fields() -> Fields {
    Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)])
}

/// `datasets`' `List(Value("float32"), length=16)`: a fixed-size list with a nullable `item`.
fn state_list_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), 16)
}

/// The arrow schema of every shard, with the `huggingface` and `surgforge` metadata. Every field is
/// nullable, as Hugging Face `datasets` declares the features it reads them as: it uses the
/// `huggingface` metadata only for fields equal to its own (so `observation.image` becomes an
/// `Image`, not a `{bytes, path}` dict). Only `observation.depth` and `observation.camera_pose` hold
/// nulls; the latter is there only with `camera_pose` (see [`frame_features`]).
pub fn frame_schema(camera_pose: bool) -> SchemaRef {
    let mut fields = vec![
        Field::new("index", DataType::Int64, true),
        Field::new("episode_index", DataType::Int64, true),
        Field::new("frame_index", DataType::Int64, true),
        Field::new("timestamp", DataType::Float64, true),
        Field::new("timestamp_ns", DataType::Int64, true),
        Field::new("episode_id", DataType::Utf8, true),
        Field::new("patient_id", DataType::Utf8, true),
        Field::new("scene_id", DataType::Utf8, true),
        Field::new("split", DataType::Utf8, true),
        Field::new("observation.image", DataType::Struct(image_fields()), true),
        Field::new("observation.depth", DataType::Struct(image_fields()), true),
        Field::new("observation.state", state_list_type(), true),
        Field::new("action", state_list_type(), true),
    ];
    for n in STATE_NAMES {
        fields.push(Field::new(format!("observation.state.{n}"), DataType::Float32, true));
    }
    if camera_pose {
        fields.push(Field::new(CAMERA_POSE, camera_pose_type(), true));
    }
    debug_assert_eq!(fields.len(), frame_features(camera_pose).len());
    // On the arrow schema (not only the file's key-value list), so that pyarrow's
    // `schema.metadata` and Hugging Face `datasets` see it.
    // (arrow's `Metadata` keeps keys sorted, so the encoded ARROW:schema is deterministic)
    let metadata: std::collections::HashMap<String, String> =
        key_value_metadata(camera_pose).into_iter().filter_map(|kv| Some((kv.key, kv.value?))).collect();
    Arc::new(Schema::new_with_metadata(fields, metadata))
}

/// `datasets`' `List(Value("float64"), length=7)`.
fn camera_pose_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float64, true)), 7)
}

/// The shard's key-value metadata: `huggingface` (features for `datasets`) and `surgforge`
/// (dataset.json's feature list, with units).
fn key_value_metadata(camera_pose: bool) -> Vec<KeyValue> {
    let ours = serde_json::json!({
        "format": "surgforge-shard",
        "shard_version": crate::VERSION,
        "depth_unit": "mm",
        "position_unit": "mm",
        "features": frame_features(camera_pose),
    });
    vec![
        KeyValue::new("huggingface".into(), huggingface_metadata(camera_pose)),
        KeyValue::new("surgforge".into(), ours.to_string()),
    ]
}

fn writer_properties(params: &ShardParams, camera_pose: bool) -> Result<WriterProperties, String> {
    let level = ZstdLevel::try_new(params.zstd_level).map_err(|e| e.to_string())?;
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_row_count(Some(params.row_group_rows))
        .set_statistics_enabled(EnabledStatistics::Page)
        .set_created_by(format!("surgforge-shard {} (parquet-rs 60)", crate::VERSION))
        .set_key_value_metadata(Some(key_value_metadata(camera_pose)));
    for col in ["observation.image", "observation.depth"] {
        for leaf in ["bytes", "path"] {
            let path = ColumnPath::new(vec![col.to_string(), leaf.to_string()]);
            b = b.set_column_dictionary_enabled(path.clone(), false);
            if leaf == "bytes" {
                b = b.set_column_statistics_enabled(path.clone(), EnabledStatistics::None);
                if !params.compress_images {
                    b = b.set_column_compression(path, Compression::UNCOMPRESSED);
                }
            }
        }
    }
    Ok(b.build())
}

fn image_struct(
    bytes: Vec<Option<&[u8]>>,
    paths: Vec<Option<String>>,
    valid: Option<Vec<bool>>,
) -> Result<ArrayRef, String> {
    // Sized up front: growing the values buffer by doubling would copy the PNG bytes again.
    let mut blobs = BinaryBuilder::with_capacity(bytes.len(), bytes.iter().flatten().map(|b| b.len()).sum());
    for b in bytes {
        blobs.append_option(b);
    }
    let arrays: Vec<ArrayRef> = vec![Arc::new(blobs.finish()), Arc::new(StringArray::from(paths))];
    let nulls = valid.map(NullBuffer::from);
    Ok(Arc::new(StructArray::try_new(image_fields(), arrays, nulls).map_err(|e| e.to_string())?))
}

fn state_list(values: Vec<f32>) -> Result<ArrayRef, String> {
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    Ok(Arc::new(
        FixedSizeListArray::try_new(item, 16, Arc::new(Float32Array::from(values)), None).map_err(|e| e.to_string())?,
    ))
}

/// One row per frame of `rows` (frame `f` of episode `e`), as an arrow batch.
fn batch(rows: &[(&ShardEpisode, usize)], camera_pose: bool) -> Result<RecordBatch, String> {
    let col_i64 = |g: &dyn Fn(&ShardEpisode, usize) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from(rows.iter().map(|(e, f)| g(e, *f)).collect::<Vec<_>>()))
    };
    let col_str = |v: Vec<&str>| -> ArrayRef { Arc::new(StringArray::from(v)) };
    let path = |e: &ShardEpisode, kind: &str, f: usize| {
        format!("{}/{}/{kind}/{f:06}.png", e.input.patient_id, e.input.episode_id)
    };
    let mut cols: Vec<ArrayRef> = vec![
        col_i64(&|e, f| e.index_start + f as i64),
        col_i64(&|e, _| e.episode_index),
        col_i64(&|_, f| f as i64),
        Arc::new(Float64Array::from(
            rows.iter()
                .map(|(e, f)| (e.input.timestamps_ns[*f] - e.input.timestamps_ns[0]) as f64 * 1e-9)
                .collect::<Vec<_>>(),
        )),
        col_i64(&|e, f| e.input.timestamps_ns[f]),
        col_str(rows.iter().map(|(e, _)| e.input.episode_id.as_str()).collect()),
        col_str(rows.iter().map(|(e, _)| e.input.patient_id.as_str()).collect()),
        col_str(rows.iter().map(|(e, _)| e.input.scene_id.as_str()).collect()),
        col_str(rows.iter().map(|(e, _)| e.split).collect()),
        image_struct(
            rows.iter().map(|(e, f)| Some(e.images.color[*f].as_slice())).collect(),
            rows.iter().map(|(e, f)| Some(path(e, "color", *f))).collect(),
            None,
        )?,
    ];
    let has_depth: Vec<bool> =
        rows.iter().map(|(e, f)| e.images.depth.as_ref().is_some_and(|d| !d[*f].is_empty())).collect();
    cols.push(image_struct(
        rows.iter()
            .zip(&has_depth)
            .map(|((e, f), &h)| if h { e.images.depth.as_ref().map(|d| d[*f].as_slice()) } else { None })
            .collect(),
        rows.iter().zip(&has_depth).map(|((e, f), &h)| h.then(|| path(e, "depth", *f))).collect(),
        if has_depth.iter().all(|&h| h) { None } else { Some(has_depth.clone()) },
    )?);
    cols.push(state_list(rows.iter().flat_map(|(e, f)| e.input.states[*f]).collect())?);
    cols.push(state_list(rows.iter().flat_map(|(e, f)| e.input.actions[*f]).collect())?);
    for k in 0..16 {
        cols.push(Arc::new(Float32Array::from(rows.iter().map(|(e, f)| e.input.states[*f][k]).collect::<Vec<_>>())));
    }
    if camera_pose {
        let poses: Vec<Option<&[f64; 7]>> =
            rows.iter().map(|(e, f)| e.input.camera_poses.as_ref().map(|p| &p[*f])).collect();
        let values: Vec<f64> = poses.iter().flat_map(|p| p.copied().unwrap_or([0.0; 7])).collect();
        let valid: Vec<bool> = poses.iter().map(Option::is_some).collect();
        let nulls = (!valid.iter().all(|&v| v)).then(|| NullBuffer::from(valid));
        let item = Arc::new(Field::new("item", DataType::Float64, true));
        cols.push(Arc::new(
            FixedSizeListArray::try_new(item, 7, Arc::new(Float64Array::from(values)), nulls)
                .map_err(|e| e.to_string())?,
        ));
    }
    RecordBatch::try_new(frame_schema(camera_pose), cols).map_err(|e| e.to_string())
}

/// Writes the parquet bytes of a shard holding `episodes` in order to `out`, and returns it; with
/// the `observation.camera_pose` column when `camera_pose`.
pub(crate) fn write_shard<W: Write + Send>(
    episodes: &[ShardEpisode],
    params: &ShardParams,
    camera_pose: bool,
    out: W,
) -> Result<W, String> {
    let props = writer_properties(params, camera_pose)?;
    let mut w = ArrowWriter::try_new(out, frame_schema(camera_pose), Some(props)).map_err(|e| e.to_string())?;
    let rows: Vec<(&ShardEpisode, usize)> =
        episodes.iter().flat_map(|e| (0..e.input.frames()).map(move |f| (e, f))).collect();
    for chunk in rows.chunks(params.row_group_rows) {
        w.write(&batch(chunk, camera_pose)?).map_err(|e| e.to_string())?;
    }
    w.into_inner().map_err(|e| e.to_string())
}
