//! Renders the benchmark scene N times and prints wall-clock and process CPU time per frame
//! (CPU time from /proc/self/stat, so that a busy machine does not hide the work per frame).
//!
//! `RAYON_NUM_THREADS=2 render_timing [N]`

use std::time::Instant;

use surgforge_sim::fixture::{benchmark_scene, benchmark_view, cpu_seconds};
use surgforge_sim::raster::{DrawItem, Lighting, Rasteriser, RgbdFrame};

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(500);
    let parts = benchmark_scene();
    let items: Vec<DrawItem<'_>> =
        parts.iter().map(|(mesh, pose, shading)| DrawItem::new(mesh, *pose, *shading)).collect();
    let triangles: usize = parts.iter().map(|p| p.0.triangle_count()).sum();
    let view = benchmark_view();
    let mut r = Rasteriser::new();
    let mut frame = RgbdFrame::default();
    r.render(&view, &items, &Lighting::default(), &mut frame);
    let (t0, c0) = (Instant::now(), cpu_seconds());
    for _ in 0..n {
        r.render(&view, &items, &Lighting::default(), &mut frame);
    }
    let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    println!(
        "{triangles} triangles, 224x224, {} threads: {:.2} ms wall/frame ({:.0} fps), {:.2} ms CPU/frame",
        rayon::current_num_threads(),
        1e3 * wall / n as f64,
        n as f64 / wall,
        1e3 * cpu / n as f64
    );
}
