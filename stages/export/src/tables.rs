//! The parquet tables of a LeRobot dataset: data files (frames), `meta/episodes/…` and
//! `meta/tasks.parquet`, with the arrow types and Hugging Face metadata `datasets` itself writes.

use std::collections::HashMap;
use std::io::Write;
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, FieldRef, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;
use serde_json::{Value, json};

use crate::info::Feature;
use crate::stats::Stats;

fn element(dt: DataType) -> FieldRef {
    Arc::new(Field::new("element", dt, true))
}

pub(crate) fn image_fields() -> Fields {
    Fields::from(vec![Field::new("bytes", DataType::Binary, true), Field::new("path", DataType::Utf8, true)])
}

/// The arrow type `datasets` gives a LeRobot feature (`get_hf_features_from_features`): `Image` →
/// struct{bytes, path}; shape `[1]` → the value; shape `[n]` → `List(length = n)`, a fixed-size list
/// with a nullable `element`. Every field is nullable, as `datasets` declares them (it uses the
/// `huggingface` metadata only where the file's fields equal its own).
fn arrow_type(f: &Feature) -> DataType {
    let value = match f.dtype.as_str() {
        "float32" => DataType::Float32,
        "float64" => DataType::Float64,
        "int64" => DataType::Int64,
        "string" => DataType::Utf8,
        "image" => return DataType::Struct(image_fields()),
        other => unreachable!("feature dtype {other} is not written by this crate"),
    };
    match f.shape.as_slice() {
        [1] => value,
        [n] => DataType::FixedSizeList(element(value), *n as i32),
        _ => unreachable!("only scalar and vector features are written"),
    }
}

/// `{"info": {"features": …}}` as `datasets` 4–5 writes it.
fn hf_feature(f: &Feature) -> Value {
    if f.dtype == "image" {
        return json!({"_type": "Image"});
    }
    let value = json!({"dtype": f.dtype, "_type": "Value"});
    match f.shape.as_slice() {
        [1] => value,
        [n] => json!({"feature": value, "length": n, "_type": "List"}),
        _ => unreachable!(),
    }
}

/// The data files' schema: every non-video feature, in order, with the `huggingface` metadata.
pub(crate) fn data_schema(features: &[(String, Feature)]) -> SchemaRef {
    let mut fields = vec![];
    let mut hf = vec![];
    for (name, f) in features.iter().filter(|(_, f)| f.dtype != "video") {
        fields.push(Field::new(name, arrow_type(f), true));
        hf.push(format!("{}:{}", Value::String(name.clone()), hf_feature(f)));
    }
    let meta = format!(r#"{{"info":{{"features":{{{}}}}}}}"#, hf.join(","));
    Arc::new(Schema::new_with_metadata(fields, HashMap::from([("huggingface".to_string(), meta)])))
}

fn kv(schema: &Schema) -> Vec<KeyValue> {
    let mut v: Vec<KeyValue> = schema.metadata().iter().map(|(k, v)| KeyValue::new(k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.key.cmp(&b.key));
    v
}

/// Fixed settings, so the bytes are a function of the rows: zstd level 3, no compression on the
/// PNG blobs (already deflated), row groups of at most 1,000 rows and one per episode at least.
fn props(schema: &Schema, blob_columns: &[&str]) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).unwrap_or_default()))
        .set_max_row_group_row_count(Some(1000))
        .set_statistics_enabled(EnabledStatistics::Page)
        .set_created_by(format!("surgforge-export {}", env!("CARGO_PKG_VERSION")))
        .set_key_value_metadata(Some(kv(schema)));
    for col in blob_columns {
        for leaf in ["bytes", "path"] {
            let path = ColumnPath::new(vec![col.to_string(), leaf.to_string()]);
            b = b.set_column_dictionary_enabled(path.clone(), false);
            if leaf == "bytes" {
                b = b
                    .set_column_statistics_enabled(path.clone(), EnabledStatistics::None)
                    .set_column_compression(path, Compression::UNCOMPRESSED);
            }
        }
    }
    b.build()
}

pub(crate) fn writer<W: Write + Send>(out: W, schema: SchemaRef) -> Result<ArrowWriter<W>, String> {
    let blobs: Vec<&str> = schema
        .fields()
        .iter()
        .filter(|f| matches!(f.data_type(), DataType::Struct(_)))
        .map(|f| f.name().as_str())
        .collect();
    let p = props(&schema, &blobs);
    ArrowWriter::try_new(out, schema.clone(), Some(p)).map_err(|e| e.to_string())
}

/// One column of frames.
pub(crate) enum Column<'a> {
    F32(Vec<f32>),
    I64(Vec<i64>),
    /// Row-major, `n` values per row.
    Vector(Vec<f32>, usize),
    /// PNG bytes and the path `datasets` records (`frame-XXXXXX.png`).
    Images(Vec<&'a [u8]>, Vec<String>),
}

pub(crate) fn batch(schema: &SchemaRef, columns: Vec<Column<'_>>) -> Result<RecordBatch, String> {
    let arrays: Vec<ArrayRef> = columns
        .into_iter()
        .map(|c| -> Result<ArrayRef, String> {
            Ok(match c {
                Column::F32(v) => Arc::new(Float32Array::from(v)),
                Column::I64(v) => Arc::new(Int64Array::from(v)),
                Column::Vector(v, n) => Arc::new(
                    FixedSizeListArray::try_new(
                        element(DataType::Float32),
                        n as i32,
                        Arc::new(Float32Array::from(v)),
                        None,
                    )
                    .map_err(|e| e.to_string())?,
                ),
                Column::Images(bytes, paths) => {
                    let mut b = BinaryBuilder::with_capacity(bytes.len(), bytes.iter().map(|b| b.len()).sum());
                    for x in &bytes {
                        b.append_value(x);
                    }
                    let arrays: Vec<ArrayRef> = vec![Arc::new(b.finish()), Arc::new(StringArray::from(paths))];
                    Arc::new(StructArray::try_new(image_fields(), arrays, None).map_err(|e| e.to_string())?)
                }
            })
        })
        .collect::<Result<_, _>>()?;
    RecordBatch::try_new(schema.clone(), arrays).map_err(|e| e.to_string())
}

/// Where an episode is in a video stream: chunk, file, from_timestamp, to_timestamp (s).
pub(crate) type VideoSpan = (i64, i64, f64, f64);

/// One row of `meta/episodes/…parquet`.
pub(crate) struct EpisodeRow {
    pub episode_index: i64,
    pub length: i64,
    pub data_chunk: i64,
    pub data_file: i64,
    pub from_index: i64,
    pub to_index: i64,
    /// Per video key: chunk, file, from_timestamp, to_timestamp.
    pub videos: Vec<VideoSpan>,
    /// Per feature, in feature order.
    pub stats: Vec<Stats>,
    /// `surgforge/…` string columns (patient, scene, episode id, split, key), then integer ones.
    pub ours_str: Vec<String>,
    pub ours_int: Vec<i64>,
}

pub(crate) const OURS_STR: [&str; 5] = ["patient_id", "scene_id", "episode_id", "split", "key"];
pub(crate) const OURS_INT: [&str; 3] = ["source_episode_index", "first_timestamp_ns", "last_timestamp_ns"];

fn list_f64() -> ListBuilder<Float64Builder> {
    ListBuilder::new(Float64Builder::new()).with_field(element(DataType::Float64))
}
fn list_i64() -> ListBuilder<Int64Builder> {
    ListBuilder::new(Int64Builder::new()).with_field(element(DataType::Int64))
}

/// The episodes table: LeRobot's columns in its order (episode_index, tasks, length, data/…,
/// dataset_from/to_index, videos/…, stats/<feature>/<stat>, meta/episodes/…), then `surgforge/…`.
pub(crate) fn episodes_batch(
    rows: &[EpisodeRow],
    task: &str,
    stat_features: &[String],
    video_keys: &[String],
) -> Result<RecordBatch, String> {
    let mut fields: Vec<Field> = vec![];
    let mut arrays: Vec<ArrayRef> = vec![];
    let mut push = |name: String, a: ArrayRef| {
        fields.push(Field::new(name, a.data_type().clone(), true));
        arrays.push(a);
    };
    let int_col =
        |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef { Arc::new(Int64Array::from_iter_values(rows.iter().map(f))) };
    push("episode_index".into(), int_col(&|r| r.episode_index));
    let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(element(DataType::Utf8));
    for _ in rows {
        tasks.values().append_value(task);
        tasks.append(true);
    }
    push("tasks".into(), Arc::new(tasks.finish()));
    push("length".into(), int_col(&|r| r.length));
    push("data/chunk_index".into(), int_col(&|r| r.data_chunk));
    push("data/file_index".into(), int_col(&|r| r.data_file));
    push("dataset_from_index".into(), int_col(&|r| r.from_index));
    push("dataset_to_index".into(), int_col(&|r| r.to_index));
    for (k, key) in video_keys.iter().enumerate() {
        push(format!("videos/{key}/chunk_index"), int_col(&|r| r.videos[k].0));
        push(format!("videos/{key}/file_index"), int_col(&|r| r.videos[k].1));
        let f = |g: &dyn Fn(&VideoSpan) -> f64| -> ArrayRef {
            Arc::new(arrow_array::Float64Array::from_iter_values(rows.iter().map(|r| g(&r.videos[k]))))
        };
        push(format!("videos/{key}/from_timestamp"), f(&|v| v.2));
        push(format!("videos/{key}/to_timestamp"), f(&|v| v.3));
    }
    for (fi, feat) in stat_features.iter().enumerate() {
        let Some(first) = rows.first().map(|r| &r.stats[fi]) else { break };
        let entries: Vec<_> = rows.iter().map(|r| r.stats[fi].entries()).collect();
        for (si, (stat, _, ints)) in first.entries().into_iter().enumerate() {
            let name = format!("stats/{feat}/{stat}");
            let values = |r: usize| entries[r][si].1.clone();
            let array: ArrayRef = if ints {
                let mut b = list_i64();
                for r in 0..rows.len() {
                    values(r).iter().for_each(|x| b.values().append_value(*x as i64));
                    b.append(true);
                }
                Arc::new(b.finish())
            } else if first.image {
                let mut b = ListBuilder::new(
                    ListBuilder::new(list_f64()).with_field(element(DataType::List(element(DataType::Float64)))),
                )
                .with_field(element(DataType::List(element(DataType::List(element(DataType::Float64))))));
                for r in 0..rows.len() {
                    for x in values(r) {
                        b.values().values().values().append_value(x);
                        b.values().values().append(true);
                        b.values().append(true);
                    }
                    b.append(true);
                }
                Arc::new(b.finish())
            } else {
                let mut b = list_f64();
                for r in 0..rows.len() {
                    values(r).into_iter().for_each(|x| b.values().append_value(x));
                    b.append(true);
                }
                Arc::new(b.finish())
            };
            push(name, array);
        }
    }
    push("meta/episodes/chunk_index".into(), int_col(&|_| 0));
    push("meta/episodes/file_index".into(), int_col(&|_| 0));
    for (k, name) in OURS_STR.iter().enumerate() {
        push(format!("surgforge/{name}"), Arc::new(StringArray::from_iter_values(rows.iter().map(|r| &r.ours_str[k]))));
    }
    for (k, name) in OURS_INT.iter().enumerate() {
        push(format!("surgforge/{name}"), int_col(&|r| r.ours_int[k]));
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays).map_err(|e| e.to_string())
}

/// `meta/tasks.parquet` as pandas writes `DataFrame({"task_index": …}, index=tasks)`: the task
/// strings are the (unnamed) index, so `pd.read_parquet` gives LeRobot its `tasks.iloc[i].name`.
pub(crate) fn tasks_batch(tasks: &[String]) -> Result<RecordBatch, String> {
    let pandas = json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "str", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "str", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "surgforge-export", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema = Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("__index_level_0__", DataType::LargeUtf8, true),
        ],
        HashMap::from([("pandas".to_string(), pandas.to_string())]),
    );
    RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(LargeStringArray::from_iter_values(tasks)),
        ],
    )
    .map_err(|e| e.to_string())
}

/// A whole small table (episodes, tasks) as parquet bytes.
pub(crate) fn table_bytes(batch: &RecordBatch) -> Result<Vec<u8>, String> {
    let mut w = writer(Vec::new(), batch.schema())?;
    w.write(batch).map_err(|e| e.to_string())?;
    w.into_inner().map_err(|e| e.to_string())
}
