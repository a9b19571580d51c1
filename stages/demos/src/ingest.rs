//! Recording → episodes: the entry points that read any kind of recording ([`crate::bag_reader`],
//! folders, JIGSAWS), plan its episodes ([`crate::episode_plan`]) and assemble them in memory or
//! write them as episode directories.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use crate::episode::{Episode, EpisodeContent, actions_from_states, write_episode_content};
use crate::error::{DemoError, Result};
use crate::frames::{FrameOutput, FramePayload, FrameStore};
use crate::params::DemoParams;
use crate::pixels::{self};
use crate::series::Recording;
use crate::sync::SyncReport;
use crate::validate::Finding;
use surgforge_contract::ToolState;

use crate::bag_reader::read_bag_indexed;
use crate::episode_plan::{episodes_with_pixels, plan_episodes};

/// The name of a recording: the file stem, or the directory name.
pub fn recording_id(path: &Path) -> String {
    let name = if path.is_dir() { path.file_name() } else { path.file_stem() };
    name.map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "episode".into())
}

/// Reads any kind of recording into an indexed recording and its frames.
fn read_any(
    path: &Path,
    params: &DemoParams,
    output: FrameOutput,
) -> Result<(Recording<usize, usize>, FrameStore, Vec<Finding>)> {
    let m = params.resolved_mapping().map_err(|reason| DemoError::Container { path: path.to_path_buf(), reason })?;
    let pixels = |rec: Recording| {
        let (rec, colors, depths) = rec.into_indexed();
        (rec, FrameStore::from_pixels(colors, depths), Vec::new())
    };
    Ok(if params.mapping.is_none() && params.preset == "jigsaws" {
        pixels(crate::jigsaws::read_jigsaws_trial(path, &m)?)
    } else if path.is_dir() && path.join(crate::folder::TOOLS_CSV).exists() {
        pixels(crate::folder::read_recording_folder(path, &m)?)
    } else {
        read_bag_indexed(path, &m, output)?
    })
}

/// Ingests one recording: a bag (`.mcap`, rosbag2 directory of MCAP or sqlite3 storage, `.db3`, ROS 1 `.bag`), a recording folder
/// (with `tools.csv`) or a JIGSAWS trial folder (preset `jigsaws`).
pub fn ingest_path(path: &Path, params: &DemoParams) -> Result<Vec<Episode>> {
    if crate::lerobot::is_lerobot_dir(path) {
        let mut out = vec![];
        for (id, rec, store) in lerobot_recordings(path, params, &recording_id(path))? {
            out.extend(episodes_with_pixels(plan_episodes(rec, Vec::new(), &id, params)?, store));
        }
        return Ok(out);
    }
    let (rec, store, findings) = read_any(path, params, FrameOutput::Pixels)?;
    let plans = plan_episodes(rec, findings, &recording_id(path), params)?;
    Ok(episodes_with_pixels(plans, store))
}

/// What [`ingest_to_dir`] wrote for one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenEpisode {
    pub id: String,
    /// `out_dir/<id>/`.
    pub dir: PathBuf,
    /// Camera clock, one per frame.
    pub timestamps_ns: Vec<i64>,
    pub states: Vec<ToolState>,
    pub report: SyncReport,
}

/// Ingests one recording straight into episode directories (`out_dir/<id>/`, as
/// [`crate::write_episode_dir`] writes them, byte for byte): the PNG encoding of a bag's frames runs
/// while the bag is being read, and no episode's pixels are held in memory at once. Episode ids
/// start with [`recording_id`]; see [`ingest_to_dir_as`].
pub fn ingest_to_dir(path: &Path, params: &DemoParams, out_dir: &Path) -> Result<Vec<WrittenEpisode>> {
    ingest_to_dir_as(path, params, out_dir, &recording_id(path))
}

/// [`ingest_to_dir`] with the recording's id given (the pipeline prefixes the patient: episode ids
/// are `id`, or `id_NN` after a split at a gap). All or nothing: when any episode of the recording
/// fails, the episodes of it already written are removed again before the error is returned.
pub fn ingest_to_dir_as(path: &Path, params: &DemoParams, out_dir: &Path, id: &str) -> Result<Vec<WrittenEpisode>> {
    ingest_to_dir_labelled(path, params, out_dir, id, &path.display().to_string())
}

/// [`ingest_to_dir_as`] with the name the episodes' reports give the recording (`label`, e.g. its path
/// relative to the manifest, so the same data in another folder gives the same bytes) instead of
/// `path`.
pub fn ingest_to_dir_labelled(
    path: &Path,
    params: &DemoParams,
    out_dir: &Path,
    id: &str,
    label: &str,
) -> Result<Vec<WrittenEpisode>> {
    let mut written = Vec::new();
    let relabel = (path.display().to_string(), label.to_string());
    let result = write_recording_episodes(path, params, out_dir, id, &relabel, &mut written);
    if result.is_err() {
        for w in &written {
            let _ = std::fs::remove_dir_all(&w.dir);
        }
    }
    result.map(|()| written)
}

fn write_recording_episodes(
    path: &Path,
    params: &DemoParams,
    out_dir: &Path,
    id: &str,
    relabel: &(String, String),
    written: &mut Vec<WrittenEpisode>,
) -> Result<()> {
    if crate::lerobot::is_lerobot_dir(path) {
        for (eid, rec, store) in lerobot_recordings(path, params, id)? {
            write_planned(plan_episodes(rec, Vec::new(), &eid, params)?, &store, out_dir, relabel, written)?;
        }
        return Ok(());
    }
    let (rec, store, findings) = read_any(path, params, FrameOutput::Png)?;
    let plans = plan_episodes(rec, findings, id, params)?;
    write_planned(plans, &store, out_dir, relabel, written)
}

/// An episode id, its recording (frames as indices) and the frames.
type IndexedRecording = (String, Recording<usize, usize>, FrameStore);

/// A LeRobot folder's episodes, each a recording with its frames, named `<id>_<episode>`.
fn lerobot_recordings(path: &Path, params: &DemoParams, id: &str) -> Result<Vec<IndexedRecording>> {
    let m = params.resolved_mapping().map_err(|reason| DemoError::Container { path: path.to_path_buf(), reason })?;
    Ok(crate::lerobot::read_lerobot(path, &params.lerobot, &m)?
        .into_iter()
        .map(|(name, rec)| {
            let (rec, colors, depths) = rec.into_indexed();
            (format!("{id}_{name}"), rec, FrameStore::from_pixels(colors, depths))
        })
        .collect())
}

fn write_planned(
    plans: Vec<crate::episode_plan::EpisodePlan>,
    store: &FrameStore,
    out_dir: &Path,
    (from, to): &(String, String),
    written: &mut Vec<WrittenEpisode>,
) -> Result<()> {
    fn png(p: Option<&FramePayload>) -> Option<std::result::Result<Cow<'_, [u8]>, image::ImageError>> {
        Some(match p? {
            FramePayload::Png(bytes) => Ok(Cow::Borrowed(bytes.as_slice())),
            FramePayload::Rgb(img) => pixels::encode_png_rgb(img).map(Cow::Owned),
            FramePayload::Depth(img) => pixels::encode_png_depth(img).map(Cow::Owned),
        })
    }
    for mut p in plans {
        p.report.relabel(from, to);
        let actions = actions_from_states(&p.states);
        let timestamps: Vec<i64> = p.frames.iter().map(|f| f.0).collect();
        let content = EpisodeContent {
            id: &p.id,
            timestamps_ns: &timestamps,
            states: &p.states,
            actions: &actions,
            camera_info: p.camera_info.as_ref(),
            report: &p.report,
            has_depth: p.frames.iter().any(|f| f.2.is_some()),
            camera_poses: p.camera_poses.as_deref(),
            buttons: &p.buttons,
            frame_clock: p.frame_clock.as_deref(),
        };
        let frames = &p.frames;
        let has_color = p.frame_clock.is_none();
        let color = |i: usize| png(store.color.get(frames[i].1).filter(|_| has_color).and_then(Option::as_ref));
        let depth = |i: usize| png(frames[i].2.and_then(|d| store.depth.get(d)).and_then(Option::as_ref));
        let dir = write_episode_content(&content, &color, &depth, out_dir)?;
        written.push(WrittenEpisode { id: p.id, dir, timestamps_ns: timestamps, states: p.states, report: p.report });
    }
    Ok(())
}
