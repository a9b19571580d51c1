//! A surgforge dataset version → a LeRobot v3.0 dataset folder.

use std::path::{Path, PathBuf};

use parquet::arrow::ArrowWriter;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Value, json};
use surgforge_shard::EpisodeEntry;

use crate::error::{ExportError, Result, io_err};
use crate::info::{self, Feature, Info, Ordered};
use crate::params::{ImageStats, ImageStorage, LeRobotParams};
use crate::shard_read::{ShardRows, read_shard};
use crate::stats::{self, Histogram, Stats};
use crate::tables::{self, Column, EpisodeRow};
use crate::video::{Encoder, VideoKind};

pub const COLOR_KEY: &str = "observation.images.color";
pub const DEPTH_KEY: &str = "observation.images.depth";
/// The camera clock of each frame (not under `observation.`, so policies leave it alone).
pub const CLOCK_KEY: &str = "timestamp_ns";

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportSummary {
    pub out: PathBuf,
    pub dataset: String,
    pub version: String,
    pub fps: u32,
    pub episodes: u64,
    pub frames: u64,
    pub images: ImageStorage,
    pub depth: bool,
    /// Split → `start:end` episode range.
    pub splits: Vec<(String, String)>,
    /// Every file, relative to `out`, sorted.
    pub files: Vec<String>,
    pub bytes: u64,
    /// Largest gap between a frame's camera clock and `frame_index / fps`, seconds.
    pub max_clock_offset_s: f64,
}

const SPLIT_ORDER: [&str; 3] = ["train", "validation", "test"];

fn split_rank(s: &str) -> usize {
    SPLIT_ORDER.iter().position(|x| *x == s).unwrap_or(SPLIT_ORDER.len())
}

/// The camera rate: the median over episodes of their mean frame interval, as whole frames per second.
fn camera_fps(episodes: &[&EpisodeEntry]) -> Option<u32> {
    let mut rates: Vec<f64> = episodes
        .iter()
        .filter(|e| e.length > 1)
        .map(|e| (e.length - 1) as f64 * 1e9 / (e.last_timestamp_ns - e.first_timestamp_ns) as f64)
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    rates.sort_by(f64::total_cmp);
    rates.get(rates.len() / 2).map(|r| r.round().max(1.0) as u32)
}

struct PngFrame {
    width: u32,
    height: u32,
    channels: usize,
    /// 8-bit samples, or 16-bit as native u16 (stored in `wide`).
    narrow: Vec<u8>,
    wide: Vec<u16>,
}

/// Pixel bytes per PNG byte that no PNG exceeds: deflate makes at most 1032 bytes of each compressed
/// byte, and `EXPAND` at most 32 of each stored one (1-bit palette indices to RGBA).
const PNG_MAX_EXPANSION: usize = 1032 * 32;

/// A shard's PNG as stored (not `surgforge_demos::pixels::decode_rgb_file`, which converts any image to
/// RGB: the export copies the PNG bytes unchanged, so a frame that is not 8-bit RGB, or depth that is
/// not 16-bit grey, must be refused rather than converted).
fn decode_png(bytes: &[u8]) -> std::result::Result<PngFrame, String> {
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut r = dec.read_info().map_err(|e| format!("not a PNG: {e}"))?;
    let size = r.output_buffer_size().ok_or("PNG too large")?;
    // The header's size is believed only as far as the file could make it.
    if size > bytes.len().saturating_mul(PNG_MAX_EXPANSION) {
        let (width, height) = r.info().size();
        return Err(format!(
            "PNG header says {width}×{height} ({size} bytes of pixels), more than its {} bytes can hold",
            bytes.len()
        ));
    }
    let mut buf = vec![0; size];
    let info = r.next_frame(&mut buf).map_err(|e| format!("bad PNG data: {e}"))?;
    buf.truncate(info.buffer_size());
    let channels = info.color_type.samples();
    let (narrow, wide) = match info.bit_depth {
        png::BitDepth::Eight => (buf, vec![]),
        png::BitDepth::Sixteen => (vec![], buf.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect()),
        d => return Err(format!("unsupported PNG bit depth {d:?}")),
    };
    Ok(PngFrame { width: info.width, height: info.height, channels, narrow, wide })
}

/// The numeric features, in the order of the per-feature value lists the statistics are made from.
const NUMERIC: [&str; 8] =
    ["observation.state", "action", CLOCK_KEY, "timestamp", "frame_index", "episode_index", "index", "task_index"];

/// One feature's statistics: of the image histograms, or of its values (`values[k]`, per channel, for
/// the `k`-th of [`NUMERIC`]); integer features keep integer min and max.
fn feature_stats(name: &str, f: &Feature, color: &Histogram, depth: &Histogram, values: &[Vec<Vec<f64>>]) -> Stats {
    match name {
        COLOR_KEY => color.stats(),
        DEPTH_KEY => depth.stats(),
        other => {
            let k = NUMERIC.iter().position(|n| *n == other).unwrap_or(0);
            stats::numeric(&values[k], f.dtype == "int64")
        }
    }
}

/// LeRobot's `sample_indices(len)`: `round(linspace(0, len - 1, n))` with
/// `n = max(min(len, 100), min(int(len^0.75), 10000))`.
pub fn lerobot_sample_indices(len: usize) -> Vec<usize> {
    let min = len.min(100);
    let n = min.max(((len as f64).powf(0.75) as usize).min(10_000));
    if n <= 1 {
        return vec![0; n.min(len)];
    }
    // numpy's linspace: i * step, the last point exactly `len - 1`.
    let step = (len - 1) as f64 / (n - 1) as f64;
    (0..n).map(|i| if i == n - 1 { len - 1 } else { (i as f64 * step).round_ties_even() as usize }).collect()
}

/// LeRobot's `auto_downsample_height_width`: frames under 300 px are kept, larger ones strided to ~150.
fn lerobot_stride(width: u32, height: u32) -> usize {
    if width.max(height) < 300 {
        return 1;
    }
    (if width > height { width / 150 } else { height / 150 }).max(1) as usize
}

/// The samples of a frame that the statistics see, with `stride` in both directions.
fn strided<T: Copy>(px: &[T], width: usize, channels: usize, stride: usize) -> std::borrow::Cow<'_, [T]> {
    if stride == 1 {
        return std::borrow::Cow::Borrowed(px);
    }
    let row = width * channels;
    let mut out = vec![];
    for y in (0..px.len() / row).step_by(stride) {
        for x in (0..width).step_by(stride) {
            out.extend_from_slice(&px[y * row + x * channels..y * row + (x + 1) * channels]);
        }
    }
    std::borrow::Cow::Owned(out)
}

struct Shape {
    width: u32,
    height: u32,
}

/// Writes the LeRobot dataset of the (verified) version in `dataset_dir` into the empty folder `dest`.
pub fn write_lerobot(
    dataset_dir: &Path,
    dest: &Path,
    params: &LeRobotParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<ExportSummary> {
    params.validate().map_err(ExportError::Params)?;
    let (dj, bytes, m) = crate::shard_read::read_dataset_json(dataset_dir)?;
    if m.episodes.is_empty() {
        return Err(ExportError::Dataset { path: dj, reason: "the version has no episodes".into() });
    }
    let mut order: Vec<&EpisodeEntry> = m.episodes.iter().collect();
    order.sort_by(|a, b| {
        (split_rank(&a.split), &a.file, a.row_start).cmp(&(split_rank(&b.split), &b.file, b.row_start))
    });
    let fps = match params.fps {
        Some(f) => f,
        None => camera_fps(&order).ok_or_else(|| ExportError::Dataset {
            path: dj.clone(),
            reason: "cannot tell the frame rate (give --fps)".into(),
        })?,
    };
    let video = params.images == ImageStorage::Video;
    if video {
        crate::video::check_ffmpeg(&params.video)?;
    }
    let depth = params.depth && order.iter().all(|e| e.has_depth);
    let total_frames: u64 = order.iter().map(|e| e.length).sum();

    // Splits as episode ranges: the order puts each split's episodes together.
    let mut splits: Vec<(String, String)> = vec![];
    let mut at = 0u64;
    for name in SPLIT_ORDER {
        let n = order.iter().filter(|e| e.split == name).count() as u64;
        if n > 0 {
            splits.push((name.to_string(), format!("{at}:{}", at + n)));
            at += n;
        }
    }

    // The first frame gives the image size.
    let first = order[0];
    let sha = |file: &str| -> Result<&str> {
        m.files.iter().find(|f| f.path == file).map(|f| f.sha256.as_str()).ok_or_else(|| ExportError::Dataset {
            path: dj.clone(),
            reason: format!("episode file {file} is not in its `files`"),
        })
    };
    let first_rows = read_shard(&dataset_dir.join(&first.file), sha(&first.file)?)?;
    let probe = first_rows
        .color
        .get(first.row_start as usize)
        .ok_or_else(|| ExportError::Episode {
            key: first.key.clone(),
            file: first.file.clone(),
            reason: "no rows".into(),
        })
        .and_then(|b| {
            decode_png(b).map_err(|reason| ExportError::Episode {
                key: first.key.clone(),
                file: first.file.clone(),
                reason,
            })
        })?;
    let shape = Shape { width: probe.width, height: probe.height };
    let mut first_rows = Some((first.file.clone(), first_rows));

    let names: Vec<String> = surgforge_contract::STATE_NAMES.iter().map(|s| s.to_string()).collect();
    let vector =
        |n: &[String]| Feature { dtype: "float32".into(), shape: vec![16], names: Some(n.to_vec()), info: None };
    let image_names = Some(vec!["height".to_string(), "width".to_string(), "channels".to_string()]);
    let dq = crate::video::quantizer(&params.video);
    let mut features: Vec<(String, Feature)> =
        vec![("observation.state".into(), vector(&names)), ("action".into(), vector(&names))];
    let (h, w) = (shape.height as usize, shape.width as usize);
    let v = &params.video;
    features.push((
        COLOR_KEY.into(),
        Feature {
            dtype: if video { "video" } else { "image" }.into(),
            shape: vec![h, w, 3],
            names: image_names.clone(),
            info: video.then(|| {
                Ordered(vec![
                    ("video.height".into(), json!(h)),
                    ("video.width".into(), json!(w)),
                    ("video.codec".into(), json!(codec_name(&v.vcodec))),
                    ("video.pix_fmt".into(), json!(v.pix_fmt)),
                    ("video.is_depth_map".into(), json!(false)),
                    ("video.fps".into(), json!(fps)),
                    ("video.channels".into(), json!(3)),
                    ("has_audio".into(), json!(false)),
                ])
            }),
        },
    ));
    if depth {
        features.push((
            DEPTH_KEY.into(),
            Feature {
                dtype: if video { "video" } else { "image" }.into(),
                shape: vec![h, w, 1],
                names: image_names,
                info: video.then(|| {
                    Ordered(vec![
                        ("video.height".into(), json!(h)),
                        ("video.width".into(), json!(w)),
                        ("video.codec".into(), json!(codec_name(&v.depth_vcodec))),
                        ("video.pix_fmt".into(), json!(v.depth_pix_fmt)),
                        ("video.fps".into(), json!(fps)),
                        ("video.channels".into(), json!(1)),
                        ("has_audio".into(), json!(false)),
                        ("video.g".into(), json!(v.g)),
                        ("video.crf".into(), json!(v.crf)),
                        ("video.preset".into(), Value::Null),
                        ("video.fast_decode".into(), json!(0)),
                        ("video.video_backend".into(), json!("pyav")),
                        ("video.extra_options".into(), json!({})),
                        ("video.depth_min".into(), json!(v.depth_min_m)),
                        ("video.depth_max".into(), json!(v.depth_max_m)),
                        ("video.shift".into(), json!(v.depth_shift_m)),
                        ("video.use_log".into(), json!(v.depth_use_log)),
                        ("video.is_depth_map".into(), json!(true)),
                        ("is_depth_map".into(), json!(true)),
                    ])
                }),
            },
        ));
    }
    features.push((CLOCK_KEY.into(), Feature::scalar("int64")));
    features.extend(info::default_features());
    let schema = tables::data_schema(&features);
    let video_keys: Vec<String> = features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k.clone()).collect();

    // Data files: a new one when this episode would take the current one past the size cap.
    let cap = params.data_files_size_in_mb * 1024 * 1024;
    let vcap = params.video_files_size_in_mb * 1024 * 1024;
    let mut data: Option<(u64, ArrowWriter<std::fs::File>, PathBuf)> = None;
    let mut data_file_no = 0u64;
    let mut written_files: Vec<String> = vec![];
    let mut encoders: Vec<Option<(u64, Encoder)>> = video_keys.iter().map(|_| None).collect();
    let mut video_file_no = vec![0u64; video_keys.len()];
    let chunk_of = |n: u64| (n / params.chunks_size, n % params.chunks_size);

    let mut episode_rows: Vec<EpisodeRow> = vec![];
    // Every numeric value, per feature (NUMERIC's order) and channel, for the exact dataset statistics.
    let mut all_values: Vec<Vec<Vec<f64>>> = NUMERIC
        .iter()
        .map(|n| vec![vec![]; features.iter().find(|(k, _)| k == n).map_or(1, |(_, f)| f.shape[0])])
        .collect();
    let mut color_hist = Histogram::new(3, 256, 255.0);
    let mut depth_hist = Histogram::new(1, 65536, 1.0);
    let mut max_offset = 0f64;
    let mut index = 0i64;
    let mut done = 0u64;

    let mut i = 0;
    while i < order.len() {
        let file = &order[i].file;
        let j = order[i..].iter().position(|e| &e.file != file).map_or(order.len(), |k| i + k);
        let rows: ShardRows = match first_rows.take() {
            Some((f, rows)) if &f == file => rows,
            _ => read_shard(&dataset_dir.join(file), sha(file)?)?,
        };
        for &e in &order[i..j] {
            // The episode's rows in the shard.
            let span = e.row_start as usize..(e.row_start + e.length) as usize;
            let bad = |reason: String| ExportError::Episode { key: e.key.clone(), file: e.file.clone(), reason };
            if span.end > rows.episode_index.len() {
                return Err(bad(format!("rows {:?} past the shard's {} rows", span, rows.episode_index.len())));
            }
            if rows.episode_index[span.clone()].iter().any(|&x| x != e.episode_index) {
                return Err(bad("the shard's episode_index column disagrees with dataset.json".into()));
            }
            let ep = episode_rows.len() as i64;
            let n = span.len();
            let t0 = rows.timestamp_ns[span.start];
            for (f, r) in span.clone().enumerate() {
                let off = ((rows.timestamp_ns[r] - t0) as f64 * 1e-9 - f as f64 / fps as f64).abs();
                max_offset = max_offset.max(off);
            }
            // Frames → data file.
            let ep_bytes: u64 = span
                .clone()
                .map(|r| {
                    200 + if video {
                        0
                    } else {
                        rows.color[r].len() as u64 + rows.depth[r].as_ref().map_or(0, |d| d.len() as u64)
                    }
                })
                .sum();
            let need_new = match &data {
                None => true,
                Some((_, wr, _)) => wr.bytes_written() as u64 + wr.in_progress_size() as u64 + ep_bytes >= cap,
            };
            if need_new {
                if let Some((_, wr, path)) = data.take() {
                    wr.close().map_err(|e| ExportError::Parquet { path: path.clone(), reason: e.to_string() })?;
                    data_file_no += 1;
                }
                let (c, f) = chunk_of(data_file_no);
                let rel = info::data_file(c, f);
                let path = dest.join(&rel);
                std::fs::create_dir_all(path.parent().unwrap_or(dest)).map_err(io_err(dest))?;
                let file = std::fs::File::create(&path).map_err(io_err(&path))?;
                let wr = tables::writer(file, schema.clone())
                    .map_err(|reason| ExportError::Parquet { path: path.clone(), reason })?;
                written_files.push(rel);
                data = Some((data_file_no, wr, path));
            }
            let Some((file_no, wr, path)) = data.as_mut() else { unreachable!() };
            let frame_paths: Vec<String> = (0..n).map(|f| format!("frame-{f:06}.png")).collect();
            let timestamps: Vec<f32> = (0..n).map(|f| (f as f64 / fps as f64) as f32).collect();
            let mut cols = vec![
                Column::Vector(rows.state[span.clone()].iter().flatten().copied().collect(), 16),
                Column::Vector(rows.action[span.clone()].iter().flatten().copied().collect(), 16),
            ];
            if !video {
                cols.push(Column::Images(
                    rows.color[span.clone()].iter().map(Vec::as_slice).collect(),
                    frame_paths.clone(),
                ));
                if depth {
                    cols.push(Column::Images(
                        span.clone().map(|r| rows.depth[r].as_deref().unwrap_or_default()).collect(),
                        frame_paths,
                    ));
                }
            }
            cols.push(Column::I64(rows.timestamp_ns[span.clone()].to_vec()));
            cols.push(Column::F32(timestamps.clone()));
            cols.push(Column::I64((0..n as i64).collect()));
            cols.push(Column::I64(vec![ep; n]));
            cols.push(Column::I64((index..index + n as i64).collect()));
            cols.push(Column::I64(vec![0; n]));
            let batch =
                tables::batch(&schema, cols).map_err(|reason| ExportError::Parquet { path: path.clone(), reason })?;
            wr.write(&batch).map_err(|e| ExportError::Parquet { path: path.clone(), reason: e.to_string() })?;
            wr.flush().map_err(|e| ExportError::Parquet { path: path.clone(), reason: e.to_string() })?;
            let data_file_index = *file_no;

            // Frames → video files.
            let mut videos = vec![];
            for (k, key) in video_keys.iter().enumerate() {
                let kind = if key == DEPTH_KEY { VideoKind::Depth } else { VideoKind::Color };
                let est: u64 = span.clone()
                    .map(|r| if kind == VideoKind::Depth { rows.depth[r].as_ref().map_or(0, |d| d.len() as u64) } else { rows.color[r].len() as u64 } / 4)
                    .sum();
                let rollover = match &encoders[k] {
                    None => true,
                    Some((_, enc)) => std::fs::metadata(&enc.path).map_or(0, |m| m.len()) + est >= vcap,
                };
                if rollover {
                    if let Some((_, enc)) = encoders[k].take() {
                        enc.finish()?;
                        video_file_no[k] += 1;
                    }
                    let (c, f) = chunk_of(video_file_no[k]);
                    let rel = info::video_file(key, c, f);
                    let enc = Encoder::start(&params.video, kind, &dest.join(&rel), shape.width, shape.height, fps)?;
                    written_files.push(rel);
                    encoders[k] = Some((video_file_no[k], enc));
                }
                let Some((file_no, enc)) = encoders[k].as_mut() else { unreachable!() };
                let from = enc.frames as f64 / fps as f64;
                let (c, f) = chunk_of(*file_no);
                videos.push((c as i64, f as i64, from, from + n as f64 / fps as f64));
            }

            // Decode the frames, a block at a time in parallel (an episode's pixels are never all in
            // memory): for the image statistics and the video encoders.
            let decode = |r: usize| -> std::result::Result<(PngFrame, Option<PngFrame>), String> {
                let c = decode_png(&rows.color[r]).map_err(|e| format!("frame {}: colour: {e}", r - span.start))?;
                if (c.width, c.height, c.channels, c.narrow.is_empty()) != (shape.width, shape.height, 3, false) {
                    return Err(format!(
                        "frame {}: colour is {}×{}×{} (the export's first frame is {}×{} RGB, 8-bit)",
                        r - span.start,
                        c.width,
                        c.height,
                        c.channels,
                        shape.width,
                        shape.height
                    ));
                }
                let d = if depth {
                    let bytes =
                        rows.depth[r].as_deref().ok_or_else(|| format!("frame {}: no depth", r - span.start))?;
                    let d = decode_png(bytes).map_err(|e| format!("frame {}: depth: {e}", r - span.start))?;
                    if (d.width, d.height, d.channels, d.wide.is_empty()) != (shape.width, shape.height, 1, false) {
                        return Err(format!(
                            "frame {}: depth is not {}×{} 16-bit grey",
                            r - span.start,
                            shape.width,
                            shape.height
                        ));
                    }
                    Some(d)
                } else {
                    None
                };
                Ok((c, d))
            };
            let empty = || (Histogram::new(3, 256, 255.0), Histogram::new(1, if depth { 65536 } else { 1 }, 1.0));
            // The frames the statistics see (offsets in the episode), and the stride in each frame.
            let sampled: Vec<usize> = match params.image_stats {
                ImageStats::All => (0..n).collect(),
                ImageStats::Sample => lerobot_sample_indices(n),
            };
            let stride = match params.image_stats {
                ImageStats::All => 1,
                ImageStats::Sample => lerobot_stride(shape.width, shape.height),
            };
            let w = shape.width as usize;
            let tally = |(mut ch, mut dh): (Histogram, Histogram), (c, d): &(PngFrame, Option<PngFrame>)| {
                ch.add_u8(&strided(&c.narrow, w, 3, stride));
                if let Some(d) = d {
                    dh.add_u16(&strided(&d.wide, w, 1, stride));
                }
                (ch, dh)
            };
            let merge = |(mut a, mut b): (Histogram, Histogram), (c, d): (Histogram, Histogram)| {
                a.merge(&c);
                b.merge(&d);
                (a, b)
            };
            let (ch, dh) = if video_keys.is_empty() {
                // Images stay PNG: decode and tally in parallel, keeping no pixels.
                sampled
                    .par_iter()
                    .map(|&f| decode(span.start + f))
                    .try_fold(empty, |acc, frame| frame.map(|f| tally(acc, &f)))
                    .try_reduce(empty, |a, b| Ok(merge(a, b)))
                    .map_err(bad)?
            } else {
                let mut acc = empty();
                let mut start = span.start;
                while start < span.end {
                    let end = (start + 64).min(span.end);
                    let decoded: Vec<(PngFrame, Option<PngFrame>)> =
                        (start..end).into_par_iter().map(decode).collect::<std::result::Result<_, _>>().map_err(bad)?;
                    let first = start - span.start;
                    // `sampled` may repeat an index (LeRobot's rounding); tally each occurrence.
                    for f in sampled.iter().filter(|&&f| f >= first && f < first + decoded.len()) {
                        acc = tally(acc, &decoded[f - first]);
                    }
                    for (k, key) in video_keys.iter().enumerate() {
                        let Some((_, enc)) = encoders[k].as_mut() else { unreachable!() };
                        for (c, d) in &decoded {
                            match (key == DEPTH_KEY, d) {
                                (false, _) => enc.push(&c.narrow)?,
                                (true, Some(d)) => {
                                    let px: Vec<u8> =
                                        d.wide.iter().flat_map(|&mm| dq.quantize(mm).to_le_bytes()).collect();
                                    enc.push(&px)?
                                }
                                (true, None) => unreachable!("depth is decoded whenever it is exported"),
                            }
                        }
                    }
                    start = end;
                }
                acc
            };
            color_hist.merge(&ch);
            if depth {
                depth_hist.merge(&dh);
            }

            // Statistics: the episode's, and its values for the dataset's.
            let state_cols = |v: &[[f32; 16]]| -> Vec<Vec<f64>> {
                (0..16).map(|k| v.iter().map(|s| s[k] as f64).collect()).collect()
            };
            let per_feature: Vec<Vec<Vec<f64>>> = vec![
                state_cols(&rows.state[span.clone()]),
                state_cols(&rows.action[span.clone()]),
                vec![rows.timestamp_ns[span.clone()].iter().map(|&t| t as f64).collect()],
                vec![timestamps.iter().map(|&t| t as f64).collect()],
                vec![(0..n).map(|f| f as f64).collect()],
                vec![vec![ep as f64; n]],
                vec![(index..index + n as i64).map(|x| x as f64).collect()],
                vec![vec![0.0; n]],
            ];
            let ep_stats: Vec<Stats> =
                features.iter().map(|(name, f)| feature_stats(name, f, &ch, &dh, &per_feature)).collect();
            for (k, cols) in per_feature.into_iter().enumerate() {
                for (c, v) in cols.into_iter().enumerate() {
                    all_values[k][c].extend(v);
                }
            }
            episode_rows.push(EpisodeRow {
                episode_index: ep,
                length: n as i64,
                data_chunk: chunk_of(data_file_index).0 as i64,
                data_file: chunk_of(data_file_index).1 as i64,
                from_index: index,
                to_index: index + n as i64,
                videos,
                stats: ep_stats,
                ours_str: vec![
                    e.patient_id.clone(),
                    e.scene_id.clone(),
                    e.episode_id.clone(),
                    e.split.clone(),
                    e.key.clone(),
                ],
                ours_int: vec![e.episode_index, e.first_timestamp_ns, e.last_timestamp_ns],
            });
            index += n as i64;
            done += n as u64;
            progress(done, total_frames);
        }
        i = j;
    }
    if let Some((_, wr, path)) = data.take() {
        wr.close().map_err(|e| ExportError::Parquet { path: path.clone(), reason: e.to_string() })?;
    }
    for enc in encoders.into_iter().flatten() {
        enc.1.finish()?;
    }

    // meta/: episodes, tasks, stats, info.
    let feature_names: Vec<String> = features.iter().map(|(k, _)| k.clone()).collect();
    let write_meta = |rel: &str, bytes: &[u8]| -> Result<()> {
        let p = dest.join(rel);
        std::fs::create_dir_all(p.parent().unwrap_or(dest)).map_err(io_err(dest))?;
        std::fs::write(&p, bytes).map_err(io_err(&p))
    };
    let perr = |rel: &str| {
        let p = dest.join(rel);
        move |reason: String| ExportError::Parquet { path: p, reason }
    };
    let ep_rel = info::episodes_file(0, 0);
    let ep_batch =
        tables::episodes_batch(&episode_rows, &params.task, &feature_names, &video_keys).map_err(perr(&ep_rel))?;
    write_meta(&ep_rel, &tables::table_bytes(&ep_batch).map_err(perr(&ep_rel))?)?;
    let tasks = tables::tasks_batch(std::slice::from_ref(&params.task)).map_err(perr(info::TASKS_PATH))?;
    write_meta(info::TASKS_PATH, &tables::table_bytes(&tasks).map_err(perr(info::TASKS_PATH))?)?;
    let stats_json: Vec<(String, Value)> = features
        .iter()
        .map(|(name, f)| (name.clone(), feature_stats(name, f, &color_hist, &depth_hist, &all_values).to_json()))
        .collect();
    write_meta(info::STATS_PATH, &info::to_json4(&Ordered(stats_json)))?;
    let info = Info {
        codebase_version: info::CODEBASE_VERSION.into(),
        robot_type: Some(params.robot_type.clone()),
        total_episodes: episode_rows.len() as u64,
        total_frames,
        total_tasks: 1,
        chunks_size: params.chunks_size,
        data_files_size_in_mb: params.data_files_size_in_mb,
        video_files_size_in_mb: params.video_files_size_in_mb,
        fps,
        splits: Ordered(splits.clone()),
        data_path: info::DATA_PATH.into(),
        video_path: video.then(|| info::VIDEO_PATH.to_string()),
        features: Ordered(features),
        surgforge: Some(json!({
            "dataset": m.name,
            "version": m.version,
            "dataset_json_sha256": surgforge_shard::input::sha256_hex(&bytes),
            "position_unit": "mm",
            "orientation": "quaternion xyzw",
            "depth_unit": if depth { if video { "quantised (video.depth_* keys), mm when dequantised" } else { "mm (16-bit PNG)" } } else { "none" },
            "timestamp_ns": "camera clock of each frame, ns",
            "episodes_columns": "meta/episodes/*: surgforge/patient_id, scene_id, episode_id, split, key, source_episode_index, first_timestamp_ns, last_timestamp_ns",
            "params": params,
        })),
    };
    write_meta(info::INFO_PATH, &info::to_json4(&info))?;
    written_files.extend([
        ep_rel,
        info::TASKS_PATH.to_string(),
        info::STATS_PATH.to_string(),
        info::INFO_PATH.to_string(),
    ]);
    written_files.sort();
    let mut total = 0;
    for f in &written_files {
        let p = dest.join(f);
        total += std::fs::metadata(&p).map_err(io_err(&p))?.len();
    }
    Ok(ExportSummary {
        out: dest.to_path_buf(),
        dataset: m.name.clone(),
        version: m.version.clone(),
        fps,
        episodes: episode_rows.len() as u64,
        frames: total_frames,
        images: params.images,
        depth,
        splits,
        files: written_files,
        bytes: total,
        max_clock_offset_s: max_offset,
    })
}

/// The codec's name as LeRobot's probe reports it.
fn codec_name(encoder: &str) -> &str {
    match encoder {
        "libsvtav1" | "libaom-av1" | "librav1e" => "av1",
        "libx264" => "h264",
        "libx265" => "hevc",
        other => other,
    }
}

/// Exports the dataset version in `dataset_dir` to `out` (written beside `out`, then renamed in). Each
/// shard is checked against dataset.json's sha256 as it is read, so a damaged dataset is refused.
/// An `out` that holds an earlier export (meta/info.json) is replaced; any other non-empty `out` is
/// refused.
pub fn export_lerobot(
    dataset_dir: &Path,
    out: &Path,
    params: &LeRobotParams,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<ExportSummary> {
    if out.exists() {
        let empty = std::fs::read_dir(out).map_err(io_err(out))?.next().is_none();
        if !empty && !out.join(info::INFO_PATH).is_file() {
            return Err(ExportError::Params(format!(
                "{} exists and is not a LeRobot dataset; give an empty or new folder",
                out.display()
            )));
        }
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    let name = out.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_else(|| "lerobot".into());
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let mut summary = match write_lerobot(dataset_dir, &tmp, params, progress) {
        Ok(s) => s,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        std::fs::remove_dir_all(out).map_err(io_err(out))?;
    }
    std::fs::rename(&tmp, out).map_err(io_err(out))?;
    summary.out = out.to_path_buf();
    Ok(summary)
}

/// The `lerobot` release format: the release carries `lerobot/`, a LeRobot v3.0 export of its data
/// (`[release] formats = ["lerobot"]`, parameters in `[release.lerobot]`).
pub struct LeRobotRelease {
    pub params: LeRobotParams,
}

impl surgforge_shard::ReleaseFormat for LeRobotRelease {
    fn dir(&self) -> &str {
        "lerobot"
    }

    fn write(&self, dataset_dir: &Path, dest: &Path) -> std::result::Result<(), String> {
        write_lerobot(dataset_dir, dest, &self.params, &|_, _| {}).map(|_| ()).map_err(|e| e.to_string())
    }

    fn card(&self) -> String {
        format!(
            "## Also in this release: `lerobot/`\n\nThe same frames as a LeRobot v3.0 dataset ({}; made by surgforge-export {}): `LeRobotDataset(\"<repo_id>\", root=\"lerobot\")` or `lerobot-train --dataset.root=lerobot`. Episodes are numbered by split (see `meta/info.json` `splits`); `meta/episodes` names each one's patient, scene and source episode (`surgforge/*` columns). Its files are in SHA256SUMS too.\n",
            match self.params.images {
                ImageStorage::Parquet => "images inside the parquet files",
                ImageStorage::Video => "MP4 video",
            },
            env!("CARGO_PKG_VERSION")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lying_png_sizes_are_errors_not_allocations() {
        // 2²² × 2³⁰ RGB (12 PiB of pixels; a row fits the png crate's own limit) over 1 pixel's data.
        let mut lie = Vec::new();
        {
            let mut e = png::Encoder::new(&mut lie, 1 << 22, 1 << 30);
            e.set_color(png::ColorType::Rgb);
            e.set_depth(png::BitDepth::Eight);
            let mut w = e.write_header().unwrap();
            w.write_chunk(png::chunk::IDAT, &[0x78, 0x01, 0x63, 0x60, 0x00, 0x00, 0x00, 0x01, 0x00, 0x01]).unwrap();
        }
        let e = decode_png(&lie).err().unwrap();
        assert!(e.starts_with("PNG header says 4194304×1073741824 (13510798882111488 bytes of pixels)"), "{e}");
        // An honest PNG decodes.
        let mut ok = Vec::new();
        {
            let mut e = png::Encoder::new(&mut ok, 2, 1);
            e.set_color(png::ColorType::Rgb);
            e.set_depth(png::BitDepth::Eight);
            e.write_header().unwrap().write_image_data(&[1, 2, 3, 4, 5, 6]).unwrap();
        }
        assert_eq!(decode_png(&ok).unwrap().narrow, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn sample_indices_are_lerobots() {
        // lerobot.datasets.compute_stats.sample_indices(n): (length, first six, last three, sum)
        type Expected<'a> = (usize, usize, &'a [usize], &'a [usize], usize);
        let want: [Expected; 7] = [
            (1, 1, &[0], &[0], 0),
            (99, 99, &[0, 1, 2, 3, 4, 5], &[96, 97, 98], 4851),
            (150, 100, &[0, 2, 3, 5, 6, 8], &[146, 147, 149], 7450),
            (250, 100, &[0, 3, 5, 8, 10, 13], &[244, 246, 249], 12450),
            (1000, 177, &[0, 6, 11, 17, 23, 28], &[988, 993, 999], 88412),
            (5000, 594, &[0, 8, 17, 25, 34, 42], &[4982, 4991, 4999], 1484703),
            (12345, 1171, &[0, 11, 21, 32, 42, 53], &[12323, 12333, 12344], 7227412),
        ];
        for (n, len, first, last, sum) in want {
            let v = lerobot_sample_indices(n);
            assert_eq!(v.len(), len, "{n}");
            assert_eq!(&v[..first.len()], first, "{n}");
            assert_eq!(&v[v.len() - last.len()..], last, "{n}");
            assert_eq!(v.iter().sum::<usize>(), sum, "{n}");
        }
        assert_eq!(lerobot_stride(224, 224), 1);
        assert_eq!(lerobot_stride(640, 480), 4);
        let px: Vec<u8> = (0..4 * 4 * 3).map(|i| i as u8).collect();
        assert_eq!(&*strided(&px, 4, 3, 2), &[0, 1, 2, 6, 7, 8, 24, 25, 26, 30, 31, 32]);
    }
}
