//! Frames per second of the CPU rasteriser: 224 × 224 RGB-D of a ~50k-triangle scene (an
//! ellipsoidal "kidney", a spherical "tumour", a tessellated backdrop and the two tools), from a
//! camera 150 mm away. Run with `RAYON_NUM_THREADS=2` for the 2-core target.

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use surgforge_expert::pose::{Rigid, rotation_vector};
use surgforge_expert::raster::{DrawItem, Lighting, Rasteriser, RenderMesh, RgbdFrame, Shading, View};
use surgforge_expert::shapes::{frustum, icosphere, square_facing_minus_z};

fn scene() -> Vec<(RenderMesh, Rigid, Shading)> {
    let mut kidney = icosphere(1.0, 5);
    for v in &mut kidney.vertices {
        *v = [v[0] * 55.0, v[1] * 30.0, v[2] * 25.0];
    }
    let id = Rigid::IDENTITY.rotation;
    let tissue = |albedo| Shading { albedo, specular: 0.12, shininess: 12.0 };
    let steel = Shading { albedo: [0.72, 0.73, 0.76], specular: 0.35, shininess: 24.0 };
    let tool = |x: f64| Rigid::new(rotation_vector([0.0, x.signum() * 0.7, 0.0]), [x, 0.0, 115.0]);
    vec![
        (RenderMesh::smooth(&kidney), Rigid::new(id, [0.0, 0.0, 160.0]), tissue([0.62, 0.22, 0.2])),
        (RenderMesh::smooth(&icosphere(14.0, 5)), Rigid::new(id, [5.0, -4.0, 128.0]), tissue([0.9, 0.8, 0.45])),
        (
            RenderMesh::smooth(&square_facing_minus_z(400.0, 64)),
            Rigid::new(id, [0.0, 0.0, 200.0]),
            tissue([0.5, 0.3, 0.3]),
        ),
        (RenderMesh::smooth(&frustum(2.5, 2.5, -80.0, -6.0, 16)), tool(-25.0), steel),
        (RenderMesh::smooth(&frustum(2.5, 0.25, -6.0, 0.0, 16)), tool(-25.0), steel),
        (RenderMesh::smooth(&frustum(2.5, 2.5, -80.0, -6.0, 16)), tool(25.0), steel),
    ]
}

fn bench(c: &mut Criterion) {
    let parts = scene();
    let items: Vec<DrawItem<'_>> = parts
        .iter()
        .map(|(mesh, pose, shading)| DrawItem { mesh, pose: *pose, shading: *shading, double_sided: false })
        .collect();
    let triangles: usize = parts.iter().map(|p| p.0.triangle_count()).sum();
    let view = View {
        width: 224,
        height: 224,
        fx: 194.0,
        fy: 194.0,
        cx: 112.0,
        cy: 112.0,
        scene_to_camera: Rigid::IDENTITY,
        z_near: 5.0,
        z_far: 2000.0,
    };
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
