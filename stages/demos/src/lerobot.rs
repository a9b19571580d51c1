//! A LeRobot v3.0 dataset folder as a recording source: each of its episodes becomes a recording
//! (colour, optional depth, the two tools' poses, cutting flag and jaw from the state vector), so
//! LeRobot and Open-H-style data flow into our episodes, datasets and scenes.
//!
//! Which elements of the state vector are ours is `[stages.demos.lerobot]` ([`LeRobotSource`]):
//! by default the feature `observation.state` with surgforge's 16 names (what `surgforge-export`
//! writes, so an export reads back as the same episodes). Images come from image features (PNG in
//! the parquet) or video features (decoded by the system's `ffmpeg`; depth videos dequantised
//! with the quantiser their `info` records, as LeRobot 0.6 writes them). Frame times are the
//! `timestamp_ns` column when there is one (our exports keep the camera clock there), else
//! `timestamp` (seconds from the episode's start).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;
use surgforge_contract::STATE_NAMES;

use crate::error::{DemoError, Result};
use crate::lerobot_info::{DepthQuantizer, Info};
use crate::mapping::DemoMapping;
use crate::pixels::{self, DepthImage, RgbImage};
use crate::series::{Recording, Track};

/// `[stages.demos.lerobot]`: how a LeRobot dataset's features become our recording.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LeRobotSource {
    /// The vector feature holding the tool state.
    pub state_feature: String,
    /// For each of our 16 state values (cauter x y z qx qy qz qw, grasper x y z qx qy qz qw,
    /// cauter_cutting, grasper_jaw), the name of the source element (from the feature's `names`),
    /// e.g. Open-H dVRK: `psm1_pose.position.x`, …, `psm2_jaw`.
    pub state_names: Vec<String>,
    /// The colour camera's feature (image or video).
    pub color_key: String,
    /// The depth feature; `""`: none.
    pub depth_key: String,
    /// Millimetres per unit of the positions (1000 for metres).
    pub position_mm_per_unit: f64,
    /// A source value above this turns cutting on.
    pub cutting_threshold: f64,
    /// The video decoder.
    pub ffmpeg: String,
}

impl Default for LeRobotSource {
    fn default() -> Self {
        LeRobotSource {
            state_feature: "observation.state".into(),
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            color_key: "observation.images.color".into(),
            depth_key: "observation.images.depth".into(),
            position_mm_per_unit: 1.0,
            cutting_threshold: 0.5,
            ffmpeg: "ffmpeg".into(),
        }
    }
}

impl LeRobotSource {
    pub fn is_default(&self) -> bool {
        *self == LeRobotSource::default()
    }
}

/// A folder with `meta/info.json`.
pub fn is_lerobot_dir(path: &Path) -> bool {
    path.is_dir() && path.join(crate::lerobot_info::INFO_PATH).is_file()
}

fn bad(path: &Path, reason: impl Into<String>) -> DemoError {
    DemoError::Container { path: path.to_path_buf(), reason: reason.into() }
}

/// `dir/*/*.parquet`, sorted (LeRobot's `load_nested_dataset` glob); none when `dir` is missing.
fn parquet_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = vec![];
    let Ok(chunks) = std::fs::read_dir(dir) else { return out };
    for c in chunks.flatten() {
        if let Ok(files) = std::fs::read_dir(c.path()) {
            out.extend(files.flatten().map(|f| f.path()).filter(|p| p.extension().is_some_and(|e| e == "parquet")));
        }
    }
    out.sort();
    out
}

fn read_batches(path: &Path) -> Result<Vec<RecordBatch>> {
    let file = std::fs::File::open(path).map_err(|e| bad(path, e.to_string()))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| bad(path, format!("not a parquet file: {e}")))?;
    reader.collect::<std::result::Result<Vec<_>, _>>().map_err(|e| bad(path, format!("parquet: {e}")))
}

fn ints(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<i64>> {
    let c = b.column_by_name(name).ok_or_else(|| bad(path, format!("no column `{name}`")))?;
    c.as_primitive_opt::<Int64Type>()
        .map(|a| a.values().to_vec())
        .ok_or_else(|| bad(path, format!("`{name}` is not int64")))
}

fn floats(c: &ArrayRef) -> Option<Vec<f64>> {
    if let Some(a) = c.as_primitive_opt::<Float32Type>() {
        return Some(a.values().iter().map(|&v| v as f64).collect());
    }
    c.as_primitive_opt::<Float64Type>().map(|a| a.values().to_vec())
}

/// Rows of a vector column (fixed-size or variable list of float32/float64).
fn vectors(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let c = b.column_by_name(name).ok_or_else(|| bad(path, format!("no column `{name}`")))?;
    let (values, offsets): (ArrayRef, Vec<usize>) = if let Some(l) = c.as_fixed_size_list_opt() {
        let n = l.value_length() as usize;
        (l.values().clone(), (0..=l.len()).map(|i| (i + l.offset()) * n).collect())
    } else if let Some(l) = c.as_list_opt::<i32>() {
        (l.values().clone(), l.value_offsets().iter().map(|&o| o as usize).collect())
    } else {
        return Err(bad(path, format!("`{name}` is not a list column")));
    };
    let v = floats(&values).ok_or_else(|| bad(path, format!("`{name}` items are not float32/float64")))?;
    Ok(offsets.windows(2).map(|w| v[w[0]..w[1]].to_vec()).collect())
}

fn image_bytes(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Option<Vec<u8>>>> {
    let c = b.column_by_name(name).ok_or_else(|| bad(path, format!("no column `{name}`")))?;
    let s = c.as_struct_opt().ok_or_else(|| bad(path, format!("`{name}` is not an image struct")))?;
    let bytes = s.column_by_name("bytes").ok_or_else(|| bad(path, format!("`{name}` has no `bytes`")))?;
    let get = |i: usize| -> Option<Vec<u8>> {
        if !s.is_valid(i) || !bytes.is_valid(i) {
            return None;
        }
        bytes
            .as_binary_opt::<i32>()
            .map(|a| a.value(i).to_vec())
            .or_else(|| bytes.as_binary_opt::<i64>().map(|a| a.value(i).to_vec()))
    };
    Ok((0..s.len()).map(get).collect())
}

/// An episode's length, its id (our exports' `surgforge/episode_id`) and, per video key, the chunk,
/// file and first timestamp of its frames.
type EpisodeMeta = (i64, Option<String>, BTreeMap<String, (i64, i64, f64)>);

/// One episode's rows.
#[derive(Default)]
struct Rows {
    frame: Vec<i64>,
    t_ns: Vec<i64>,
    state: Vec<Vec<f64>>,
    color: Vec<Option<Vec<u8>>>,
    depth: Vec<Option<Vec<u8>>>,
}

/// Reads every episode of the LeRobot dataset at `dir` as `(episode name, recording)`, in episode order.
pub(crate) fn read_lerobot(dir: &Path, src: &LeRobotSource, m: &DemoMapping) -> Result<Vec<(String, Recording)>> {
    let info_path = dir.join(crate::lerobot_info::INFO_PATH);
    let text = std::fs::read_to_string(&info_path).map_err(|e| bad(&info_path, e.to_string()))?;
    let info: Info =
        serde_json::from_str(&text).map_err(|e| bad(&info_path, format!("not a LeRobot info.json: {e}")))?;
    if !info.codebase_version.starts_with("v3.") {
        return Err(bad(&info_path, format!("codebase_version {} (this reader takes v3.x)", info.codebase_version)));
    }
    if src.state_names.len() != 16 {
        return Err(bad(
            &info_path,
            format!("[stages.demos.lerobot] state_names has {} names, not 16", src.state_names.len()),
        ));
    }
    let names = info
        .features
        .get(&src.state_feature)
        .and_then(|f| f.names.clone())
        .ok_or_else(|| bad(&info_path, format!("no vector feature `{}` with element names", src.state_feature)))?;
    let pick: Vec<usize> = src
        .state_names
        .iter()
        .map(|n| {
            names.iter().position(|x| x == n).ok_or_else(|| {
                bad(&info_path, format!("`{}` has no element `{n}` (it has {})", src.state_feature, names.join(", ")))
            })
        })
        .collect::<Result<_>>()?;
    let color =
        info.features.get(&src.color_key).ok_or_else(|| bad(&info_path, format!("no feature `{}`", src.color_key)))?;
    let depth = (!src.depth_key.is_empty()).then(|| info.features.get(&src.depth_key)).flatten();
    let has_clock = info.features.get("timestamp_ns").is_some_and(|f| f.dtype == "int64");

    // Episodes metadata: names and video spans.
    let mut episodes: BTreeMap<i64, EpisodeMeta> = BTreeMap::new();
    for p in parquet_files(&dir.join("meta/episodes")) {
        for b in read_batches(&p)? {
            let idx = ints(&b, "episode_index", &p)?;
            let len = ints(&b, "length", &p)?;
            let ids = b.column_by_name("surgforge/episode_id").and_then(|c| c.as_string_opt::<i32>().cloned());
            for (r, e) in idx.iter().enumerate() {
                let mut videos = BTreeMap::new();
                for key in [&src.color_key, &src.depth_key] {
                    let col = |s: &str| b.column_by_name(&format!("videos/{key}/{s}")).cloned();
                    if let (Some(c), Some(f), Some(from)) =
                        (col("chunk_index"), col("file_index"), col("from_timestamp"))
                    {
                        let c = c.as_primitive_opt::<Int64Type>().map(|a| a.value(r));
                        let f = f.as_primitive_opt::<Int64Type>().map(|a| a.value(r));
                        let from = floats(&from).map(|v| v[r]);
                        if let (Some(c), Some(f), Some(from)) = (c, f, from) {
                            videos.insert(key.clone(), (c, f, from));
                        }
                    }
                }
                episodes.insert(*e, (len[r], ids.as_ref().map(|a| a.value(r).to_string()), videos));
            }
        }
    }
    if episodes.is_empty() {
        return Err(bad(dir, "no episodes in meta/episodes/"));
    }

    // Frames.
    let mut rows: BTreeMap<i64, Rows> = BTreeMap::new();
    for p in parquet_files(&dir.join("data")) {
        for b in read_batches(&p)? {
            let ep = ints(&b, "episode_index", &p)?;
            let frame = ints(&b, "frame_index", &p)?;
            let ts: Vec<i64> = if has_clock {
                ints(&b, "timestamp_ns", &p)?
            } else {
                let c = b.column_by_name("timestamp").ok_or_else(|| bad(&p, "no column `timestamp`"))?;
                floats(c)
                    .ok_or_else(|| bad(&p, "`timestamp` is not float"))?
                    .iter()
                    .map(|t| (t * 1e9).round() as i64)
                    .collect()
            };
            let state = vectors(&b, &src.state_feature, &p)?;
            let col = if color.dtype == "image" { Some(image_bytes(&b, &src.color_key, &p)?) } else { None };
            let dep = match depth {
                Some(d) if d.dtype == "image" => Some(image_bytes(&b, &src.depth_key, &p)?),
                _ => None,
            };
            for r in 0..b.num_rows() {
                let e = rows.entry(ep[r]).or_default();
                e.frame.push(frame[r]);
                e.t_ns.push(ts[r]);
                e.state.push(state[r].clone());
                e.color.push(col.as_ref().and_then(|c| c[r].clone()));
                e.depth.push(dep.as_ref().and_then(|c| c[r].clone()));
            }
        }
    }

    let mut decoded_videos: BTreeMap<(String, i64, i64), Vec<u8>> = BTreeMap::new();
    let mut out = vec![];
    for (e, (len, id, videos)) in &episodes {
        let r = rows.remove(e).ok_or_else(|| bad(dir, format!("episode {e} has no frames in data/")))?;
        if r.frame.len() as i64 != *len || r.frame.iter().enumerate().any(|(i, &f)| f != i as i64) {
            return Err(bad(dir, format!("episode {e}: frames are not 0..{len} in order")));
        }
        let name = id.clone().unwrap_or_else(|| format!("episode_{e:06}"));
        let n = r.frame.len();
        let (h, w) = match color.shape.as_slice() {
            [h, w, _] => (*h, *w),
            _ => return Err(bad(&info_path, format!("`{}` shape is not [h, w, c]", src.color_key))),
        };
        // Video frames of this episode, as raw pixels.
        let mut video_frames = |key: &str, gray: bool| -> Result<Option<Vec<u8>>> {
            let Some(&(c, f, from)) = videos.get(key) else { return Ok(None) };
            let Some(tpl) = info.video_path.as_deref() else { return Ok(None) };
            let rel = tpl
                .replace("{video_key}", key)
                .replace("{chunk_index:03d}", &format!("{c:03}"))
                .replace("{file_index:03d}", &format!("{f:03}"));
            let all = match decoded_videos.entry((key.to_string(), c, f)) {
                std::collections::btree_map::Entry::Occupied(o) => o.into_mut(),
                std::collections::btree_map::Entry::Vacant(v) => {
                    v.insert(decode_video(&src.ffmpeg, &dir.join(&rel), gray)?)
                }
            };
            let px = w * h * if gray { 2 } else { 3 };
            let start = (from * info.fps as f64).round() as usize * px;
            let end = start + n * px;
            if end > all.len() {
                return Err(bad(
                    &dir.join(&rel),
                    format!("episode {e}: needs frames up to {} but the video has {}", end / px, all.len() / px),
                ));
            }
            Ok(Some(all[start..end].to_vec()))
        };
        let color_px = if color.dtype == "video" { video_frames(&src.color_key, false)? } else { None };
        let depth_px = match depth {
            Some(d) if d.dtype == "video" => video_frames(&src.depth_key, true)?,
            _ => None,
        };
        let dq = depth.and_then(|d| d.info.as_ref()).and_then(DepthQuantizer::from_info);

        let topic = |what: &str| format!("{}:{what}", dir.display());
        let colors: Vec<RgbImage> = (0..n)
            .into_par_iter()
            .map(|i| -> Result<RgbImage> {
                if let Some(px) = &color_px {
                    let s = w * h * 3;
                    return Ok(RgbImage { width: w as u32, height: h as u32, data: px[i * s..(i + 1) * s].to_vec() });
                }
                let b =
                    r.color[i].as_deref().ok_or_else(|| bad(dir, format!("episode {e} frame {i}: no colour image")))?;
                pixels::decode_rgb_file(b).map_err(|x| bad(dir, format!("episode {e} frame {i}: colour: {x}")))
            })
            .collect::<Result<_>>()?;
        let depths: Option<Vec<DepthImage>> = match depth {
            None => None,
            Some(_) => Some(
                (0..n)
                    .into_par_iter()
                    .map(|i| -> Result<DepthImage> {
                        if let Some(px) = &depth_px {
                            let q = dq.ok_or_else(|| {
                                bad(&info_path, "depth video without its quantiser (video.depth_min, …)")
                            })?;
                            let s = w * h * 2;
                            let data = px[i * s..(i + 1) * s]
                                .chunks_exact(2)
                                .map(|c| q.dequantize(u16::from_le_bytes([c[0], c[1]])).round() as u16)
                                .collect();
                            return Ok(DepthImage { width: w as u32, height: h as u32, data });
                        }
                        let b = r.depth[i]
                            .as_deref()
                            .ok_or_else(|| bad(dir, format!("episode {e} frame {i}: no depth image")))?;
                        pixels::decode_depth_file(b, m.depth_mm_per_unit)
                            .map_err(|x| bad(dir, format!("episode {e} frame {i}: depth: {x}")))
                    })
                    .collect::<Result<_>>()?,
            ),
        };
        let mut rec = Recording {
            source: dir.to_path_buf(),
            color: Track::new(topic(&src.color_key)),
            depth: depths.as_ref().map(|_| Track::new(topic(&src.depth_key))),
            camera_info: None,
            cauter: Track::new(topic("cauter")),
            grasper: Track::new(topic("grasper")),
            jaw: Some(Track::new(topic("grasper_jaw"))),
            cutting: Some(Track::new(topic("cauter_cutting"))),
            camera_pose: None,
            buttons: Vec::new(),
            kinematic_only: false,
        };
        let pose = |v: &[f64]| crate::folder::scene_pose(m, src.position_mm_per_unit, v);
        for (i, s) in r.state.iter().enumerate() {
            let v: Vec<f64> = pick
                .iter()
                .map(|&k| {
                    s.get(k)
                        .copied()
                        .ok_or_else(|| bad(dir, format!("episode {e} frame {i}: state has {} values", s.len())))
                })
                .collect::<Result<_>>()?;
            let t = r.t_ns[i];
            rec.cauter.samples.push((t, pose(&v[0..7])));
            rec.grasper.samples.push((t, pose(&v[7..14])));
            if let Some(c) = rec.cutting.as_mut() {
                c.samples.push((t, v[14] > src.cutting_threshold));
            }
            if let Some(j) = rec.jaw.as_mut() {
                j.samples.push((t, v[15]));
            }
        }
        rec.color.samples = r.t_ns.iter().copied().zip(colors).collect();
        if let (Some(d), Some(imgs)) = (rec.depth.as_mut(), depths) {
            d.samples = r.t_ns.iter().copied().zip(imgs).collect();
        }
        out.push((name, rec));
    }
    Ok(out)
}

fn decode_video(ffmpeg: &str, path: &Path, gray: bool) -> Result<Vec<u8>> {
    let out = Command::new(ffmpeg)
        .args(["-hide_banner", "-nostdin", "-loglevel", "error", "-i"])
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", if gray { "gray12le" } else { "rgb24" }, "pipe:1"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| bad(path, format!("cannot run `{ffmpeg}` to decode the video ({e}); install ffmpeg")))?;
    if !out.status.success() {
        return Err(bad(path, format!("ffmpeg cannot decode it: {}", String::from_utf8_lossy(&out.stderr).trim())));
    }
    Ok(out.stdout)
}
