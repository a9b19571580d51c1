//! Same-session timing of marching cubes and windowed-sinc smoothing against the peers (see
//! `benches/steps_same_session.py`), on the peers' 512×512×256 kidney label volume.
//!
//!     mesh_steps RUNS     # prints {"mc_ms": [...], "mc_cpu_ms": [...], "sinc_ms": [...], ...} as JSON
//!
//! `mc`: crop the kidney (label 1) from the label map and extract its surface, as the mesh stage does;
//! `sinc`: 20 iterations, pass band 0.1, normalised coordinates (3D Slicer's settings) on that surface.
//! Run in release (`cargo build --release -p surgforge-mesh --example mesh_steps`).

use std::time::Instant;

#[path = "support/cpu_time.rs"]
mod cpu_time;
use cpu_time::process_cpu_ns;

use surgforge_mesh::cleanup::topology;
use surgforge_mesh::{crop_label, marching_cubes, phantom, smooth};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: usize = std::env::args().nth(1).map_or(Ok(5), |s| s.parse())?;
    let labels = phantom::kidney_phantom();
    let (mut mc_ms, mut mc_cpu, mut sinc_ms, mut sinc_cpu) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut last = None;
    for _ in 0..runs {
        let (t, c) = (Instant::now(), process_cpu_ns());
        let mask = crop_label(&labels, 1).ok_or("no kidney in the phantom")?;
        let raw = marching_cubes::marching_cubes(&mask, 0.0);
        mc_ms.push(t.elapsed().as_secs_f64() * 1e3);
        mc_cpu.push((process_cpu_ns() - c) as f64 / 1e6);
        let mut smoothed = raw.clone();
        let (t, c) = (Instant::now(), process_cpu_ns());
        smooth::windowed_sinc(&mut smoothed, 20, 0.1, true);
        sinc_ms.push(t.elapsed().as_secs_f64() * 1e3);
        sinc_cpu.push((process_cpu_ns() - c) as f64 / 1e6);
        last = Some((raw, smoothed));
    }
    let (raw, smoothed) = last.ok_or("RUNS must be at least 1")?;
    let (tr, ts) = (topology(&raw), topology(&smoothed));
    println!(
        "{{\"mc_ms\": {mc_ms:?}, \"mc_cpu_ms\": {mc_cpu:?}, \"sinc_ms\": {sinc_ms:?}, \"sinc_cpu_ms\": {sinc_cpu:?}, \
         \"triangles\": {}, \"mc_closed_manifold\": {}, \"sinc_closed_manifold\": {}}}",
        raw.triangles.len(),
        tr.is_closed_manifold(),
        ts.is_closed_manifold()
    );
    Ok(())
}
