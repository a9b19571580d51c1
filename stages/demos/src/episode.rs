//! The episode: frames on the camera clock, the 16-value states, the actions, the calibration,
//! and the report; and [`write_episode_dir`], its on-disk form.
//!
//! Layout of `<out>/<id>/` (written into a temporary sibling, then renamed into place):
//!
//! ```text
//! color/000000.png      RGB 8-bit PNG per frame (fast compression, adaptive filter); none in a
//!                       kinematic-only episode (episode.json: "has_color": false, "frame_clock")
//! depth/000000.png      16-bit grey PNG per frame, millimetres (0 = no return), if depth
//! states.csv            frame, timestamp_ns, the 16 state columns, the 16 action_ columns
//! camera_pose.csv       frame, timestamp_ns, x, y, z (mm, scene frame), qx, qy, qz, qw; if mapped
//! buttons.csv           frame, timestamp_ns, one 0/1 column per button (name order); if mapped
//! camera_info.json      sensor_msgs/CameraInfo fields, if recorded
//! report.json           the SyncReport
//! episode.json          id, frame count, units, state names, crate VERSION
//! ```
//!
//! An episode without camera pose, buttons or a kinematic clock writes exactly the files (and
//! bytes) it wrote before these existed: episode.json names them only when present.

use std::borrow::Cow;
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::error::{DemoError, Result, io_err};
use crate::pixels::{DepthImage, RgbImage, encode_png_depth, encode_png_rgb};
use crate::sync::SyncReport;
use surgforge_contract::{CameraIntrinsics, ToolState};

/// The state vector's columns, in the order of the source paper (DESIGN.md): positions in
/// millimetres in the scene frame, quaternions x, y, z, w, cutting 0/1, jaw opening radians.
pub use surgforge_contract::STATE_NAMES;

/// A camera pose: position millimetres, scene frame; orientation quaternion x, y, z, w.
pub use crate::messages::Pose;

/// One instrument button on the frame clock.
#[derive(Debug, Clone, PartialEq)]
pub struct ButtonTrack {
    /// The mapping's name for it (`[a-z0-9_]+`), the column of `buttons.csv`.
    pub name: String,
    /// One per frame: held at the frame's time (false before its first sample).
    pub pressed: Vec<bool>,
}

/// One camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Camera clock, ns.
    pub timestamp_ns: i64,
    /// Empty (0 × 0) in a kinematic-only episode.
    pub color: RgbImage,
    /// Millimetres; `None` when the recording has no depth.
    pub depth: Option<DepthImage>,
}

/// An episode on the camera clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The recording's file stem, with `-1`, `-2`, … after a split at a gap.
    pub id: String,
    pub frames: Vec<Frame>,
    /// One per frame, see [`STATE_NAMES`].
    pub states: Vec<ToolState>,
    /// `actions[t] = states[t + 1]`; the last frame's action is its own state (hold still), so
    /// that every frame has one.
    pub actions: Vec<ToolState>,
    pub camera_info: Option<CameraIntrinsics>,
    pub report: SyncReport,
    /// One per frame, if the mapping has a `camera_pose`.
    pub camera_poses: Option<Vec<Pose>>,
    /// The mapping's buttons, in name order.
    pub buttons: Vec<ButtonTrack>,
    /// `None`: the frames are the camera's colour frames. `Some(topic)`: a kinematic-only
    /// episode (no image role mapped), its frames at the sample times of this topic and its
    /// colour images empty.
    pub frame_clock: Option<String>,
}

/// The actions of a state sequence: the next state, the last one held.
pub fn actions_from_states(states: &[ToolState]) -> Vec<ToolState> {
    ToolState::actions_of(states)
}

/// `episode.json`, written and read only here.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeJson {
    pub id: String,
    pub frames: usize,
    pub has_depth: bool,
    /// Only `mm` is written (and read).
    #[serde(default = "default_mm")]
    pub depth_unit: String,
    #[serde(default = "default_mm")]
    pub position_unit: String,
    #[serde(default)]
    pub state_names: Vec<String>,
    #[serde(default)]
    pub first_timestamp_ns: Option<i64>,
    #[serde(default)]
    pub last_timestamp_ns: Option<i64>,
    #[serde(default)]
    pub demos_version: u32,
    /// False in a kinematic-only episode (no `color/`); written only then.
    #[serde(default = "yes", skip_serializing_if = "is_yes")]
    pub has_color: bool,
    /// The topic whose sample times are the frames' in a kinematic-only episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_clock: Option<String>,
    /// `camera_pose.csv` is there; written only then.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub has_camera_pose: bool,
    /// The columns of `buttons.csv`, if there is one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buttons: Vec<String>,
}

fn default_mm() -> String {
    "mm".into()
}

fn yes() -> bool {
    true
}

fn is_yes(v: &bool) -> bool {
    *v
}

/// An episode directory read back, all but its pixels (`color/`, `depth/` hold one PNG per frame).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDir {
    pub dir: PathBuf,
    pub meta: EpisodeJson,
    /// Camera clock, ns, one per frame.
    pub timestamps_ns: Vec<i64>,
    pub states: Vec<ToolState>,
    pub actions: Vec<ToolState>,
    pub camera_info: Option<CameraIntrinsics>,
    /// `camera_pose.csv`, one per frame, if the episode has one.
    pub camera_poses: Option<Vec<Pose>>,
    /// `buttons.csv`, in its column order.
    pub buttons: Vec<ButtonTrack>,
}

fn bad(path: &Path, reason: impl Into<String>) -> DemoError {
    DemoError::Container { path: path.to_path_buf(), reason: reason.into() }
}

/// Reads an episode directory's episode.json alone (id, frame count, depth): what a reader that
/// loads the frames later needs to plan.
pub fn read_episode_json(dir: &Path) -> Result<EpisodeJson> {
    let meta_path = dir.join("episode.json");
    let bytes = std::fs::read(&meta_path).map_err(io_err(&meta_path))?;
    let meta: EpisodeJson = serde_json::from_slice(&bytes).map_err(|e| bad(&meta_path, e.to_string()))?;
    if meta.depth_unit != "mm" {
        return Err(bad(&meta_path, format!("depth_unit {:?}; only \"mm\" is supported", meta.depth_unit)));
    }
    Ok(meta)
}

/// Reads an episode directory that [`write_episode_dir`] (or the demos stage) wrote: episode.json,
/// states.csv and camera_info.json. Errors name the file (and line) and what is wrong.
pub fn read_episode_dir(dir: &Path) -> Result<EpisodeDir> {
    let meta = read_episode_json(dir)?;
    let csv_path = dir.join("states.csv");
    let text = std::fs::read(&csv_path).map_err(io_err(&csv_path))?;
    let text = String::from_utf8(text).map_err(|e| bad(&csv_path, e.to_string()))?;
    let (timestamps_ns, states, actions) = parse_states_csv(&csv_path, &text)?;
    if states.len() != meta.frames {
        return Err(bad(&csv_path, format!("{} rows, episode.json says {} frames", states.len(), meta.frames)));
    }
    let ci_path = dir.join("camera_info.json");
    let camera_info = if ci_path.exists() {
        let bytes = std::fs::read(&ci_path).map_err(io_err(&ci_path))?;
        Some(serde_json::from_slice(&bytes).map_err(|e| bad(&ci_path, e.to_string()))?)
    } else {
        None
    };
    let read_text = |name: &str| -> Result<(PathBuf, String)> {
        let p = dir.join(name);
        let bytes = std::fs::read(&p).map_err(io_err(&p))?;
        let text = String::from_utf8(bytes).map_err(|e| bad(&p, e.to_string()))?;
        Ok((p, text))
    };
    let camera_poses = if meta.has_camera_pose {
        let (p, text) = read_text(CAMERA_POSE_CSV)?;
        Some(parse_camera_pose_csv(&p, &text, &timestamps_ns)?)
    } else {
        None
    };
    let buttons = if meta.buttons.is_empty() {
        Vec::new()
    } else {
        let (p, text) = read_text(BUTTONS_CSV)?;
        parse_buttons_csv(&p, &text, &meta.buttons, &timestamps_ns)?
    };
    Ok(EpisodeDir { dir: dir.to_path_buf(), meta, timestamps_ns, states, actions, camera_info, camera_poses, buttons })
}

/// The camera pose file's name and header.
pub const CAMERA_POSE_CSV: &str = "camera_pose.csv";
const CAMERA_POSE_HEADER: &str = "frame,timestamp_ns,x,y,z,qx,qy,qz,qw";
/// The buttons file's name.
pub const BUTTONS_CSV: &str = "buttons.csv";

/// The text of `camera_pose.csv`: one row per frame; values as f64 in their shortest exact form.
pub fn camera_pose_csv(timestamps: &[i64], poses: &[Pose]) -> String {
    use std::fmt::Write as _;
    let mut s = format!("{CAMERA_POSE_HEADER}\n");
    for (i, (t, p)) in timestamps.iter().zip(poses).enumerate() {
        // Writing into a String cannot fail.
        let _ = write!(s, "{i},{t}");
        for v in p.position.iter().chain(&p.orientation) {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// The text of `buttons.csv`: `frame,timestamp_ns,<names>`, 0/1 per frame.
pub fn buttons_csv(timestamps: &[i64], buttons: &[ButtonTrack]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("frame,timestamp_ns");
    for b in buttons {
        s.push(',');
        s.push_str(&b.name);
    }
    s.push('\n');
    for (i, t) in timestamps.iter().enumerate() {
        let _ = write!(s, "{i},{t}");
        for b in buttons {
            s.push_str(if b.pressed.get(i).copied().unwrap_or(false) { ",1" } else { ",0" });
        }
        s.push('\n');
    }
    s
}

/// Splits a CSV row that must be frame `n` at `timestamps[n]` with `fields` columns.
fn frame_row<'t>(path: &Path, line: &'t str, n: usize, timestamps: &[i64], fields: usize) -> Result<Vec<&'t str>> {
    let at = |reason: String| bad(path, format!("line {}: {reason}", n + 2));
    let f: Vec<&str> = line.split(',').collect();
    if f.len() != fields {
        return Err(at(format!("{} fields, expected {fields}", f.len())));
    }
    if f[0].parse::<usize>().ok() != Some(n) {
        return Err(at(format!("frame {:?}, expected {n}", f[0])));
    }
    match (f[1].parse::<i64>(), timestamps.get(n)) {
        (Ok(t), Some(&want)) if t == want => Ok(f),
        (_, None) => Err(at(format!("more rows than the {} frames of states.csv", timestamps.len()))),
        _ => Err(at(format!("timestamp_ns {:?}, states.csv says {}", f[1], timestamps[n]))),
    }
}

fn check_rows(path: &Path, rows: usize, timestamps: &[i64]) -> Result<()> {
    if rows != timestamps.len() {
        return Err(bad(path, format!("{rows} rows, states.csv has {} frames", timestamps.len())));
    }
    Ok(())
}

/// Parses `camera_pose.csv`; its frames and times must be those of `states.csv`.
fn parse_camera_pose_csv(path: &Path, text: &str, timestamps: &[i64]) -> Result<Vec<Pose>> {
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| bad(path, "empty file"))?;
    if header != CAMERA_POSE_HEADER {
        return Err(bad(path, format!("header is {header:?}, expected {CAMERA_POSE_HEADER:?}")));
    }
    let names = ["x", "y", "z", "qx", "qy", "qz", "qw"];
    let mut poses = Vec::new();
    for (n, line) in lines.enumerate() {
        let f = frame_row(path, line, n, timestamps, 9)?;
        let mut v = [0f64; 7];
        for k in 0..7 {
            v[k] =
                f[2 + k].parse().map_err(|e| bad(path, format!("line {}: {} {:?}: {e}", n + 2, names[k], f[2 + k])))?;
        }
        poses.push(Pose { position: [v[0], v[1], v[2]], orientation: [v[3], v[4], v[5], v[6]] });
    }
    check_rows(path, poses.len(), timestamps)?;
    Ok(poses)
}

/// Parses `buttons.csv` with the columns `names` (episode.json's); frames as in `states.csv`.
fn parse_buttons_csv(path: &Path, text: &str, names: &[String], timestamps: &[i64]) -> Result<Vec<ButtonTrack>> {
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| bad(path, "empty file"))?;
    let want = std::iter::once("frame,timestamp_ns".to_string()).chain(names.iter().cloned()).collect::<Vec<_>>();
    if header != want.join(",") {
        return Err(bad(path, format!("header is {header:?}, expected {:?}", want.join(","))));
    }
    let mut tracks: Vec<ButtonTrack> =
        names.iter().map(|n| ButtonTrack { name: n.clone(), pressed: Vec::new() }).collect();
    let mut rows = 0;
    for (n, line) in lines.enumerate() {
        let f = frame_row(path, line, n, timestamps, 2 + names.len())?;
        for (b, v) in tracks.iter_mut().zip(&f[2..]) {
            b.pressed.push(match *v {
                "1" => true,
                "0" => false,
                _ => return Err(bad(path, format!("line {}: {} {v:?}, expected 0 or 1", n + 2, b.name))),
            });
        }
        rows += 1;
    }
    check_rows(path, rows, timestamps)?;
    Ok(tracks)
}

/// Timestamps (ns), states and actions of an episode's frames.
type StateRows = (Vec<i64>, Vec<ToolState>, Vec<ToolState>);

/// Parses `states.csv` (frame, timestamp_ns, 16 states, 16 `action_` columns).
fn parse_states_csv(path: &Path, text: &str) -> Result<StateRows> {
    let mut lines = text.lines();
    let header = lines.next().ok_or_else(|| bad(path, "empty file"))?;
    let cols: Vec<&str> = header.split(',').collect();
    let mut want = vec!["frame".to_string(), "timestamp_ns".to_string()];
    want.extend(STATE_NAMES.iter().map(|s| s.to_string()));
    want.extend(STATE_NAMES.iter().map(|s| format!("action_{s}")));
    if cols != want {
        return Err(bad(path, format!("header is {header:?}, expected frame,timestamp_ns,<16 states>,<16 action_>")));
    }
    let (mut ts, mut st, mut ac) = (Vec::new(), Vec::new(), Vec::new());
    for (n, line) in lines.enumerate() {
        let at = |reason: String| bad(path, format!("line {}: {reason}", n + 2));
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 34 {
            return Err(at(format!("{} fields, expected 34", f.len())));
        }
        if f[0].parse::<usize>().ok() != Some(n) {
            return Err(at(format!("frame {:?}, expected {n}", f[0])));
        }
        ts.push(f[1].parse::<i64>().map_err(|e| at(format!("timestamp_ns {:?}: {e}", f[1])))?);
        let mut s = [0f32; 16];
        let mut a = [0f32; 16];
        for k in 0..16 {
            s[k] = f[2 + k].parse().map_err(|e| at(format!("{} {:?}: {e}", STATE_NAMES[k], f[2 + k])))?;
            a[k] = f[18 + k].parse().map_err(|e| at(format!("action_{} {:?}: {e}", STATE_NAMES[k], f[18 + k])))?;
        }
        st.push(ToolState(s));
        ac.push(ToolState(a));
    }
    Ok((ts, st, ac))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = std::fs::File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).map_err(io_err(path))
}

fn to_json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    // Serializing our own plain structs cannot fail.
    let mut out = serde_json::to_vec_pretty(v).unwrap_or_default();
    out.push(b'\n');
    out
}

/// The text of `states.csv`.
pub fn states_csv(ep: &Episode) -> String {
    let timestamps: Vec<i64> = ep.frames.iter().map(|f| f.timestamp_ns).collect();
    states_csv_of(&timestamps, &ep.states, &ep.actions)
}

fn states_csv_of(timestamps: &[i64], states: &[ToolState], actions: &[ToolState]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("frame,timestamp_ns");
    for n in STATE_NAMES {
        s.push(',');
        s.push_str(n);
    }
    for n in STATE_NAMES {
        s.push_str(",action_");
        s.push_str(n);
    }
    s.push('\n');
    for (i, t) in timestamps.iter().enumerate() {
        // Writing into a String cannot fail.
        let _ = write!(s, "{i},{t}");
        for v in states[i].iter().chain(&actions[i]) {
            let _ = write!(s, ",{v}");
        }
        s.push('\n');
    }
    s
}

/// Writes `episode` to `out_dir/<id>/` (see the module doc) and returns that path. Same episode,
/// same bytes. The directory appears whole: it is written beside and renamed into place,
/// replacing an older one.
pub fn write_episode_dir(episode: &Episode, out_dir: &Path) -> Result<PathBuf> {
    let timestamps: Vec<i64> = episode.frames.iter().map(|f| f.timestamp_ns).collect();
    let content = EpisodeContent {
        id: &episode.id,
        timestamps_ns: &timestamps,
        states: &episode.states,
        actions: &episode.actions,
        camera_info: episode.camera_info.as_ref(),
        report: &episode.report,
        has_depth: episode.frames.iter().any(|f| f.depth.is_some()),
        camera_poses: episode.camera_poses.as_deref(),
        buttons: &episode.buttons,
        frame_clock: episode.frame_clock.as_deref(),
    };
    let has_color = episode.frame_clock.is_none();
    let color = |i: usize| has_color.then(|| encode_png_rgb(&episode.frames[i].color).map(Cow::Owned));
    let depth = |i: usize| episode.frames[i].depth.as_ref().map(|d| encode_png_depth(d).map(Cow::Owned));
    write_episode_content(&content, &color, &depth, out_dir)
}

/// Everything of an episode but its pixels.
pub(crate) struct EpisodeContent<'a> {
    pub id: &'a str,
    pub timestamps_ns: &'a [i64],
    pub states: &'a [ToolState],
    pub actions: &'a [ToolState],
    pub camera_info: Option<&'a CameraIntrinsics>,
    pub report: &'a SyncReport,
    pub has_depth: bool,
    pub camera_poses: Option<&'a [Pose]>,
    pub buttons: &'a [ButtonTrack],
    /// Some: kinematic-only, no `color/`.
    pub frame_clock: Option<&'a str>,
}

/// Frame `i`'s PNG bytes, `None` where it has none (depth).
pub(crate) type PngOf<'a> = dyn Fn(usize) -> Option<std::result::Result<Cow<'a, [u8]>, image::ImageError>> + Sync + 'a;

/// [`write_episode_dir`] with the PNG bytes of each frame from `color` and `depth`; the
/// frames are written over rayon's threads.
pub(crate) fn write_episode_content<'a>(
    episode: &EpisodeContent<'_>,
    color: &PngOf<'a>,
    depth: &PngOf<'a>,
    out_dir: &Path,
) -> Result<PathBuf> {
    let final_dir = out_dir.join(episode.id);
    let tmp = out_dir.join(format!(".{}.tmp-{}", episode.id, std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    std::fs::create_dir_all(if episode.frame_clock.is_none() { tmp.join("color") } else { tmp.clone() })
        .map_err(io_err(&tmp))?;
    if episode.has_depth {
        std::fs::create_dir_all(tmp.join("depth")).map_err(io_err(&tmp))?;
    }
    let img_err = |p: &Path, e: image::ImageError| DemoError::Image { path: p.to_path_buf(), reason: e.to_string() };
    let result = (|| {
        (0..episode.timestamps_ns.len()).into_par_iter().try_for_each(|i| -> Result<()> {
            let p = tmp.join("color").join(format!("{i:06}.png"));
            if let Some(png) = color(i) {
                write_file(&p, &png.map_err(|e| img_err(&p, e))?)?;
            }
            if let Some(png) = depth(i) {
                let p = tmp.join("depth").join(format!("{i:06}.png"));
                write_file(&p, &png.map_err(|e| img_err(&p, e))?)?;
            }
            Ok(())
        })?;
        let csv = states_csv_of(episode.timestamps_ns, episode.states, episode.actions);
        write_file(&tmp.join("states.csv"), csv.as_bytes())?;
        if let Some(poses) = episode.camera_poses {
            write_file(&tmp.join(CAMERA_POSE_CSV), camera_pose_csv(episode.timestamps_ns, poses).as_bytes())?;
        }
        if !episode.buttons.is_empty() {
            write_file(&tmp.join(BUTTONS_CSV), buttons_csv(episode.timestamps_ns, episode.buttons).as_bytes())?;
        }
        if let Some(ci) = episode.camera_info {
            write_file(&tmp.join("camera_info.json"), &to_json(ci))?;
        }
        write_file(&tmp.join("report.json"), &to_json(episode.report))?;
        let meta = EpisodeJson {
            id: episode.id.to_string(),
            frames: episode.timestamps_ns.len(),
            has_depth: episode.has_depth,
            depth_unit: "mm".into(),
            position_unit: "mm".into(),
            state_names: STATE_NAMES.iter().map(|n| n.to_string()).collect(),
            first_timestamp_ns: episode.timestamps_ns.first().copied(),
            last_timestamp_ns: episode.timestamps_ns.last().copied(),
            demos_version: crate::VERSION,
            has_color: episode.frame_clock.is_none(),
            frame_clock: episode.frame_clock.map(str::to_string),
            has_camera_pose: episode.camera_poses.is_some(),
            buttons: episode.buttons.iter().map(|b| b.name.clone()).collect(),
        };
        write_file(&tmp.join("episode.json"), &to_json(&meta))?;
        if final_dir.exists() {
            std::fs::remove_dir_all(&final_dir).map_err(io_err(&final_dir))?;
        }
        std::fs::rename(&tmp, &final_dir).map_err(io_err(&final_dir))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result.map(|()| final_dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_csv_names_the_line() {
        let p = Path::new("x/states.csv");
        let mut text = String::from("frame,timestamp_ns");
        for n in STATE_NAMES {
            text += &format!(",{n}");
        }
        for n in STATE_NAMES {
            text += &format!(",action_{n}");
        }
        text += "\n0,5";
        let e = parse_states_csv(p, &text).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("2 fields"), "{e}");
    }

    #[test]
    fn reads_back_what_it_writes() {
        let ep = episode();
        let tmp = tempfile::tempdir().unwrap();
        let dir = write_episode_dir(&ep, tmp.path()).unwrap();
        let back = read_episode_dir(&dir).unwrap();
        assert_eq!(back.meta.id, "ep");
        assert!(back.meta.has_depth);
        assert_eq!(back.states, ep.states);
        assert_eq!(back.actions, ep.actions);
        assert_eq!(back.camera_info, ep.camera_info);
        assert_eq!(back.timestamps_ns, ep.frames.iter().map(|f| f.timestamp_ns).collect::<Vec<_>>());
    }

    fn episode() -> Episode {
        let frames: Vec<Frame> = (0..3)
            .map(|i| Frame {
                timestamp_ns: i * 33_000_000,
                color: RgbImage { width: 2, height: 1, data: vec![i as u8; 6] },
                depth: Some(DepthImage { width: 2, height: 1, data: vec![1000, i as u16] }),
            })
            .collect();
        let states: Vec<ToolState> = (0..3).map(|i| ToolState([i as f32 * 0.5; 16])).collect();
        Episode {
            id: "ep".into(),
            actions: actions_from_states(&states),
            states,
            frames,
            camera_info: Some(CameraIntrinsics { width: 2, height: 1, ..Default::default() }),
            report: SyncReport::default(),
            camera_poses: None,
            buttons: Vec::new(),
            frame_clock: None,
        }
    }

    /// Camera poses and buttons survive the write and read exactly (f64 in its shortest exact
    /// form); a kinematic-only episode has no `color/` and says so in episode.json.
    #[test]
    fn camera_pose_and_buttons_round_trip() {
        let mut ep = episode();
        ep.camera_poses = Some(
            (0..3)
                .map(|i| Pose {
                    position: [0.1 + i as f64, -2.0 / 3.0, 1e-9 * i as f64],
                    orientation: [0.0, (0.3f64).sin(), 0.0, (0.3f64).cos()],
                })
                .collect(),
        );
        ep.buttons = vec![
            ButtonTrack { name: "left".into(), pressed: vec![false, true, true] },
            ButtonTrack { name: "right".into(), pressed: vec![true, false, false] },
        ];
        let tmp = tempfile::tempdir().unwrap();
        let dir = write_episode_dir(&ep, tmp.path()).unwrap();
        let back = read_episode_dir(&dir).unwrap();
        assert_eq!(back.camera_poses, ep.camera_poses);
        assert_eq!(back.buttons, ep.buttons);
        assert_eq!(back.meta.buttons, ["left", "right"]);
        assert!(back.meta.has_camera_pose && back.meta.has_color);
        let csv = std::fs::read_to_string(dir.join(CAMERA_POSE_CSV)).unwrap();
        assert!(csv.starts_with("frame,timestamp_ns,x,y,z,qx,qy,qz,qw\n0,0,0.1,-0.6666666666666666,0,"), "{csv}");
        let b = std::fs::read_to_string(dir.join(BUTTONS_CSV)).unwrap();
        assert_eq!(b, "frame,timestamp_ns,left,right\n0,0,0,1\n1,33000000,1,0\n2,66000000,1,0\n");

        // Damaged files name the file and line.
        std::fs::write(dir.join(CAMERA_POSE_CSV), csv.replacen("0,0,0.1", "0,5,0.1", 1)).unwrap();
        let e = read_episode_dir(&dir).unwrap_err().to_string();
        assert!(e.contains("camera_pose.csv") && e.contains("line 2") && e.contains("timestamp_ns"), "{e}");
        std::fs::write(dir.join(CAMERA_POSE_CSV), &csv).unwrap();
        std::fs::write(dir.join(BUTTONS_CSV), b.replace("1,33000000,1,0", "1,33000000,2,0")).unwrap();
        let e = read_episode_dir(&dir).unwrap_err().to_string();
        assert!(e.contains("buttons.csv") && e.contains("line 3") && e.contains("left"), "{e}");

        // Kinematic-only: no colour images.
        let mut kin = episode();
        kin.id = "kin".into();
        kin.frame_clock = Some("/camera/pose".into());
        for f in &mut kin.frames {
            f.color = RgbImage { width: 0, height: 0, data: Vec::new() };
            f.depth = None;
        }
        let dir = write_episode_dir(&kin, tmp.path()).unwrap();
        assert!(!dir.join("color").exists() && !dir.join("depth").exists());
        let back = read_episode_dir(&dir).unwrap();
        assert!(!back.meta.has_color);
        assert_eq!(back.meta.frame_clock.as_deref(), Some("/camera/pose"));
        assert_eq!(back.states, kin.states);
    }

    /// An episode without camera pose, buttons or kinematic clock writes the same files, with
    /// the same bytes, as before those existed (golden episode.json; no new files).
    #[test]
    fn plain_episode_writes_what_it_wrote_before() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = write_episode_dir(&episode(), tmp.path()).unwrap();
        let mut names: Vec<String> = walk(&dir);
        names.sort();
        assert_eq!(
            names,
            [
                "camera_info.json",
                "color/000000.png",
                "color/000001.png",
                "color/000002.png",
                "depth/000000.png",
                "depth/000001.png",
                "depth/000002.png",
                "episode.json",
                "report.json",
                "states.csv"
            ]
        );
        let meta = std::fs::read_to_string(dir.join("episode.json")).unwrap();
        let mut want = String::from(
            "{\n  \"id\": \"ep\",\n  \"frames\": 3,\n  \"has_depth\": true,\n  \"depth_unit\": \"mm\",\n  \"position_unit\": \"mm\",\n  \"state_names\": [\n",
        );
        for (k, n) in STATE_NAMES.iter().enumerate() {
            want += &format!("    \"{n}\"{}\n", if k + 1 < STATE_NAMES.len() { "," } else { "" });
        }
        want += &format!(
            "  ],\n  \"first_timestamp_ns\": 0,\n  \"last_timestamp_ns\": 66000000,\n  \"demos_version\": {}\n}}\n",
            crate::VERSION
        );
        assert_eq!(meta, want);
    }

    fn walk(dir: &Path) -> Vec<String> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                out.extend(walk(&p).into_iter().map(|n| format!("{name}/{n}")));
            } else {
                out.push(name);
            }
        }
        out
    }

    #[test]
    fn actions_are_the_next_state_and_the_last_holds() {
        let t = |v: f32| ToolState([v; 16]);
        let a = actions_from_states(&[t(1.0), t(2.0), t(3.0)]);
        assert_eq!(a, vec![t(2.0), t(3.0), t(3.0)]);
        assert!(actions_from_states(&[]).is_empty());
    }

    #[test]
    fn writes_a_deterministic_directory() {
        let dir = tempfile::tempdir().unwrap();
        let ep = episode();
        let p = write_episode_dir(&ep, dir.path()).unwrap();
        let read = |p: &Path| std::fs::read(p).unwrap();
        let first: Vec<Vec<u8>> =
            ["color/000002.png", "depth/000001.png", "states.csv", "report.json", "episode.json", "camera_info.json"]
                .iter()
                .map(|f| read(&p.join(f)))
                .collect();
        // Rewriting replaces the directory with identical bytes and leaves no temporary.
        let p2 = write_episode_dir(&ep, dir.path()).unwrap();
        assert_eq!(p, p2);
        for (f, bytes) in
            ["color/000002.png", "depth/000001.png", "states.csv", "report.json", "episode.json", "camera_info.json"]
                .iter()
                .zip(&first)
        {
            assert_eq!(&read(&p.join(f)), bytes, "{f}");
        }
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let csv = String::from_utf8(first[2].clone()).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("frame,timestamp_ns,cauter_x,"));
        assert!(lines[3].starts_with("2,66000000,1,1,"));
        let depth = crate::pixels::decode_depth_file(&first[1], 1.0).unwrap();
        assert_eq!(depth.data, vec![1000, 1]);
    }
}
