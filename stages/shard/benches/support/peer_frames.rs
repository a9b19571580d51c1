//! Shared by `benches/shard.rs` and `examples/shard_throughput.rs`: the peers' benchmark frames
//! (../shared/bench/peers/bench_07_parquet_mcap.py's cache under `$PEERS_DIR/data/frames`) as
//! [`EpisodeInput`]s, and CPU-time readers.

// Each includer uses a different part.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::Arc;

use surgforge_shard::{DatasetInfo, DatasetInputs, EpisodeInput, FrameImages, Provenance};

fn npy_f32(bytes: &[u8]) -> Vec<f32> {
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    bytes[10 + hlen..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// The peers' frames as `patients` patients of 10 episodes each, or `None`.
pub fn peer_frames(n: usize, patients: usize) -> Option<Vec<EpisodeInput>> {
    let dir = PathBuf::from(std::env::var("PEERS_DIR").unwrap_or_else(|_| "/tmp/peers".into())).join("data/frames");
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join(format!("meta_{n}.json"))).ok()?).ok()?;
    let rgb = std::fs::read(dir.join(format!("rgb_{n}.bin"))).ok()?;
    let dep = std::fs::read(dir.join(format!("depth_{n}.bin"))).ok()?;
    let states = npy_f32(&std::fs::read(dir.join(format!("state_{n}.npy"))).ok()?);
    let split = |all: &[u8], lens: &serde_json::Value| -> Vec<Vec<u8>> {
        let mut off = 0;
        lens.as_array()
            .unwrap_or(&vec![])
            .iter()
            .map(|l| {
                let l = l.as_u64().unwrap_or(0) as usize;
                off += l;
                all[off - l..off].to_vec()
            })
            .collect()
    };
    let (rgb, dep) = (split(&rgb, &meta["rgb_len"]), split(&dep, &meta["depth_len"]));
    let per_ep = n / (patients * 10);
    let mut out = vec![];
    for p in 0..patients {
        for e in 0..10 {
            let r = (p * 10 + e) * per_ep..(p * 10 + e + 1) * per_ep;
            let st: Vec<surgforge_contract::ToolState> =
                r.clone().map(|i| surgforge_contract::ToolState(std::array::from_fn(|k| states[i * 16 + k]))).collect();
            out.push(EpisodeInput {
                patient_id: format!("case_{p:05}"),
                scene_id: format!("case_{p:05}"),
                episode_id: format!("demo_{e:03}"),
                timestamps_ns: r.clone().map(|i| i as i64 * 33_333_333).collect(),
                actions: surgforge_demos::episode::actions_from_states(&st),
                states: st,
                camera_info: None,
                images: FrameImages::Memory {
                    color_png: Arc::new(rgb[r.clone()].to_vec()),
                    depth_png: Some(Arc::new(dep[r].to_vec())),
                },
                scene: None,
                camera_poses: None,
            });
        }
    }
    Some(out)
}

/// The peers' frames decoded back to pixels, as demos episodes (patient id, episode): the input of
/// "from raw pixels" runs, where PNG encoding is part of the work (as Pillow's is the peer's).
pub fn decoded_episodes(eps: &[EpisodeInput]) -> Vec<(String, surgforge_demos::Episode)> {
    eps.iter()
        .map(|e| {
            let FrameImages::Memory { color_png, depth_png: Some(depth_png) } = &e.images else {
                unreachable!("peer frames are in memory with depth")
            };
            let frames = (0..e.frames())
                .map(|i| surgforge_demos::Frame {
                    timestamp_ns: e.timestamps_ns[i],
                    color: surgforge_demos::pixels::decode_rgb_file(&color_png[i]).expect("peer PNG"),
                    depth: Some(surgforge_demos::pixels::decode_depth_file(&depth_png[i], 1.0).expect("peer PNG")),
                })
                .collect();
            let ep = surgforge_demos::Episode {
                id: e.episode_id.clone(),
                frames,
                states: e.states.clone(),
                actions: e.actions.clone(),
                camera_info: None,
                report: Default::default(),
                camera_poses: None,
                buttons: Vec::new(),
                frame_clock: None,
            };
            (e.patient_id.clone(), ep)
        })
        .collect()
}

pub fn inputs(episodes: Vec<EpisodeInput>) -> DatasetInputs {
    DatasetInputs {
        info: DatasetInfo {
            name: "bench".into(),
            version: "0.0.0".into(),
            description: String::new(),
            license: String::new(),
            creators: vec![],
            url: None,
        },
        provenance: Provenance::default(),
        patients: surgforge_shard::PatientEpisodes::group(episodes),
        extra_files: vec![],
        left_out: Vec::new(),
    }
}

pub fn walk_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| if e.path().is_dir() { walk_size(&e.path()) } else { e.metadata().map_or(0, |m| m.len()) })
                .sum()
        })
        .unwrap_or(0)
}

/// This process's user + system CPU seconds (from /proc/self/stat; 0 where there is none).
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // fields 14 and 15 (utime, stime) are the 12th and 13th after the ')'; clock ticks of 1/100 s
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

/// Busy seconds of the whole machine (all but idle and iowait, /proc/stat's first line).
pub fn machine_busy_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let v: Vec<f64> =
        stat.lines().next().unwrap_or("").split_whitespace().skip(1).take(8).filter_map(|x| x.parse().ok()).collect();
    if v.len() < 8 {
        return 0.0;
    }
    (v.iter().sum::<f64>() - v[3] - v[4]) / 100.0
}

/// The peer's rule (bench/peers/common.py `wait_quiet`), so both sides run under the same
/// conditions: before a timed run, wait until other processes use less than
/// `$BENCH_QUIET_CORES` (0.3) cores over 0.5 s, for at most `$BENCH_QUIET_WAIT_S` (20) s.
/// Returns the cores other processes were using when it stopped waiting.
pub fn wait_quiet() -> f64 {
    let env = |k: &str, d: f64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let (quiet, max_wait) = (env("BENCH_QUIET_CORES", 0.3), env("BENCH_QUIET_WAIT_S", 20.0));
    let start = std::time::Instant::now();
    loop {
        let (b0, c0, t0) = (machine_busy_seconds(), cpu_seconds(), std::time::Instant::now());
        std::thread::sleep(std::time::Duration::from_millis(500));
        let foreign = ((machine_busy_seconds() - b0) - (cpu_seconds() - c0)).max(0.0) / t0.elapsed().as_secs_f64();
        if max_wait <= 0.0 || foreign <= quiet || start.elapsed().as_secs_f64() > max_wait {
            return foreign;
        }
    }
}
