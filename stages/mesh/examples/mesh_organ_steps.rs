//! The mesh stage's steps on the peers' 512×512×256 kidney (label 1), as `mesh_organ` runs them with
//! the default parameters, timed by the stage itself (its record's `seconds`): medians over RUNS.
//!
//!     mesh_organ_steps [RUNS]     # JSON: median seconds per step, and QA ÷ meshing
//!
//! "Meshing" is marching cubes + cleanup + smoothing + decimation + normals, what the QA measures.
//! Run in release (`cargo build --release -p surgforge-mesh --example mesh_organ_steps`).

use surgforge_mesh::{MeshParams, mesh_organ, phantom};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let runs: usize = std::env::args().nth(1).map_or(Ok(5), |s| s.parse())?;
    let labels = phantom::kidney_phantom();
    let params = MeshParams::default();
    let mut steps: Vec<(&str, Vec<f64>)> =
        ["mask", "marching_cubes", "cleanup", "smoothing", "decimation", "normals", "quality", "meshing"]
            .iter()
            .map(|s| (*s, Vec::new()))
            .collect();
    for _ in 0..runs {
        let organ = mesh_organ(&labels, 1, &params)?;
        let s = &organ.report.seconds;
        let meshing = s.marching_cubes + s.cleanup + s.smoothing + s.decimation + s.normals;
        for (name, v) in &mut steps {
            v.push(match *name {
                "mask" => s.mask,
                "marching_cubes" => s.marching_cubes,
                "cleanup" => s.cleanup,
                "smoothing" => s.smoothing,
                "decimation" => s.decimation,
                "normals" => s.normals,
                "quality" => s.quality,
                _ => meshing,
            });
        }
    }
    let mut out = serde_json::Map::new();
    for (name, v) in &steps {
        out.insert(format!("{name}_s"), serde_json::json!(median(v.clone())));
    }
    let q = median(steps[6].1.clone()) / median(steps[7].1.clone());
    out.insert("quality_over_meshing".into(), serde_json::json!(q));
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
