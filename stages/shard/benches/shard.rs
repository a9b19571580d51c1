//! Frames per second into a dataset version: parquet shards alone, and parquet + one MCAP per
//! episode, from PNG bytes already encoded (what the demos stage leaves on disk).
//!
//! Frames: the peers' benchmark frames (../shared/bench/peers/bench_07_parquet_mcap.py: 224×224 RGB
//! PNG + 16-bit depth PNG + 16 floats, Pillow level 6) when `$PEERS_DIR/data/frames/*_<N>.bin`
//! exist (N = $SHARD_BENCH_FRAMES, default 2000), otherwise our synthetic 224×224 frames.
//! Row groups of 100 rows, as the peer's writer. Compare with that script's
//! `parquet_zstd_default` / `parquet_zstd_tuned` and `mcap_protobuf` medians.

use std::path::PathBuf;
use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use surgforge_shard::synthetic::synthetic_inputs;
use surgforge_shard::{DatasetInfo, DatasetInputs, EpisodeInput, FrameImages, Provenance, ShardParams, write_dataset};

fn npy_f32(bytes: &[u8]) -> Vec<f32> {
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    bytes[10 + hlen..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// The peers' frames as `patients` patients of 10 episodes each, or `None`.
fn peer_frames(n: usize, patients: usize) -> Option<Vec<EpisodeInput>> {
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
            let st: Vec<[f32; 16]> = r.clone().map(|i| std::array::from_fn(|k| states[i * 16 + k])).collect();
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
            });
        }
    }
    Some(out)
}

fn inputs(episodes: Vec<EpisodeInput>) -> DatasetInputs {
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
        episodes,
        extra_files: vec![],
    }
}

fn walk_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| if e.path().is_dir() { walk_size(&e.path()) } else { e.metadata().map_or(0, |m| m.len()) })
                .sum()
        })
        .unwrap_or(0)
}

/// This process's user + system CPU seconds (from /proc/self/stat; 0 where there is none).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // fields 14 and 15 (utime, stime) are the 12th and 13th after the ')'; clock ticks of 1/100 s
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn bench(c: &mut Criterion) {
    let n: usize = std::env::var("SHARD_BENCH_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000);
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut g = c.benchmark_group("shard");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n as u64));
    let configs: [(usize, &str, bool, bool); 4] = [
        (1, "parquet", false, false),
        (1, "parquet-zstd-images", false, true),
        (1, "parquet+mcap", true, false),
        (4, "parquet+mcap", true, false),
    ];
    for (patients, label, mcap, compress_images) in configs {
        let eps = peer_frames(n, patients).unwrap_or_else(|| {
            eprintln!("peer frames not found; using synthetic 224×224 frames");
            synthetic_inputs(patients, 10, n / (patients * 10), 224)
        });
        let data = inputs(eps);
        {
            let params = ShardParams { row_group_rows: 100, write_mcap: mcap, compress_images, ..Default::default() };
            let out = tmp.path().join(format!("{label}-{patients}"));
            // CPU time per run (the machine is shared, wall time is noisy): 3 runs outside criterion.
            let (c0, t0) = (cpu_seconds(), std::time::Instant::now());
            for _ in 0..3 {
                write_dataset(&data, &params, None, &out).expect("write_dataset");
            }
            let bytes: u64 = walk_size(&out);
            eprintln!(
                "shard/{label}/{patients}-patients: cpu {:.0} ms/run, wall {:.0} ms/run, {n} frames, {:.1} MB written",
                (cpu_seconds() - c0) / 3.0 * 1e3,
                t0.elapsed().as_secs_f64() / 3.0 * 1e3,
                bytes as f64 / 1e6
            );
            g.bench_function(format!("{label}/{patients}-patients/{n}-frames"), |b| {
                b.iter(|| write_dataset(&data, &params, None, &out).expect("write_dataset"))
            });
        }
    }
    // From raw pixels: PNG encoding (image crate, fast) + shards + MCAPs, 4 patients; compare with
    // the peer's Pillow encode time per frame plus its writer.
    if let Some(eps) = peer_frames(n, 4) {
        let raw: Vec<(String, surgforge_demos::Episode)> = eps
            .iter()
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
                };
                (e.patient_id.clone(), ep)
            })
            .collect();
        let params = ShardParams { row_group_rows: 100, ..Default::default() };
        let out = tmp.path().join("from-pixels");
        let run = || {
            let episodes = raw.iter().map(|(p, ep)| EpisodeInput::from_episode(p, p, ep).expect("encode")).collect();
            write_dataset(&inputs(episodes), &params, None, &out).expect("write_dataset")
        };
        let (c0, t0) = (cpu_seconds(), std::time::Instant::now());
        run();
        run();
        eprintln!(
            "shard/from-pixels+mcap/4-patients: cpu {:.0} ms/run, wall {:.0} ms/run, {n} frames",
            (cpu_seconds() - c0) / 2.0 * 1e3,
            t0.elapsed().as_secs_f64() / 2.0 * 1e3
        );
        g.bench_function(format!("from-pixels+mcap/4-patients/{n}-frames"), |b| b.iter(run));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
