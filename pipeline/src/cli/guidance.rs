//! `pipeline guidance synth | fit | predict | eval`: camera guidance from demonstrations on the
//! command line, over the study's MAT v5 files (`surgforge-guidance` does the work).
//!
//! Samples are the study's 9-D tuples (left tool, right tool, camera; mm in the task frame, 125 Hz;
//! [`TUPLE_NAMES`]). `fit` fits a Gaussian mixture over the `--inputs` and `--outputs` dimensions
//! (in that order; the model file lists them as its `dimensions`); `predict` and `eval` condition
//! it on the inputs by Gaussian mixture regression. The model file does not record which
//! dimensions are inputs, so `predict` and `eval` take the same `--inputs`/`--outputs` (same
//! defaults: the six tool coordinates → the three camera coordinates).
//!
//! Exit codes: 0 done; 1 an input file, the model file or the fit failed (`error: <file>: <what>` on
//! stderr); 2 bad usage.

use super::guidance_bag;
use anyhow::{Context, bail};
use clap::Subcommand;
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use surgforge_guidance::eval::Measures;
use surgforge_guidance::synthetic::{GuidanceRule, RATE_HZ, guided_demonstration};
use surgforge_guidance::{FitParams, ModelFile, Regression, SelectParams, TUPLE_NAMES, mat_write, study};

const DEFAULT_INPUTS: &str = "left_x,left_y,left_z,right_x,right_y,right_z";
const DEFAULT_OUTPUTS: &str = "camera_x,camera_y,camera_z";

#[derive(Subcommand)]
pub enum GuidanceCommand {
    /// Write synthetic guided demonstrations as study MAT v5 files or ROS 2 bags.
    ///
    /// With `--format mat` (the default): OUT/recording_000.mat, … in the study's layout (a 9×3 cell `data`; positions N×3 in metres in the recording frame, i.e. the task origin
    /// O = (784, 102, −436) mm added back, so reading them gives the synthetic mm tuples). Two tools
    /// on seeded sinusoids; the camera at their midpoint raised by 80 mm + 0.6 × their spread, with a
    /// 0.4 s first-order lag and 0.5 mm noise per axis; 125 Hz. Recording i uses seed S + i; the
    /// same arguments give the same bytes.
    ///
    /// With `--format ros2`: OUT/recording_000/, … rosbag2 directories (MCAP storage) at 125 Hz:
    /// /tools/left/pose and /tools/right/pose, /camera/pose (PoseStamped, metres in the task frame;
    /// the camera's optical frame looks at the tools' midpoint), /tools/{left,right}/button
    /// (std_msgs/Bool); with `--frames WxH` also the endoscope's RGB-D view of the two tips
    /// (/camera/color/image_raw, /camera/depth/image_raw, /camera/color/camera_info) at `--camera-hz`.
    Synth {
        /// Directory that receives the files (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Number of recordings.
        #[arg(long, value_name = "N", default_value_t = 4)]
        recordings: usize,
        /// Samples per recording (125 per second).
        #[arg(long, value_name = "N", default_value_t = 12_500)]
        samples: usize,
        #[arg(long, value_name = "S", default_value_t = 0)]
        seed: u64,
        /// Write each variable zlib-compressed (miCOMPRESSED), as MATLAB's default -v7 does.
        #[arg(long)]
        compress: bool,
        /// `mat` (the study's MAT v5 files) or `ros2` (rosbag2 directories, MCAP storage).
        #[arg(long, value_name = "FORMAT", default_value = "mat", value_parser = ["mat", "ros2"])]
        format: String,
        /// With `--format ros2`: also record the endoscope's RGB-D frames, W×H pixels.
        #[arg(long, value_name = "WxH", value_parser = parse_size)]
        frames: Option<(u32, u32)>,
        /// The frame rate of `--frames` (Hz; a divisor of 125 is exact).
        #[arg(long, value_name = "HZ", default_value_t = 25.0)]
        camera_hz: f64,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Fit a Gaussian mixture to study .mat files' tuples (mm), one N or N chosen by BIC.
    ///
    /// Full covariances, EM with k-means++ initialisation, over the 9-D tuples (mm, task frame) of
    /// the files. With `--components A..B` every N from A to B (inclusive) is
    /// fitted on a subsample, the lowest BIC chosen, and that N refitted on all samples. The model
    /// file (JSON, format `surgforge-guidance-gmm`) is written to a temporary name, then renamed.
    Fit {
        /// .mat files, episode directories with a camera pose (the demos stage's), or folders of either
        /// (sorted by path).
        #[arg(long, value_name = "PATH", required = true, num_args = 1..)]
        from: Vec<PathBuf>,
        /// With a dataset version in --from: only its episodes of this split (train, validation or
        /// test); all splits without it.
        #[arg(long, value_name = "SPLIT", value_parser = ["train", "validation", "test"])]
        split: Option<String>,
        /// Dimensions conditioned on, by name or tuple index (0–8), comma-separated.
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_INPUTS)]
        inputs: Vec<String>,
        /// Dimensions predicted, by name or tuple index (0–8), comma-separated.
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_OUTPUTS)]
        outputs: Vec<String>,
        /// Number of components N, or a range A..B (inclusive) to choose N from by BIC.
        #[arg(long, value_name = "N|A..B", default_value = "20", value_parser = parse_components)]
        components: Components,
        /// Samples each fit of a `--components` sweep uses (seeded, without replacement), or `all`.
        #[arg(long, value_name = "N|all", default_value = "50000", value_parser = parse_subsample)]
        subsample: Subsample,
        /// Stop when the mean log-likelihood per sample changes by less than this (nats).
        #[arg(long, default_value_t = FitParams::default().tol)]
        tol: f64,
        /// Iteration cap of each restart.
        #[arg(long, default_value_t = FitParams::default().max_iter)]
        max_iter: usize,
        /// Added to every covariance's diagonal (mm²).
        #[arg(long, default_value_t = FitParams::default().reg_covar)]
        reg_covar: f64,
        /// Restarts from different seeds; the best final log-likelihood is kept.
        #[arg(long, default_value_t = FitParams::default().n_init)]
        n_init: usize,
        #[arg(long, default_value_t = FitParams::default().seed)]
        seed: u64,
        /// The model file to write (JSON).
        #[arg(long, value_name = "MODEL")]
        out: PathBuf,
        /// With a range of components: write the BIC/AIC curve as this SVG, and its numbers as JSON
        /// next to it (same name, .json).
        #[arg(long, value_name = "SVG")]
        curve: Option<PathBuf>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Predict the camera (mm) from the tools by Gaussian mixture regression, as a CSV.
    ///
    /// The outputs (the camera position, mm in the task frame) from the inputs (the tools): the conditional mean, and with `--covariance` the conditional
    /// covariance (mm², row-major). Reads study .mat files (their tuples, in sorted path order) or a
    /// CSV whose header names the inputs (other columns are ignored). Writes a CSV: a header, then
    /// one row per sample, numbers as the shortest text that reads back to the same f64.
    Predict {
        /// The model file `pipeline guidance fit` wrote.
        #[arg(long, value_name = "MODEL")]
        model: PathBuf,
        /// .mat files, episode directories with a camera pose, folders of either, or one .csv with a
        /// header row of input names.
        #[arg(long, value_name = "PATH", required = true, num_args = 1..)]
        from: Vec<PathBuf>,
        /// With a dataset version in --from: only its episodes of this split (train, validation or
        /// test); all splits without it.
        #[arg(long, value_name = "SPLIT", value_parser = ["train", "validation", "test"])]
        split: Option<String>,
        /// The model's dimensions conditioned on, by name or model index, comma-separated.
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_INPUTS)]
        inputs: Vec<String>,
        /// The model's dimensions predicted, by name or model index, comma-separated.
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_OUTPUTS)]
        outputs: Vec<String>,
        /// The CSV to write.
        #[arg(long, value_name = "CSV")]
        out: PathBuf,
        /// Also write the conditional covariance (outputs × outputs values per row,
        /// columns `cov_<a>_<b>`).
        #[arg(long)]
        covariance: bool,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Camera error (mm) and camera-to-tools distance of a model on held-out .mat files.
    ///
    /// The camera position error (Euclidean, mm:
    /// mean, median, 95th percentile, max), the error of always predicting the model's mean camera
    /// position (a baseline), and the camera-to-tools distance (camera to the midpoint of the two
    /// tools, mm; the study compares zoom this way) of the prediction and of the demonstration: the
    /// mean of each and the mean absolute difference. One row per file and a total.
    Eval {
        /// The model file `pipeline guidance fit` wrote.
        #[arg(long, value_name = "MODEL")]
        model: PathBuf,
        /// Held-out .mat files, episode directories with a camera pose, or folders of either.
        #[arg(long, value_name = "PATH", required = true, num_args = 1..)]
        from: Vec<PathBuf>,
        /// With a dataset version in --from: only its episodes of this split (train, validation or
        /// test); all splits without it.
        #[arg(long, value_name = "SPLIT", value_parser = ["train", "validation", "test"])]
        split: Option<String>,
        /// The model's dimensions conditioned on, by name or model index, comma-separated.
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_INPUTS)]
        inputs: Vec<String>,
        /// The camera's dimensions in the model (three, x y z).
        #[arg(long, value_name = "NAMES", value_delimiter = ',', default_value = DEFAULT_OUTPUTS)]
        outputs: Vec<String>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// `--components`: one N, or an inclusive range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Components {
    One(usize),
    Range(usize, usize),
}

fn parse_components(s: &str) -> Result<Components, String> {
    let num = |t: &str| t.trim().parse::<usize>().map_err(|_| format!("{t:?} is not a number of components"));
    let c = match s.split_once("..") {
        Some((a, b)) => Components::Range(num(a)?, num(b.trim_start_matches('='))?),
        None => Components::One(num(s)?),
    };
    match c {
        Components::One(0) => Err("need at least 1 component".into()),
        Components::Range(a, b) if a == 0 || b < a => Err(format!("range {a}..{b} is empty or starts at 0")),
        c => Ok(c),
    }
}

/// `--subsample`: a sample count, or `all` (`None`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subsample(pub Option<usize>);

fn parse_subsample(s: &str) -> Result<Subsample, String> {
    if s.eq_ignore_ascii_case("all") {
        return Ok(Subsample(None));
    }
    match s.parse::<usize>() {
        Ok(0) | Err(_) => Err(format!("{s:?} is neither a positive number of samples nor `all`")),
        Ok(n) => Ok(Subsample(Some(n))),
    }
}

/// A problem with an input file, the model file or the data (exit 1), as opposed to bad usage
/// (exit 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct InputFailed(String);

fn failed(msg: impl std::fmt::Display) -> anyhow::Error {
    InputFailed(msg.to_string()).into()
}

/// Runs one `pipeline guidance` command.
pub fn command(command: GuidanceCommand) -> anyhow::Result<ExitCode> {
    let result = match command {
        GuidanceCommand::Synth { out, recordings, samples, seed, compress, format, frames, camera_hz, json } => {
            if format != "ros2" && frames.is_some() {
                bail!("--frames: only with --format ros2");
            }
            if !(camera_hz > 0.0 && camera_hz <= RATE_HZ) {
                bail!("--camera-hz {camera_hz}: give a rate in (0, 125]");
            }
            let frames = frames.map(|(width, height)| guidance_bag::Frames { width, height, camera_hz });
            let as_bag = format == "ros2";
            synth(&SynthArgs { out, recordings, samples, seed, compress, as_bag, frames, json })
        }
        GuidanceCommand::Fit {
            from,
            split,
            inputs,
            outputs,
            components,
            subsample,
            tol,
            max_iter,
            reg_covar,
            n_init,
            seed,
            out,
            curve,
            json,
        } => {
            let params = FitParams { tol, max_iter, reg_covar, n_init, seed, ..FitParams::default() };
            fit(&FitArgs { from, split, inputs, outputs, components, subsample, params, out, curve, json })
        }
        GuidanceCommand::Predict { model, from, split, inputs, outputs, out, covariance, json } => {
            predict(&model, &from, split.as_deref(), &inputs, &outputs, &out, covariance, json)
        }
        GuidanceCommand::Eval { model, from, split, inputs, outputs, json } => {
            eval(&model, &from, split.as_deref(), &inputs, &outputs, json)
        }
    };
    match result {
        Err(e) if e.chain().any(|c| c.is::<InputFailed>()) => {
            eprintln!("error: {e:#}");
            Ok(ExitCode::from(1))
        }
        other => other,
    }
}

// ---------------------------------------------------------------------------------------------
// synth

/// Tool speed by backward difference (m/s; 0 for the first sample): what the synthetic files hold
/// as `leftTool velocity` / `rightTool velocity`.
fn tool_speed(tuples: &[f64], offset: usize) -> Vec<f64> {
    let rows: Vec<&[f64]> = tuples.chunks_exact(9).collect();
    (0..rows.len())
        .map(|i| {
            if i == 0 {
                return 0.0;
            }
            let d2: f64 = (0..3).map(|a| (rows[i][offset + a] - rows[i - 1][offset + a]).powi(2)).sum();
            d2.sqrt() / 1000.0 * RATE_HZ
        })
        .collect()
}

struct SynthArgs {
    out: PathBuf,
    recordings: usize,
    samples: usize,
    seed: u64,
    compress: bool,
    as_bag: bool,
    frames: Option<guidance_bag::Frames>,
    json: bool,
}

/// `--frames WxH`.
fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("{s:?}: give WxH, e.g. 64x48"))?;
    let n = |t: &str| t.trim().parse::<u32>().ok().filter(|v| (8..=4096).contains(v));
    match (n(w), n(h)) {
        (Some(w), Some(h)) => Ok((w, h)),
        _ => Err(format!("{s:?}: width and height from 8 to 4096 pixels")),
    }
}

fn synth(a: &SynthArgs) -> anyhow::Result<ExitCode> {
    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let rule = GuidanceRule::default();
    let mut made = Vec::new();
    for r in 0..a.recordings {
        let s = a.seed.wrapping_add(r as u64);
        let tuples = guided_demonstration(a.samples, &rule, s);
        let buttons = vec![0u8; a.samples];
        if a.as_bag {
            let dir = out.join(format!("recording_{r:03}"));
            if dir.exists() {
                return Err(failed(format!("{}: exists already (remove it or pick another --out)", dir.display())));
            }
            // Written under a temporary name, then renamed: no half bag where a result belongs.
            let tmp = out.join(format!(".recording_{r:03}.tmp-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&tmp);
            let name = format!("recording_{r:03}");
            let written = guidance_bag::write_guided_bag(&tmp, &name, &tuples, [&buttons, &buttons], a.frames)
                .and_then(|counts| {
                    std::fs::rename(&tmp, &dir).with_context(|| format!("renaming {}", tmp.display()))?;
                    Ok(counts)
                });
            let counts = match written {
                Ok(c) => c,
                Err(e) => {
                    let _ = std::fs::remove_dir_all(&tmp);
                    return Err(e);
                }
            };
            made.push(json!({ "bag": dir, "samples": a.samples, "seed": s, "messages": counts }));
        } else {
            let (lv, rv) = (tool_speed(&tuples, 0), tool_speed(&tuples, 3));
            let bytes = mat_write::encode(&study::to_mat(&tuples, [&lv, &rv], [&buttons, &buttons]), a.compress);
            let path = out.join(format!("recording_{r:03}.mat"));
            crate::store::write_atomic(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
            made.push(json!({ "file": path, "samples": a.samples, "seed": s, "bytes": bytes.len() }));
        }
    }
    if a.json {
        println!(
            "{}",
            json!({ "out": out, "recordings": made, "rate_hz": RATE_HZ, "rule": rule, "compressed": a.compress,
                    "format": if a.as_bag { "ros2" } else { "mat" } })
        );
    } else {
        let what = if a.as_bag { "ROS 2 bags" } else { "MAT files" };
        println!("wrote {} recordings ({what}) of {} samples into {}", a.recordings, a.samples, out.display());
    }
    Ok(ExitCode::SUCCESS)
}

// ---------------------------------------------------------------------------------------------
// reading recordings

/// The recordings named: .mat files, episode directories (with `episode.json` and a
/// `camera_pose.csv`, as the demos stage writes them), dataset versions (a directory with
/// `dataset.json` whose shards have `observation.camera_pose`), and folders of .mat files or episode
/// directories (a folder's *.mat files, its episode subdirectories, or a demos stage directory's
/// `episodes/`); sorted, without duplicates.
fn mat_files(from: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let is_episode = |p: &Path| p.join("episode.json").is_file();
    let mut files = Vec::new();
    for p in from {
        if p.is_dir() && (is_episode(p) || is_dataset(p)) {
            files.push(p.clone());
        } else if p.is_dir() {
            let dir = if p.join("episodes").is_dir() { p.join("episodes") } else { p.clone() };
            let entries = std::fs::read_dir(&dir).map_err(|e| failed(format!("{}: {e}", dir.display())))?;
            let before = files.len();
            for e in entries {
                let path = e.map_err(|e| failed(format!("{}: {e}", dir.display())))?.path();
                let mat = path.is_file() && path.extension().is_some_and(|x| x.eq_ignore_ascii_case("mat"));
                if mat || (path.is_dir() && is_episode(&path)) {
                    files.push(path);
                }
            }
            if files.len() == before {
                return Err(failed(format!(
                    "{}: no .mat files, episode directories or dataset.json in this folder",
                    p.display()
                )));
            }
        } else if p.exists() {
            files.push(p.clone());
        } else {
            return Err(failed(format!("{}: no such file or directory", p.display())));
        }
    }
    files.sort();
    files.dedup();
    Ok(files)
}

fn is_dataset(p: &Path) -> bool {
    p.join("dataset.json").is_file()
}

/// One recording's tuples (`n × 9`, mm, task frame).
struct Recording {
    /// The .mat file, the episode directory, or `<dataset version>/<patient>/<episode>`.
    file: PathBuf,
    tuples: Vec<f64>,
}

impl Recording {
    fn len(&self) -> usize {
        self.tuples.len() / 9
    }
}

/// An episode directory's 9-D tuples ([`state_tuples`], the camera from `camera_pose.csv`).
fn episode_tuples(dir: &Path) -> anyhow::Result<Vec<f64>> {
    let ep = surgforge_demos::episode::read_episode_dir(dir).map_err(failed)?;
    let Some(camera) = ep.camera_poses else {
        return Err(failed(format!(
            "{}: the episode has no camera_pose.csv (map a camera_pose topic in the demos stage)",
            dir.display()
        )));
    };
    Ok(surgforge_guidance::dataset::state_tuples(ep.states.iter().map(|s| &s.0), camera.iter().map(|c| c.position)))
}

/// A dataset version's episodes of `split` (all with `None`) that record the camera pose, each a
/// recording named `<dataset>/<patient>/<episode>`; an error when none does.
fn dataset_recordings(dir: &Path, split: Option<&str>) -> anyhow::Result<Vec<Recording>> {
    let (episodes, total) = surgforge_guidance::dataset::read_dataset_tuples(dir).map_err(failed)?;
    let recs: Vec<Recording> = episodes
        .into_iter()
        .filter(|e| split.is_none_or(|s| e.split == s))
        .map(|e| Recording { file: dir.join(&e.key), tuples: e.tuples })
        .collect();
    if recs.is_empty() {
        let which = split.map_or(String::new(), |s| format!(" in split {s}"));
        return Err(failed(format!(
            "{}: no episode{which} of its {total} records a camera pose (the shards need \
             observation.camera_pose: map a camera_pose topic in [stages.demos.mapping])",
            dir.display()
        )));
    }
    Ok(recs)
}

/// The recordings of `files` ([`mat_files`]); a dataset version gives its episodes of `split`.
fn read_recordings(files: &[PathBuf], split: Option<&str>) -> anyhow::Result<Vec<Recording>> {
    let mut out = Vec::new();
    for f in files {
        if f.is_dir() && is_dataset(f) {
            out.extend(dataset_recordings(f, split)?);
            continue;
        }
        let tuples = if f.is_dir() { episode_tuples(f)? } else { study::read_study(f).map_err(failed)?.tuples };
        if tuples.is_empty() {
            return Err(failed(format!("{}: the recording has no samples", f.display())));
        }
        out.push(Recording { file: f.clone(), tuples });
    }
    Ok(out)
}

/// Columns `cols` of row-major `n × width` values, row-major `n × cols.len()`.
fn columns(values: &[f64], width: usize, cols: &[usize]) -> Vec<f64> {
    values.chunks_exact(width).flat_map(|row| cols.iter().map(move |&c| row[c])).collect()
}

/// Tuple indices of dimensions named or numbered (0–8) on the command line.
fn tuple_indices(names: &[String], flag: &str) -> anyhow::Result<Vec<usize>> {
    names
        .iter()
        .map(|n| {
            let n = n.trim();
            TUPLE_NAMES
                .iter()
                .position(|t| *t == n)
                .or_else(|| n.parse::<usize>().ok().filter(|&i| i < TUPLE_NAMES.len()))
                .ok_or_else(|| anyhow::anyhow!("{flag}: no dimension {n:?} (have {})", TUPLE_NAMES.join(", ")))
        })
        .collect()
}

fn check_disjoint(inputs: &[usize], outputs: &[usize]) -> anyhow::Result<()> {
    let all: Vec<usize> = inputs.iter().chain(outputs).copied().collect();
    for (i, a) in all.iter().enumerate() {
        if all[..i].contains(a) {
            bail!("--inputs/--outputs: dimension {a} is listed twice");
        }
    }
    if inputs.is_empty() || outputs.is_empty() {
        bail!("--inputs and --outputs need at least one dimension each");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// fit

struct FitArgs {
    from: Vec<PathBuf>,
    split: Option<String>,
    inputs: Vec<String>,
    outputs: Vec<String>,
    components: Components,
    subsample: Subsample,
    params: FitParams,
    out: PathBuf,
    curve: Option<PathBuf>,
    json: bool,
}

fn fit(a: &FitArgs) -> anyhow::Result<ExitCode> {
    let (inputs, outputs) = (tuple_indices(&a.inputs, "--inputs")?, tuple_indices(&a.outputs, "--outputs")?);
    check_disjoint(&inputs, &outputs)?;
    let curve_json = match &a.curve {
        Some(svg) if matches!(a.components, Components::One(_)) => {
            bail!("--curve {}: a curve needs a range of components (--components A..B)", svg.display())
        }
        Some(svg) => {
            let j = svg.with_extension("json");
            if &j == svg {
                bail!("--curve {}: name the SVG (its numbers go to the same name with .json)", svg.display());
            }
            Some(j)
        }
        None => None,
    };
    let dims: Vec<usize> = inputs.iter().chain(&outputs).copied().collect();
    let names: Vec<&str> = dims.iter().map(|&i| TUPLE_NAMES[i]).collect();
    let started = Instant::now();
    let files = mat_files(&a.from)?;
    let recordings = read_recordings(&files, a.split.as_deref())?;
    let samples: Vec<f64> = recordings.iter().flat_map(|r| columns(&r.tuples, 9, &dims)).collect();
    let n = samples.len() / dims.len();
    eprintln!("guidance fit: {n} samples × {} dimensions from {} files", dims.len(), files.len());

    let mut sweep = None;
    let k = match a.components {
        Components::One(k) => k,
        Components::Range(lo, hi) => {
            let sp = SelectParams {
                min_components: lo,
                max_components: hi,
                subsample: a.subsample.0,
                fit: a.params.clone(),
            };
            let used = sp.subsample.map_or(n, |m| m.min(n));
            eprintln!("guidance fit: BIC sweep over N = {lo}..={hi} on {used} samples");
            let t = Instant::now();
            let sel =
                surgforge_guidance::select(&samples, dims.len(), &sp).map_err(|e| failed(format!("sweep: {e}")))?;
            eprintln!("guidance fit: sweep took {:.1} s; lowest BIC at N = {}", t.elapsed().as_secs_f64(), sel.chosen);
            if let (Some(svg), Some(j)) = (&a.curve, &curve_json) {
                write_new(svg, surgforge_guidance::select::curve_svg(&sel).as_bytes())?;
                let mut text = serde_json::to_vec_pretty(&sel)?;
                text.push(b'\n');
                write_new(j, &text)?;
            }
            let k = sel.chosen;
            sweep = Some(sel);
            k
        }
    };
    let params = FitParams { n_components: k, ..a.params.clone() };
    eprintln!("guidance fit: fitting N = {k} on {n} samples");
    let t = Instant::now();
    let fitted = surgforge_guidance::fit(&samples, dims.len(), &params).map_err(|e| failed(format!("fit: {e}")))?;
    let fit_seconds = t.elapsed().as_secs_f64();
    let model = ModelFile::from_fit(&fitted, &params, &names, "mm");
    if let Some(parent) = a.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    surgforge_guidance::write_model(&a.out, &model).map_err(failed)?;
    let s = &fitted.stats;
    eprintln!(
        "guidance fit: {} iterations ({}), mean log-likelihood {:.4} nats, {:.1} s; wrote {}",
        s.iterations,
        if s.converged { "converged" } else { "not converged" },
        s.log_likelihood,
        fit_seconds,
        a.out.display()
    );
    let summary = json!({
        "files": files,
        "n_samples": n,
        "dimensions": names,
        "inputs": &names[..inputs.len()],
        "outputs": &names[inputs.len()..],
        "n_components": k,
        "log_likelihood": s.log_likelihood,
        "iterations": s.iterations,
        "converged": s.converged,
        "bic": s.bic,
        "aic": s.aic,
        "seconds": started.elapsed().as_secs_f64(),
        "fit_seconds": fit_seconds,
        "model": a.out,
        "curve": a.curve,
        "curve_json": curve_json,
        "sweep": sweep.as_ref().map(|s| json!({
            "min_components": s.curve.first().map(|p| p.n_components),
            "max_components": s.curve.last().map(|p| p.n_components),
            "chosen": s.chosen,
            "best_aic": s.best_aic,
            "n_samples": s.n_samples,
        })),
    });
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "N = {k}, {n} samples, mean log-likelihood {} nats, BIC {}, {} iterations{}; model {}",
            s.log_likelihood,
            s.bic,
            s.iterations,
            if s.converged { "" } else { " (not converged)" },
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes an output file atomically, creating its folder.
fn write_new(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    crate::store::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

// ---------------------------------------------------------------------------------------------
// predict and eval

/// A model conditioned on `--inputs` to give `--outputs`, with the model dimensions' names.
struct Conditioned {
    model: ModelFile,
    regression: Regression,
}

impl Conditioned {
    fn load(path: &Path, inputs: &[String], outputs: &[String]) -> anyhow::Result<Conditioned> {
        let model = surgforge_guidance::read_model(path).map_err(failed)?;
        let idx = |names: &[String], flag: &str| {
            let names: Vec<&str> = names.iter().map(|s| s.trim()).collect();
            model.indices(&names).map_err(|e| anyhow::anyhow!("{flag}: {e} in the model {}", path.display()))
        };
        let (i, o) = (idx(inputs, "--inputs")?, idx(outputs, "--outputs")?);
        let gmm = model.gmm().map_err(|e| failed(format!("{}: {e}", path.display())))?;
        let regression = Regression::new(&gmm, &i, &o).map_err(|e| anyhow::anyhow!("--inputs/--outputs: {e}"))?;
        Ok(Conditioned { model, regression })
    }

    fn name(&self, i: usize) -> &str {
        &self.model.dimensions[i]
    }

    fn output_names(&self) -> Vec<&str> {
        self.regression.outputs().iter().map(|&i| self.name(i)).collect()
    }

    /// The tuple columns of some model dimensions (which must be tuple names to read .mat files).
    fn tuple_columns(&self, dims: &[usize]) -> anyhow::Result<Vec<usize>> {
        dims.iter()
            .map(|&d| {
                TUPLE_NAMES.iter().position(|t| *t == self.name(d)).ok_or_else(|| {
                    anyhow::anyhow!(
                        "model dimension {:?} is not one of the study tuple's ({}), so it cannot be read from .mat files",
                        self.name(d),
                        TUPLE_NAMES.join(", ")
                    )
                })
            })
            .collect()
    }

    /// The mixture's mean of the outputs: the baseline prediction.
    fn mean_outputs(&self) -> Vec<f64> {
        surgforge_guidance::eval::mixture_mean(&self.model, self.regression.outputs())
    }
}

/// Queries from a CSV with a header: the columns named `names`, row-major.
fn read_csv_inputs(path: &Path, names: &[&str]) -> anyhow::Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| failed(format!("{}: {e}", path.display())))?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or_else(|| failed(format!("{}: empty, no header row", path.display())))?;
    let header: Vec<&str> = header.split(',').map(|h| h.trim().trim_matches('"')).collect();
    let cols: Vec<usize> = names
        .iter()
        .map(|n| {
            header.iter().position(|h| h == n).ok_or_else(|| {
                failed(format!("{}: the header has no column {n:?} (it has {})", path.display(), header.join(", ")))
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let mut out = Vec::new();
    for (line, l) in lines {
        let fields: Vec<&str> = l.split(',').collect();
        if fields.len() != header.len() {
            return Err(failed(format!(
                "{}: line {}: {} fields, the header has {}",
                path.display(),
                line + 1,
                fields.len(),
                header.len()
            )));
        }
        for &c in &cols {
            let f = fields[c].trim().trim_matches('"');
            let v = f.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                failed(format!(
                    "{}: line {}, column {:?}: {f:?} is not a finite number",
                    path.display(),
                    line + 1,
                    header[c]
                ))
            })?;
            out.push(v);
        }
    }
    Ok(out)
}

fn is_csv(p: &Path) -> bool {
    p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("csv"))
}

#[allow(clippy::too_many_arguments)]
fn predict(
    model_path: &Path,
    from: &[PathBuf],
    split: Option<&str>,
    inputs: &[String],
    outputs: &[String],
    out: &Path,
    covariance: bool,
    json: bool,
) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let m = Conditioned::load(model_path, inputs, outputs)?;
    let input_names: Vec<&str> = m.regression.inputs().iter().map(|&i| m.name(i)).collect();
    let (x, sources) = if from.iter().any(|p| is_csv(p)) {
        if from.len() != 1 {
            bail!("--from: give one .csv, or .mat files and folders, not both");
        }
        let x = read_csv_inputs(&from[0], &input_names)?;
        let rows = x.len() / input_names.len();
        (x, vec![json!({ "file": from[0], "rows": rows })])
    } else {
        let cols = m.tuple_columns(m.regression.inputs())?;
        let files = mat_files(from)?;
        let recs = read_recordings(&files, split)?;
        let sources = recs.iter().map(|r| json!({ "file": r.file, "rows": r.len() })).collect();
        (recs.iter().flat_map(|r| columns(&r.tuples, 9, &cols)).collect(), sources)
    };
    let di = input_names.len();
    let n = x.len() / di;
    eprintln!("guidance predict: {n} queries");
    let mean = m.regression.predict_batch(&x).map_err(|e| failed(format!("predict: {e}")))?;
    let out_names = m.output_names();
    let dout = out_names.len();
    let cov = if covariance {
        let parts: Vec<Vec<f64>> = x
            .par_chunks(di)
            .map(|q| m.regression.predict_with_covariance(q).map(|(_, c)| c))
            .collect::<Result<_, _>>()
            .map_err(|e| failed(format!("predict: {e}")))?;
        Some(parts.concat())
    } else {
        None
    };
    let mut header: Vec<String> = out_names.iter().map(|s| s.to_string()).collect();
    if cov.is_some() {
        for a in &out_names {
            for b in &out_names {
                header.push(format!("cov_{a}_{b}"));
            }
        }
    }
    let mut text = header.join(",");
    text.push('\n');
    for r in 0..n {
        let mut row: Vec<String> = mean[r * dout..(r + 1) * dout].iter().map(|v| format!("{v}")).collect();
        if let Some(c) = &cov {
            row.extend(c[r * dout * dout..(r + 1) * dout * dout].iter().map(|v| format!("{v}")));
        }
        text.push_str(&row.join(","));
        text.push('\n');
    }
    write_new(out, text.as_bytes())?;
    if json {
        println!(
            "{}",
            json!({
                "model": model_path, "from": sources, "rows": n, "inputs": input_names, "outputs": out_names,
                "covariance": covariance, "out": out, "seconds": started.elapsed().as_secs_f64(),
            })
        );
    } else {
        println!("{n} predictions of {} into {}", out_names.join(", "), out.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The value at fraction `p` of sorted values, interpolating linearly between order statistics
/// (numpy's default percentile).
fn eval(
    model_path: &Path,
    from: &[PathBuf],
    split: Option<&str>,
    inputs: &[String],
    outputs: &[String],
    json: bool,
) -> anyhow::Result<ExitCode> {
    let m = Conditioned::load(model_path, inputs, outputs)?;
    if m.output_names() != ["camera_x", "camera_y", "camera_z"] {
        bail!("--outputs: eval compares camera positions, so the outputs must be camera_x,camera_y,camera_z");
    }
    let cols = m.tuple_columns(m.regression.inputs())?;
    let files = mat_files(from)?;
    let recs = read_recordings(&files, split)?;
    let base = m.mean_outputs();
    let mut rows = Vec::new();
    let mut total = Measures::default();
    for r in &recs {
        let ms = Measures::of_tuples(&m.regression, &cols, &base, &r.tuples)
            .map_err(|e| failed(format!("{}: {e}", r.file.display())))?;
        let mut row = ms.report();
        row["file"] = json!(r.file);
        rows.push(row);
        total.extend(&ms);
    }
    let mut total = total.report();
    total["file"] = serde_json::Value::Null;
    if json {
        println!("{}", json!({ "model": model_path, "files": rows, "total": total }));
    } else {
        println!(
            "{:<40} {:>8} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>10}",
            "file", "samples", "mean mm", "median", "p95", "max", "baseline", "dist demo", "dist pred", "|Δ dist|"
        );
        for r in rows.iter().chain(std::iter::once(&total)) {
            let name = r["file"].as_str().map_or_else(|| "total".to_string(), str::to_string);
            let f = |a: &str, b: &str| r[a][b].as_f64().unwrap_or(f64::NAN);
            println!(
                "{:<40} {:>8} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
                name,
                r["n_samples"],
                f("camera_error_mm", "mean"),
                f("camera_error_mm", "median"),
                f("camera_error_mm", "p95"),
                f("camera_error_mm", "max"),
                r["baseline_error_mm"].as_f64().unwrap_or(f64::NAN),
                f("camera_to_tools_mm", "demonstration_mean"),
                f("camera_to_tools_mm", "predicted_mean"),
                f("camera_to_tools_mm", "mean_abs_difference"),
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_parse_one_or_an_inclusive_range() {
        assert_eq!(parse_components("3"), Ok(Components::One(3)));
        assert_eq!(parse_components("1..30"), Ok(Components::Range(1, 30)));
        assert_eq!(parse_components("2..=4"), Ok(Components::Range(2, 4)));
        assert!(parse_components("0").is_err());
        assert!(parse_components("5..2").is_err());
        assert!(parse_components("x").is_err());
        assert_eq!(parse_subsample("all"), Ok(Subsample(None)));
        assert!(parse_subsample("0").is_err());
    }
}
