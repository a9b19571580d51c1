//! Frames per second of the CPU rasteriser: 224 × 224 RGB-D of a ~50k-triangle scene (an
//! ellipsoidal "kidney", a spherical "tumour", a tessellated backdrop and the two tools), from a
//! camera 150 mm away. Run with `RAYON_NUM_THREADS=2` for the 2-core target.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use surgforge_sim::fixture::{benchmark_scene, benchmark_view};
use surgforge_sim::raster::{DrawItem, Lighting, Rasteriser, RgbdFrame, View};

fn bench(c: &mut Criterion) {
    let parts = benchmark_scene();
    let items: Vec<DrawItem<'_>> =
        parts.iter().map(|(mesh, pose, shading)| DrawItem::new(mesh, *pose, *shading)).collect();
    let triangles: usize = parts.iter().map(|p| p.0.triangle_count()).sum();
    let view = benchmark_view();
    let mut r = Rasteriser::new();
    let mut frame = RgbdFrame::default();
    let mut group = c.benchmark_group(format!(
        "render_224x224_{}k_triangles_{}_threads",
        triangles / 1000,
        rayon::current_num_threads()
    ));
    group.sample_size(30).measurement_time(Duration::from_secs(8)).throughput(Throughput::Elements(1));
    group.bench_function("rgbd_frame", |b| b.iter(|| r.render(&view, &items, &Lighting::default(), &mut frame)));
    let big = View { width: 640, height: 480, fx: 415.7, fy: 415.7, cx: 320.0, cy: 240.0, ..view };
    group.bench_function("rgbd_frame_640x480", |b| b.iter(|| r.render(&big, &items, &Lighting::default(), &mut frame)));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
