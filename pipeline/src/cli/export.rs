//! `pipeline export lerobot`: a dataset version as a LeRobot v3.0 dataset (`surgforge-export` does
//! the work).
//!
//! Exit codes: 0 written; 1 the dataset does not verify, an episode cannot be exported or the video
//! encoder failed (`error: …` on stderr, nothing left at `--out`); 2 bad usage.

use clap::{Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use surgforge_export::{ImageStorage, LeRobotParams};

#[derive(Clone, Copy, ValueEnum)]
pub enum Images {
    /// Image features inside the data parquet (PNG bytes as the shards hold them; no external tool).
    Parquet,
    /// MP4 per camera through the system's ffmpeg: colour AV1 (libsvtav1, yuv420p), depth HEVC gray12le
    /// log-quantised as LeRobot 0.6 stores depth maps.
    Video,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Stats {
    All,
    Sample,
}

#[derive(Subcommand)]
pub enum ExportCommand {
    /// Write a dataset version as a LeRobot v3.0 dataset that `LeRobotDataset(repo_id, root=OUT)` and
    /// `lerobot-train --dataset.root=OUT` load.
    ///
    /// Episodes are renumbered 0..N-1 in split order (train, validation, test), so info.json's splits are
    /// episode ranges; `index` is the global frame number. Columns: observation.state and action (the 16
    /// named values, mm / quaternion xyzw / 0-1 / rad), observation.images.color, observation.images.depth
    /// (16-bit mm PNG, or quantised video), timestamp_ns (the camera clock), timestamp = frame_index / fps,
    /// frame_index, episode_index, index, task_index. meta/episodes carries each episode's patient, scene,
    /// split and source ids as surgforge/* columns. Each shard is checked against dataset.json's sha256
    /// as it is read; the export is written beside OUT and renamed in (an earlier export at OUT is
    /// replaced).
    Lerobot {
        /// A dataset version directory (<out>/dataset/<version>/) or a release.
        #[arg(long, value_name = "DIR")]
        dataset: PathBuf,
        /// The folder to write (an earlier export there is replaced; any other non-empty folder is refused).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "parquet")]
        images: Images,
        /// Leave the depth maps out (LeRobot 0.4's policies take 3-channel cameras only).
        #[arg(long)]
        no_depth: bool,
        /// Image statistics over the frames LeRobot's writer samples (`sample`: len^0.75 per episode,
        /// at least 100, frames ≥ 300 px strided to ~150) or over every pixel of every frame (`all`).
        /// Exact over the pixels they cover either way; numeric features always use every frame.
        #[arg(long, value_enum, default_value = "sample")]
        image_stats: Stats,
        /// Frames per second (default: the camera clock's, rounded).
        #[arg(long)]
        fps: Option<u32>,
        /// The task text of every episode.
        #[arg(long)]
        task: Option<String>,
        #[arg(long)]
        robot_type: Option<String>,
        /// Size cap of a data parquet file, MB (LeRobot's default 100).
        #[arg(long, value_name = "MB")]
        data_file_mb: Option<u64>,
        /// Size cap of a video file, MB (LeRobot's default 200).
        #[arg(long, value_name = "MB")]
        video_file_mb: Option<u64>,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn command(cmd: ExportCommand) -> anyhow::Result<ExitCode> {
    let ExportCommand::Lerobot {
        dataset,
        out,
        images,
        no_depth,
        image_stats,
        fps,
        task,
        robot_type,
        data_file_mb,
        video_file_mb,
        json,
    } = cmd;
    let mut p = LeRobotParams {
        images: match images {
            Images::Parquet => ImageStorage::Parquet,
            Images::Video => ImageStorage::Video,
        },
        depth: !no_depth,
        image_stats: match image_stats {
            Stats::All => surgforge_export::ImageStats::All,
            Stats::Sample => surgforge_export::ImageStats::Sample,
        },
        fps,
        ..LeRobotParams::default()
    };
    if let Some(t) = task {
        p.task = t;
    }
    if let Some(r) = robot_type {
        p.robot_type = r;
    }
    if let Some(mb) = data_file_mb {
        p.data_files_size_in_mb = mb;
    }
    if let Some(mb) = video_file_mb {
        p.video_files_size_in_mb = mb;
    }
    if let Err(e) = p.validate() {
        eprintln!("error: {e}");
        return Ok(ExitCode::from(2));
    }
    let started = Instant::now();
    let bar = (!json && std::io::IsTerminal::is_terminal(&std::io::stderr())).then(|| {
        let b = indicatif::ProgressBar::new(0);
        if let Ok(s) = indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {elapsed_precise}") {
            b.set_style(s);
        }
        b
    });
    let progress = |done: u64, total: u64| {
        if let Some(b) = &bar {
            b.set_length(total);
            b.set_position(done);
        }
    };
    match surgforge_export::export_lerobot(&dataset, &out, &p, &progress) {
        Ok(s) => {
            if let Some(b) = &bar {
                b.finish_and_clear();
            }
            let secs = started.elapsed().as_secs_f64();
            if json {
                let mut v = serde_json::to_value(&s)?;
                v["seconds"] = serde_json::json!(secs);
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "{}: LeRobot v3.0, {} episodes, {} frames at {} fps, {} files, {:.1} MB in {:.2} s ({:.0} frames/s); splits {}",
                    s.out.display(),
                    s.episodes,
                    s.frames,
                    s.fps,
                    s.files.len(),
                    s.bytes as f64 / 1e6,
                    secs,
                    s.frames as f64 / secs,
                    s.splits.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            if let Some(b) = &bar {
                b.finish_and_clear();
            }
            eprintln!("error: {e}");
            Ok(ExitCode::from(1))
        }
    }
}
