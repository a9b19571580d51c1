//! Frames per second into a dataset version: parquet shards alone, and parquet + one MCAP per
//! episode, from PNG bytes already encoded (what the demos stage leaves on disk).
//!
//! Frames: the peers' benchmark frames (../shared/bench/peers/bench_07_parquet_mcap.py: 224×224 RGB
//! PNG + 16-bit depth PNG + 16 floats, Pillow level 6) when `$PEERS_DIR/data/frames/*_<N>.bin`
//! exist (N = $SHARD_BENCH_FRAMES, default 2000), otherwise our synthetic 224×224 frames.
//! Row groups of 100 rows, as the peer's writer. Compare with that script's
//! `parquet_zstd_default` / `parquet_zstd_tuned` and `mcap_protobuf` medians.

#[path = "support/peer_frames.rs"]
mod peer_frames;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use peer_frames::{cpu_seconds, decoded_episodes, inputs, peer_frames, walk_size};
use surgforge_shard::synthetic::synthetic_inputs;
use surgforge_shard::{EpisodeInput, ShardParams, write_dataset};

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
        let raw = decoded_episodes(&eps);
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
