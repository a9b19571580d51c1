//! Frames per second into a dataset version on the peers' 2000 benchmark frames, with wall and CPU
//! time per run (medians), for side-by-side runs with
//! `../shared/bench/peers/bench_07_parquet_mcap.py --n 2000 --runs 5`.
//!
//! ```text
//! throughput [--frames 2000] [--runs 5] [--patients 1] [--only parquet|parquet+mcap] [--out DIR]
//! ```
//! Prints one line per configuration and a JSON summary on stdout. Needs the peer's frame cache
//! (`$PEERS_DIR/data/frames`, default /tmp/peers).

#[path = "../benches/support/peer_frames.rs"]
mod peer_frames;

use std::time::Instant;

use peer_frames::{cpu_seconds, inputs, peer_frames, walk_size};
use surgforge_shard::{ShardParams, write_dataset};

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
    let tmp = tempfile::tempdir().expect("temp dir");
    let out_root = arg(&args, "--out").map(std::path::PathBuf::from).unwrap_or_else(|| tmp.path().to_path_buf());
    let Some(eps) = peer_frames(n, patients) else {
        eprintln!("throughput: peer frames for n = {n} not found under $PEERS_DIR/data/frames");
        std::process::exit(1);
    };
    let data = inputs(eps);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut results = serde_json::Map::new();
    for (label, mcap) in [("parquet", false), ("parquet+mcap", true)] {
        if only.as_deref().is_some_and(|o| o != label) {
            continue;
        }
        let params = ShardParams { row_group_rows: 100, write_mcap: mcap, ..Default::default() };
        let out = out_root.join(format!("{label}-{patients}"));
        write_dataset(&data, &params, None, &out).expect("write_dataset (warm-up)");
        let (mut walls, mut cpus) = (vec![], vec![]);
        for _ in 0..runs {
            let (c0, t0) = (cpu_seconds(), Instant::now());
            write_dataset(&data, &params, None, &out).expect("write_dataset");
            walls.push(t0.elapsed().as_secs_f64());
            cpus.push(cpu_seconds() - c0);
        }
        let (wall, cpu) = (median(walls.clone()), median(cpus));
        eprintln!(
            "{label}/{patients}-patients: wall median {:.3} s (min {:.3}), cpu median {:.3} s, {:.0} frames/s, {:.1} MB",
            wall,
            walls.iter().copied().fold(f64::INFINITY, f64::min),
            cpu,
            n as f64 / wall,
            walk_size(&out) as f64 / 1e6
        );
        results.insert(
            label.into(),
            serde_json::json!({"wall_median_s": wall, "cpu_median_s": cpu, "walls_s": walls, "frames_per_s": n as f64 / wall}),
        );
    }
    results.insert("loadavg_before".into(), load.trim().into());
    results.insert("loadavg_after".into(), std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().into());
    println!("{}", serde_json::Value::Object(results));
}
