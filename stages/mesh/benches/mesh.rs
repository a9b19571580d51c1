//! Criterion benchmarks on the peers' 512 × 512 × 256 kidney + tumour label volume
//! (bench/peers/common.py, rebuilt by `surgforge_mesh::phantom`): marching cubes from the label
//! map, windowed sinc (20 iterations, pass band 0.1), decimation to 10 %. Before timing, prints one
//! line per step with the figures the peers report (triangles, watertight, distances).

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use surgforge_mesh::cleanup::topology;
use surgforge_mesh::quality::surface_distances;
use surgforge_mesh::{crop_label, decimate, marching_cubes, phantom, smooth};

fn bench(c: &mut Criterion) {
    let labels = phantom::kidney_phantom();
    let count = |l: u8| labels.data.iter().filter(|&&v| v == l).count();
    eprintln!("phantom: kidney {} voxels, tumour {} voxels", count(1), count(2));
    let mc = |label: u8| {
        let mask = crop_label(&labels, label).expect("the label is present");
        marching_cubes::marching_cubes(&mask, 0.0)
    };
    let raw = mc(1);
    let t = topology(&raw);
    eprintln!(
        "mc kidney: {} verts / {} tris, closed manifold {}, volume {:.3} mL (mask {:.3} mL)",
        raw.vertices.len(),
        raw.triangles.len(),
        t.is_closed_manifold(),
        raw.signed_volume_mm3() / 1000.0,
        count(1) as f64 * labels.voxel_volume_mm3() / 1000.0
    );
    let mut sinc = raw.clone();
    let dv = smooth::windowed_sinc(&mut sinc, 20, 0.1, true);
    eprintln!("windowed sinc 20/0.1: volume change {:+.4} %", 100.0 * dv);
    for (name, input) in [("raw", &raw), ("sinc", &sinc)] {
        let mut d = input.clone();
        let r = decimate::decimate(&mut d, 0.1, None);
        let (mean, max) = surface_distances(&d, input);
        let td = topology(&d);
        eprintln!(
            "decimate {name} to 10 %: {} tris, closed manifold {}, genus {}, mean distance {:.4} mm, \
             Hausdorff {:.3} mm (to its input), max quadric error {:.3} mm",
            r.triangles_after,
            td.is_closed_manifold(),
            td.genus(),
            mean,
            max,
            r.max_error_mm
        );
    }

    let mut g = c.benchmark_group("kidney");
    g.sample_size(10).measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    g.bench_function("marching_cubes_label1_from_labelmap", |b| b.iter(|| black_box(mc(1))));
    g.bench_function("marching_cubes_label2_from_labelmap", |b| b.iter(|| black_box(mc(2))));
    let mask = crop_label(&labels, 1).expect("kidney");
    g.bench_function("marching_cubes_label1_cropped_mask", |b| {
        b.iter(|| black_box(marching_cubes::marching_cubes(&mask, 0.0)))
    });
    g.bench_function("windowed_sinc_20_pb0.1", |b| {
        b.iter_batched(
            || raw.clone(),
            |mut m| black_box(smooth::windowed_sinc(&mut m, 20, 0.1, true)),
            criterion::BatchSize::LargeInput,
        )
    });
    g.bench_function("taubin_10", |b| {
        b.iter_batched(
            || raw.clone(),
            |mut m| black_box(smooth::taubin(&mut m, 0.5, -0.53, 10)),
            criterion::BatchSize::LargeInput,
        )
    });
    g.bench_function("decimate_raw_to_10pct", |b| {
        b.iter_batched(
            || raw.clone(),
            |mut m| black_box(decimate::decimate(&mut m, 0.1, None)),
            criterion::BatchSize::LargeInput,
        )
    });
    g.bench_function("decimate_sinc_to_10pct", |b| {
        b.iter_batched(
            || sinc.clone(),
            |mut m| black_box(decimate::decimate(&mut m, 0.1, None)),
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
