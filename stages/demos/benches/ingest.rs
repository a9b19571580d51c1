//! Frames per second ingesting a 30 Hz 640×480 RGB-D ROS 2 bag (tools at 125 Hz):
//! `read+sync` (decode the bag, validate, interpolate: `ingest_path`), `write_png` (PNG RGB +
//! PNG16 depth of decoded frames over rayon's threads: `write_episode_dir`, the peer that
//! end-to-end ingestion should approach), `end_to_end` (zstd bag → episode directory with
//! `ingest_to_dir`, PNG encoding overlapping the reading) and `end_to_end_two_pass`
//! (`ingest_path` then `write_episode_dir`); the last two also on frames with sensor-like noise
//! (`textured`). Throughput is reported in frames.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use surgforge_demos::bag::ChunkCompression;
use surgforge_demos::synthetic::{SyntheticSpec, write_synthetic_bag};
use surgforge_demos::{DemoParams, ingest_path, ingest_to_dir, write_episode_dir};

const FRAMES: usize = 60;

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut group = c.benchmark_group("ingest_640x480_rgbd");
    group.sample_size(10).measurement_time(Duration::from_secs(20)).throughput(Throughput::Elements(FRAMES as u64));
    for compression in [ChunkCompression::None, ChunkCompression::Zstd, ChunkCompression::Lz4] {
        let bag = dir.path().join(format!("bench-{compression:?}.mcap"));
        let spec = SyntheticSpec { frames: FRAMES, compression, ..Default::default() };
        write_synthetic_bag(&bag, &spec).expect("write bag");
        let params = DemoParams::default();
        group.bench_function(format!("read+sync/{compression:?}"), |b| {
            b.iter(|| ingest_path(&bag, &params).expect("ingest"))
        });
        if compression == ChunkCompression::Zstd {
            let eps = ingest_path(&bag, &params).expect("ingest");
            let out = dir.path().join("out");
            std::fs::create_dir_all(&out).expect("out");
            group.bench_function("write_png", |b| b.iter(|| write_episode_dir(&eps[0], &out).expect("write")));
            group.bench_function("end_to_end/Zstd", |b| b.iter(|| ingest_to_dir(&bag, &params, &out).expect("ingest")));
            group.bench_function("end_to_end_two_pass/Zstd", |b| {
                b.iter(|| {
                    let eps = ingest_path(&bag, &params).expect("ingest");
                    write_episode_dir(&eps[0], &out).expect("write")
                })
            });
        }
    }
    // Frames with sensor-like noise: PNG encoding costs what it costs on camera frames.
    let bag = dir.path().join("bench-textured.mcap");
    let spec =
        SyntheticSpec { frames: FRAMES, compression: ChunkCompression::Zstd, texture: true, ..Default::default() };
    write_synthetic_bag(&bag, &spec).expect("write bag");
    let params = DemoParams::default();
    let eps = ingest_path(&bag, &params).expect("ingest");
    let out = dir.path().join("out-textured");
    std::fs::create_dir_all(&out).expect("out");
    group.bench_function("write_png/textured", |b| b.iter(|| write_episode_dir(&eps[0], &out).expect("write")));
    group
        .bench_function("end_to_end/Zstd/textured", |b| b.iter(|| ingest_to_dir(&bag, &params, &out).expect("ingest")));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
