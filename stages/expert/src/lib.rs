//! `expert`: scripted tumour-removal demonstrations of a scene, rendered as RGB-D and written as
//! ROS 2 bags in MCAP (issue 7).
//!
//! Takes a scene stage directory (scene.json, `<kidney>_target.ply`, `<tumour>_target.ply`, other
//! organ meshes), a number of episodes, a seed and [`ExpertParams`]. Gives, in `out_dir`, one
//! rosbag2 directory per episode, `episode_NNN/` with `episode_NNN_0.mcap` and `metadata.yaml`
//! (see [`bag`] for the topics), and returns an [`EpisodeSummary`] per episode.
//!
//! Layers: [`pose`] and [`shapes`] (geometry), [`raster`] (the CPU renderer, no knowledge of
//! surgery), [`scene`] (scene.json → [`ExpertScene`]), [`script`] (the task protocol as
//! trajectories), [`tools`] (tool meshes and the per-frame draw list), [`bag`] (messages and
//! metadata.yaml).
//!
//! Guarantees: the same scene, episodes, seed and parameters give the same bytes (the renderer
//! is deterministic whatever the thread count; no clocks or host names are written); every
//! failure is an [`ExpertError`] naming the file or field.

pub mod bag;
pub mod script;
pub mod stage;

// The renderer, the scene and the tool meshes live in the environment's crate (the expert records
// through the environment); their paths here stay as they were.
#[cfg(any(test, feature = "fixture"))]
pub use surgforge_sim::fixture;
pub use surgforge_sim::{pose, raster, scene, shapes, tools};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub use raster::{Lighting, Rasteriser, RgbdFrame, View};
pub use script::{Script, Timeline, ToolSample};
pub use stage::{ExpertParams, ExpertStage, ExpertStageParams, NAME, VERSION};
pub use surgforge_sim::SimScene as ExpertScene;
pub use surgforge_sim::{Env, EpisodeMetrics, SimParams};
pub use tools::SceneMeshes;

/// The first camera frame's stamp of every episode, ns (fixed so that bags are reproducible).
pub const T0_NS: i64 = 1_700_000_000_000_000_000;

/// What went wrong, with what it was about.
#[derive(Debug, thiserror::Error)]
pub enum ExpertError {
    #[error("{path}: field {field:?}: {why}")]
    SceneJson { path: PathBuf, field: String, why: String },
    #[error("scene: {0}")]
    Scene(#[from] surgforge_scene::SceneError),
    #[error("{0}")]
    Sim(#[from] surgforge_sim::SimError),
    #[error("the scene cannot be demonstrated: {0}")]
    BadScene(String),
    #[error("parameter {name} = {value}: {why}")]
    InvalidParameter { name: &'static str, value: String, why: &'static str },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("writing the bag: {0}")]
    Bag(#[from] surgforge_demos::DemoError),
}

pub use surgforge_contract::SplitMix64;

/// The seed of episode `index` of a run seeded with `seed`.
pub fn episode_seed(seed: u64, index: usize) -> u64 {
    SplitMix64(seed ^ (index as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64()
}

/// One written demonstration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    pub id: String,
    /// The rosbag2 directory.
    pub dir: PathBuf,
    /// The MCAP file inside it.
    pub mcap: PathBuf,
    pub seed: u64,
    pub frames: usize,
    pub tool_samples: usize,
    /// Messages per topic.
    pub messages: BTreeMap<String, usize>,
    /// First and last log time, ns.
    pub start_ns: i64,
    pub end_ns: i64,
    /// Size of the MCAP file, bytes.
    pub bytes: u64,
    pub timeline: Timeline,
    pub path_length_mm: f64,
    /// How the episode went in the environment (every expert episode should succeed).
    pub sim: EpisodeMetrics,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExpertError + '_ {
    move |source| ExpertError::Io { path: path.to_path_buf(), source }
}

/// Camera frame `i`'s stamp, ns.
pub fn frame_time_ns(camera_hz: f64, i: usize) -> i64 {
    T0_NS + (i as f64 * 1e9 / camera_hz).round() as i64
}

/// Tool sample `k`'s stamp, ns.
pub fn tool_time_ns(tool_hz: f64, k: usize) -> i64 {
    T0_NS + (k as f64 * 1e9 / tool_hz).round() as i64
}

/// Seconds from the episode start of a stamp.
fn seconds(t_ns: i64) -> f64 {
    (t_ns - T0_NS) as f64 * 1e-9
}

/// What [`write_episode`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WrittenBag {
    pub frames: usize,
    pub tool_samples: usize,
    /// Messages per topic.
    pub messages: BTreeMap<String, usize>,
    /// First and last log time, ns.
    pub start_ns: i64,
    pub end_ns: i64,
    pub mcap: PathBuf,
}

/// The tools' state as the environment has it, for the bag.
fn env_sample(env: &Env, t_s: f64) -> ToolSample {
    let p = env.placement();
    let m = env.metrics();
    ToolSample {
        t_s,
        cauter: p.cauter,
        grasper: p.grasper,
        cutting: env.state().cutting(),
        jaw_rad: p.jaw_rad,
        path_fraction: m.path_coverage,
        tumour: p.tumour,
    }
}

/// The environment the expert records through: its parameters' camera and tool geometry, the
/// environment's defaults for everything else (the limits success is judged by).
pub fn sim_params(params: &ExpertParams) -> SimParams {
    SimParams {
        width: params.width,
        height: params.height,
        fov_y_deg: params.fov_y_deg,
        z_near_mm: params.z_near_mm,
        z_far_mm: params.z_far_mm,
        tools: params.tool_geometry(),
        randomise: params.randomise,
        ..SimParams::default()
    }
}

/// One instant of a demonstration as the environment produced it, in time order (at equal times
/// the tools come first).
#[allow(clippy::large_enum_variant)] // handed to a callback, never stored
pub enum Event<'a> {
    /// A tool sample: its stamp and the environment's state then.
    Tools(i64, ToolSample),
    /// A camera frame: its stamp, what the environment rendered and its camera.
    Frame(i64, &'a RgbdFrame, &'a surgforge_scene::camera::Camera),
}

/// The number of camera frames and tool samples of a demonstration of `script`.
pub fn episode_counts(script: &Script, params: &ExpertParams) -> (usize, usize) {
    let frames = (script.duration_s() * params.camera_hz).floor() as usize + 1;
    let last_frame_ns = frame_time_ns(params.camera_hz, frames - 1);
    let mut tool_samples = 0;
    while tool_time_ns(params.tool_hz, tool_samples) < last_frame_ns {
        tool_samples += 1;
    }
    (frames, tool_samples + 1)
}

/// Drives `env` with `script`: the environment steps to every tool and camera instant in time order
/// (the script's state at that instant is the action), and `on` gets each tool sample (the
/// environment's state) and each camera frame (its rendering: the incision, the tumour where the
/// grasper carries it). `seed` drives the environment's randomisation. Returns the episode's
/// metrics.
pub fn drive(
    env: &mut Env,
    script: &Script,
    params: &ExpertParams,
    seed: u64,
    mut on: impl FnMut(Event<'_>) -> Result<(), ExpertError>,
) -> Result<EpisodeMetrics, ExpertError> {
    let (frames, tool_samples) = episode_counts(script, params);
    env.reset_to(seed, &script.sample(0.0).state());
    let mut now = T0_NS;
    let mut step_to = |env: &mut Env, t: i64| {
        if t > now {
            env.step_for(&script.sample(seconds(t)).state(), (t - now) as f64 * 1e-9);
            now = t;
        }
    };
    let mut next_tool = 0;
    for i in 0..=frames {
        let frame_t = (i < frames).then(|| frame_time_ns(params.camera_hz, i));
        while next_tool < tool_samples && frame_t.is_none_or(|t| tool_time_ns(params.tool_hz, next_tool) <= t) {
            let tt = tool_time_ns(params.tool_hz, next_tool);
            step_to(env, tt);
            on(Event::Tools(tt, env_sample(env, seconds(tt))))?;
            next_tool += 1;
        }
        if let Some(t) = frame_t {
            step_to(env, t);
            env.render();
            on(Event::Frame(t, env.frame(), env.camera()))?;
        }
    }
    Ok(env.metrics())
}

/// Drives `env` with `script` ([`drive`]) and writes one episode's bag directory `dir` (replaced if
/// it exists). Returns what was written and the episode's metrics.
pub fn write_episode(
    env: &mut Env,
    script: &Script,
    params: &ExpertParams,
    seed: u64,
    id: &str,
    dir: &Path,
) -> Result<(WrittenBag, EpisodeMetrics), ExpertError> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io(dir))?;
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let file_name = format!("{id}_0.mcap");
    let mcap = dir.join(&file_name);
    let mut w = bag::EpisodeBagWriter::create(&mcap, params.compression)?;
    let (frames, tool_samples) = episode_counts(script, params);
    let metrics = drive(env, script, params, seed, |e| match e {
        Event::Tools(t, s) => w.write_tools(&s, t),
        Event::Frame(t, f, camera) => w.write_frame(f, camera, t),
    })?;
    let (counts, start, end) = w.finish()?;
    let meta = dir.join("metadata.yaml");
    std::fs::write(&meta, bag::metadata_yaml(&file_name, &counts, start, end)).map_err(io(&meta))?;
    let messages = counts.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    Ok((WrittenBag { frames, tool_samples, messages, start_ns: start, end_ns: end, mcap }, metrics))
}

/// The expert stage: `episodes` demonstrations of the scene in `scene_dir`, written as rosbag2
/// directories `out_dir/episode_NNN/`. Episode `i` is seeded with [`episode_seed`]`(seed, i)`.
pub fn synth_demos(
    scene_dir: &Path,
    episodes: usize,
    seed: u64,
    params: &ExpertParams,
    out_dir: &Path,
) -> Result<Vec<EpisodeSummary>, ExpertError> {
    params.validate()?;
    let scene = ExpertScene::load(scene_dir)?;
    synth_demos_of(&scene, episodes, seed, params, out_dir)
}

/// [`synth_demos`] on a scene already in memory.
pub fn synth_demos_of(
    scene: &ExpertScene,
    episodes: usize,
    seed: u64,
    params: &ExpertParams,
    out_dir: &Path,
) -> Result<Vec<EpisodeSummary>, ExpertError> {
    params.validate()?;
    std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
    let mut env = Env::new(scene.clone(), sim_params(params))?;
    let mut out = Vec::with_capacity(episodes);
    for index in 0..episodes {
        let id = format!("episode_{index:03}");
        let eseed = episode_seed(seed, index);
        let script = Script::plan(scene, params, eseed)?;
        let dir = out_dir.join(&id);
        let (WrittenBag { frames, tool_samples, messages, start_ns, end_ns, mcap }, sim) =
            write_episode(&mut env, &script, params, eseed, &id, &dir)?;
        let bytes = std::fs::metadata(&mcap).map_err(io(&mcap))?.len();
        out.push(EpisodeSummary {
            id,
            dir,
            mcap,
            seed: eseed,
            frames,
            tool_samples,
            messages,
            start_ns,
            end_ns,
            bytes,
            timeline: *script.timeline(),
            path_length_mm: script.path_length_mm(),
            sim,
        });
    }
    Ok(out)
}
