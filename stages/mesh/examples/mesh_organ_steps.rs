//! The mesh stage's steps on the peers' 512×512×256 kidney (label 1), as `mesh_organ` runs them with
//! the default parameters, timed by the stage itself (its record's `seconds`): medians over RUNS.
//!
//!     mesh_organ_steps [RUNS]     # JSON: median seconds per step, and QA ÷ meshing
//!     mesh_organ_steps RUNS --labels seg.nii.gz --out kidney.ply
//!
//! With `--labels`, each run does what `pipeline mesh --labels F --label 1 --out O` does, in process:
//! reads the label map (`stage::read_label_map`), reorients it to RAS+, meshes label 1 and writes the
//! mesh; `read_s`, `write_s` and `end_to_end_s` are added (end to end: read + every step + write).
//!
//! "Meshing" is marching cubes + cleanup + smoothing + decimation + normals, what the QA measures.
//! Run in release (`cargo build --release -p surgforge-mesh --example mesh_organ_steps`).

use surgforge_mesh::{MeshParams, mesh_organ, phantom};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let runs: usize = args.first().map_or(Ok(5), |s| s.parse())?;
    let flag =
        |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map(std::path::PathBuf::from);
    let (file, out_path) = (flag("--labels"), flag("--out"));
    let read_labels = || -> Result<surgforge_ct::LabelMap, Box<dyn std::error::Error>> {
        match &file {
            Some(f) => {
                let map = surgforge_ct::stage::read_label_map(f)?;
                let r = surgforge_ct::orient::reorientation_to_ras(&map.affine);
                Ok(surgforge_ct::orient::reorient_owned(map, r))
            }
            None => Ok(phantom::kidney_phantom()),
        }
    };
    let (mut read_s, mut write_s, mut total_s) = (Vec::new(), Vec::new(), Vec::new());
    let params = MeshParams::default();
    let mut steps: Vec<(&str, Vec<f64>)> =
        ["mask", "marching_cubes", "cleanup", "smoothing", "decimation", "normals", "quality", "meshing"]
            .iter()
            .map(|s| (*s, Vec::new()))
            .collect();
    for _ in 0..runs {
        let start = std::time::Instant::now();
        let labels = read_labels()?;
        read_s.push(start.elapsed().as_secs_f64());
        let organ = mesh_organ(&labels, 1, &params)?;
        if let Some(o) = &out_path {
            let w = std::time::Instant::now();
            let format = surgforge_mesh::MeshFormat::from_path(o).ok_or("--out: .ply, .obj, .stl or .glb")?;
            surgforge_mesh::write_mesh(o, &organ.mesh, format)?;
            write_s.push(w.elapsed().as_secs_f64());
        }
        total_s.push(start.elapsed().as_secs_f64());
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
    if file.is_some() {
        out.insert("read_s".into(), serde_json::json!(median(read_s)));
        if !write_s.is_empty() {
            out.insert("write_s".into(), serde_json::json!(median(write_s)));
        }
        out.insert("end_to_end_s".into(), serde_json::json!(median(total_s)));
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
