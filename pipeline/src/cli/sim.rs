//! `pipeline sim`: the environment (`surgforge-sim`) from the command line — replaying recorded
//! episodes' actions through it, and rendering the scripted expert's run in it as PNG frames.
//!
//! Exit codes: 0 done (a replay that fails the task is a result, not an error); 1 a dataset, scene
//! or parameter file that cannot be read (`error: …` names it); 2 bad usage.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;
use surgforge_contract::ToolState;
use surgforge_sim::{Env, EpisodeMetrics, SimParams};

#[derive(Subcommand)]
pub enum SimCommand {
    /// Replay recorded episodes' actions through the environment of their scene and print each
    /// one's metrics (success or the failure's reason, path coverage, largest deviation from the
    /// path, healthy tissue cut, penetration, duration, clamps).
    ///
    /// The episode starts at its first recorded state; its action t (the state at frame t + 1) is
    /// stepped for the time to frame t + 1. After the last action the episode holds it until it is
    /// done or the time limit passes. The scene is the dataset's copy (scenes/<patient>/, or
    /// scenes/<patient>/variants/<variant>/ for a variant's episodes).
    Replay {
        /// A dataset version directory (<out>/dataset/<version>/) or a release.
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// Episode keys (<patient>/<episode>); every episode of the version when none is given.
        #[arg(long, value_name = "KEY")]
        episode: Vec<String>,
        /// Add this offset (mm, scene frame) to both tools' recorded positions, e.g. 0,0,5.
        #[arg(long, value_name = "X,Y,Z", value_parser = parse_offset, allow_hyphen_values = true)]
        offset_mm: Option<[f64; 3]>,
        /// The environment's parameters (a TOML table of surgforge-sim's SimParams; defaults otherwise).
        #[arg(long, value_name = "FILE")]
        params: Option<PathBuf>,
        /// Print the results as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Run the scripted expert in the environment of a scene and write what the camera sees as PNG
    /// frames: OUT/frame_NNNN.png (colour) and OUT/depth_NNNN.png (16-bit, mm), every N-th camera
    /// frame, and OUT/metrics.json.
    Render {
        /// A scene stage directory (work/<patient>/scene/, a variant under it, or a dataset's
        /// scenes/<patient>/).
        #[arg(long, value_name = "DIR")]
        scene: PathBuf,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// The expert's episode seed (its speed and tremor) and the randomisation's.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write every N-th frame.
        #[arg(long, default_value_t = 1)]
        every: usize,
        #[arg(long, default_value_t = 224)]
        width: u32,
        #[arg(long, default_value_t = 224)]
        height: u32,
        /// Vertical field of view, degrees (the scene camera's by default).
        #[arg(long)]
        fov_y_deg: Option<f64>,
        /// The environment's parameters (TOML, SimParams); --width/--height/--fov-y-deg override it.
        #[arg(long, value_name = "FILE")]
        params: Option<PathBuf>,
        /// Print the metrics as JSON.
        #[arg(long)]
        json: bool,
    },
}

fn parse_offset(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> =
        s.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    match v[..] {
        [x, y, z] if v.iter().all(|a| a.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("{s:?}: want three finite numbers X,Y,Z")),
    }
}

pub(crate) fn read_params(path: Option<&Path>) -> Result<SimParams, String> {
    read_params_and_keys(path).map(|(p, _)| p)
}

/// [`read_params`], and which top-level keys the file sets (none without a file).
pub(crate) fn read_params_and_keys(path: Option<&Path>) -> Result<(SimParams, BTreeSet<String>), String> {
    let Some(path) = path else { return Ok((SimParams::default(), BTreeSet::new())) };
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let p: SimParams = toml::from_str(&text).map_err(|e| format!("{}: {}", path.display(), e.to_string().trim()))?;
    p.validate().map_err(|e| format!("{}: {e}", path.display()))?;
    let keys = text.parse::<toml::Table>().map(|t| t.keys().cloned().collect()).unwrap_or_default();
    Ok((p, keys))
}

/// Replays `states[0]` then `actions` (stepping to each next stamp), then holds the last action.
pub fn replay(
    env: &mut Env,
    stamps_ns: &[i64],
    states: &[[f32; 16]],
    actions: &[[f32; 16]],
    offset: [f64; 3],
) -> EpisodeMetrics {
    let shift = |s: &[f32; 16]| {
        let mut s = ToolState(*s);
        for k in 0..3 {
            s[k] += offset[k] as f32;
            s[7 + k] += offset[k] as f32;
        }
        s
    };
    let Some(first) = states.first() else { return env.metrics() };
    env.reset_to(0, &shift(first));
    let fallback = 1.0 / env.params().control_hz;
    for (t, a) in actions.iter().enumerate() {
        let dt = match (stamps_ns.get(t), stamps_ns.get(t + 1)) {
            (Some(a), Some(b)) if b > a => (b - a) as f64 * 1e-9,
            _ => fallback,
        };
        env.step_for(&shift(a), dt);
        if env.done() {
            return env.metrics();
        }
    }
    let last = actions.last().map(shift).unwrap_or_else(|| env.state());
    while !env.done() {
        env.step_for(&last, fallback);
    }
    env.metrics()
}

fn print_metrics(key: &str, m: &EpisodeMetrics) {
    let outcome =
        if m.success { "success".to_string() } else { m.failure.map_or("running", |f| f.as_str()).to_string() };
    println!(
        "{key:<44} {outcome:<18} coverage {:>5.1} %  deviation {:>5.2} mm  healthy cut {:>5.1} mm  penetration {:>4.1} mm  {:>5.1} s",
        100.0 * m.path_coverage,
        m.max_path_deviation_mm,
        m.healthy_cut_mm,
        m.max_penetration_mm,
        m.duration_s
    );
}

pub fn command(cmd: SimCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        SimCommand::Replay { dataset, episode, offset_mm, params, json } => {
            let mut p = match read_params(params.as_deref()) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(1));
                }
            };
            // Replays are judged, not looked at: render nothing larger than needed.
            p.width = p.width.min(64);
            p.height = p.height.min(64);
            let episodes = match surgforge_export::read_episodes(&dataset, &episode) {
                Ok(e) => e,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(1));
                }
            };
            let mut results = Vec::new();
            let mut envs: std::collections::BTreeMap<PathBuf, Env> = Default::default();
            for ep in &episodes {
                let e = &ep.entry;
                let dir = surgforge_shard::scene_dir(&dataset, &e.patient_id, &e.scene_id);
                if !envs.contains_key(&dir) {
                    match Env::load(&dir, p.clone()) {
                        Ok(env) => {
                            envs.insert(dir.clone(), env);
                        }
                        Err(err) => {
                            eprintln!("error: episode {} (scene {}): {err}", e.key, dir.display());
                            return Ok(ExitCode::from(1));
                        }
                    }
                }
                let env = envs.get_mut(&dir).expect("inserted above");
                let m = replay(env, &ep.timestamp_ns, &ep.state, &ep.action, offset_mm.unwrap_or([0.0; 3]));
                if !json {
                    print_metrics(&e.key, &m);
                }
                results.push(serde_json::json!({
                    "key": e.key, "patient_id": e.patient_id, "scene_id": e.scene_id, "split": e.split,
                    "frames": e.length, "metrics": m,
                }));
            }
            let succeeded = results.iter().filter(|r| r["metrics"]["success"] == true).count();
            if json {
                let out = serde_json::json!({
                    "dataset": dataset, "offset_mm": offset_mm.unwrap_or([0.0; 3]), "params": p,
                    "episodes": results, "succeeded": succeeded, "total": episodes.len(),
                });
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                println!("{succeeded} of {} episodes succeeded", episodes.len());
            }
            Ok(ExitCode::SUCCESS)
        }
        SimCommand::Render { scene, out, seed, every, width, height, fov_y_deg, params, json } => {
            if every == 0 {
                eprintln!("error: --every must be at least 1");
                return Ok(ExitCode::from(2));
            }
            let mut p = match read_params(params.as_deref()) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(ExitCode::from(1));
                }
            };
            (p.width, p.height) = (width, height);
            if fov_y_deg.is_some() {
                p.fov_y_deg = fov_y_deg;
            }
            match render(&scene, &out, seed, every, p) {
                Ok((frames, m)) => {
                    if json {
                        let v =
                            serde_json::json!({ "scene": scene, "out": out, "frames_written": frames, "metrics": m });
                        println!("{}", serde_json::to_string_pretty(&v)?);
                    } else {
                        print_metrics(&scene.display().to_string(), &m);
                        println!("{frames} frames in {}", out.display());
                    }
                    Ok(ExitCode::SUCCESS)
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    Ok(ExitCode::from(1))
                }
            }
        }
    }
}

/// The expert's run at camera rate in the environment, every `every`-th frame written as PNG.
fn render(scene: &Path, out: &Path, seed: u64, every: usize, p: SimParams) -> anyhow::Result<(usize, EpisodeMetrics)> {
    let expert = surgforge_expert::ExpertParams {
        width: p.width,
        height: p.height,
        fov_y_deg: p.fov_y_deg,
        randomise: p.randomise,
        ..surgforge_expert::ExpertParams::default()
    };
    let mut env = Env::load(scene, p).map_err(|e| anyhow::anyhow!("{}: {e}", scene.display()))?;
    let script = surgforge_expert::Script::plan(env.scene(), &expert, seed)
        .map_err(|e| anyhow::anyhow!("{}: {e}", scene.display()))?;
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    // The frames the expert's bag of this scene and seed would hold.
    let (mut index, mut written) = (0usize, 0usize);
    surgforge_expert::drive(&mut env, &script, &expert, seed, |event| {
        let surgforge_expert::Event::Frame(_, f, _) = event else { return Ok(()) };
        let i = index;
        index += 1;
        if i % every != 0 {
            return Ok(());
        }
        let rgb = surgforge_demos::pixels::RgbImage { width: f.width, height: f.height, data: f.rgb.clone() };
        let depth = surgforge_demos::pixels::DepthImage { width: f.width, height: f.height, data: f.depth_mm.clone() };
        for (name, bytes) in [
            (format!("frame_{i:04}.png"), surgforge_demos::pixels::encode_png_rgb(&rgb)),
            (format!("depth_{i:04}.png"), surgforge_demos::pixels::encode_png_depth(&depth)),
        ] {
            let path = out.join(name);
            let io = |source| surgforge_expert::ExpertError::Io { path: path.clone(), source };
            std::fs::write(&path, bytes.map_err(|e| io(std::io::Error::other(e)))?).map_err(io)?;
        }
        written += 1;
        Ok(())
    })
    .map_err(|e| anyhow::anyhow!("{}: {e}", scene.display()))?;
    let m = env.metrics();
    let path = out.join("metrics.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&m)?).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok((written, m))
}
