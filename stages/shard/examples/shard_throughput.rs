//! Frames per second into a dataset version on the peers' 2000 benchmark frames, with wall and CPU
//! time per run (medians), for side-by-side runs with
//! `../shared/bench/peers/bench_07_parquet_mcap.py --n 2000 --runs 5`.
//!
//! ```text
//! throughput [--frames 2000] [--runs 5] [--patients 1] [--only parquet|parquet+mcap] [--out DIR]
//!            [--mcap-zstd-level 1] [--threads N] [--remove-first] [--from-pixels]
//! ```
//! `--from-pixels` times PNG encoding of decoded frames plus the parquet shard instead (the work of
//! the peer's Pillow encode + pyarrow write).
//! `--remove-first` deletes the previous run's output at the start of each timed run (timed), as
//! the peer's writers truncate their previous file: on this VM, memory freed more than ~2 s ago
//! has been handed back to the host (virtio-balloon free page reporting) and costs a host fault
//! per page when touched again, so page-cache pages freed just before the write are much cheaper
//! than pages freed a run ago. Without it, `write_dataset` writes beside the previous output and
//! deletes that afterwards, as it does in the pipeline.
//! Prints one line per configuration and a JSON summary on stdout. Needs the peer's frame cache
//! (`$PEERS_DIR/data/frames`, default /tmp/peers). Before each timed run it waits for the machine
//! to be quiet by the peer's rule (`BENCH_QUIET_CORES`, `BENCH_QUIET_WAIT_S`), and it reports the
//! cores other processes used during each run.

#[path = "../benches/support/peer_frames.rs"]
mod peer_frames;

use std::time::Instant;

use peer_frames::{cpu_seconds, decoded_episodes, inputs, machine_busy_seconds, peer_frames, wait_quiet, walk_size};
use surgforge_shard::{EpisodeInput, ShardParams, write_dataset};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = arg(&args, "--frames").and_then(|v| v.parse().ok()).unwrap_or(2000);
    let runs: usize = arg(&args, "--runs").and_then(|v| v.parse().ok()).unwrap_or(5).max(1);
    let patients: usize = arg(&args, "--patients").and_then(|v| v.parse().ok()).unwrap_or(1);
    let only = arg(&args, "--only");
    let remove_first = args.iter().any(|a| a == "--remove-first");
    let defaults = ShardParams::default();
    let mcap_zstd_level: u32 =
        arg(&args, "--mcap-zstd-level").and_then(|v| v.parse().ok()).unwrap_or(defaults.mcap_zstd_level);
    if let Some(t) = arg(&args, "--threads").and_then(|v| v.parse::<usize>().ok()) {
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().expect("rayon pool");
    }
    let tmp = tempfile::tempdir().expect("temp dir");
    let out_root = arg(&args, "--out").map(std::path::PathBuf::from).unwrap_or_else(|| tmp.path().to_path_buf());
    let Some(eps) = peer_frames(n, patients) else {
        eprintln!("throughput: peer frames for n = {n} not found under $PEERS_DIR/data/frames");
        std::process::exit(1);
    };
    // "from-pixels": the same frames decoded once (untimed); each timed run PNG-encodes them (rayon,
    // the demos stage's encoder) and writes the parquet shard, the work of a Pillow + pyarrow writer.
    let raw = args.iter().any(|a| a == "--from-pixels").then(|| decoded_episodes(&eps));
    let data = inputs(eps);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut results = serde_json::Map::new();
    for (label, mcap) in [("parquet", false), ("parquet+mcap", true), ("from-pixels", false)] {
        if only.as_deref().is_some_and(|o| o != label) || (label == "from-pixels") != raw.is_some() {
            continue;
        }
        let encode_and_write = |out: &std::path::Path, params: &ShardParams| {
            if let Some(raw) = &raw {
                let episodes: Vec<EpisodeInput> =
                    raw.iter().map(|(p, ep)| EpisodeInput::from_episode(p, p, ep).expect("encode")).collect();
                write_dataset(&inputs(episodes), params, None, out).expect("write_dataset")
            } else {
                write_dataset(&data, params, None, out).expect("write_dataset")
            }
        };
        let params = ShardParams { row_group_rows: 100, write_mcap: mcap, mcap_zstd_level, ..defaults.clone() };
        let out = out_root.join(format!("{label}-{patients}"));
        encode_and_write(&out, &params);
        let (mut walls, mut cpus, mut foreign) = (vec![], vec![], vec![]);
        for _ in 0..runs {
            wait_quiet();
            let (b0, c0, t0) = (machine_busy_seconds(), cpu_seconds(), Instant::now());
            if remove_first {
                std::fs::remove_dir_all(&out).expect("remove the previous output");
            }
            encode_and_write(&out, &params);
            let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
            walls.push(wall);
            cpus.push(cpu);
            foreign.push(((machine_busy_seconds() - b0 - cpu) / wall).max(0.0));
        }
        let (wall, cpu) = (median(walls.clone()), median(cpus));
        eprintln!(
            "{label}/{patients}-patients: wall median {:.3} s (min {:.3}), cpu median {:.3} s, {:.0} frames/s, {:.1} MB, other processes {:.2} cores (median)",
            wall,
            walls.iter().copied().fold(f64::INFINITY, f64::min),
            cpu,
            n as f64 / wall,
            walk_size(&out) as f64 / 1e6,
            median(foreign.clone())
        );
        results.insert(
            label.into(),
            serde_json::json!({"wall_median_s": wall, "cpu_median_s": cpu, "walls_s": walls,
                               "frames_per_s": n as f64 / wall, "foreign_cores": foreign}),
        );
    }
    results.insert("remove_first".into(), remove_first.into());
    results.insert("loadavg_before".into(), load.trim().into());
    results.insert("loadavg_after".into(), std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().into());
    println!("{}", serde_json::Value::Object(results));
}
