//! Builds a scene and prints the stage's metrics as JSON.
//!
//!     scene_demo OUT_DIR [--seed N] [--variants N] [--units mm|m]
//!         a sample-sized phantom (128 × 96 × 40 at 2.8 × 2.8 × 5 mm, RAS-canonical, meshed like
//!         manifests/sample.toml); its truth goes to OUT_DIR/phantom_truth.json
//!     scene_demo OUT_DIR --labels LABELS.nii.gz --meshes MESH_DIR [--variants N] [--units mm|m]
//!         the ct stage's labels and the mesh stage's `<organ>.ply` files (KiTS label values)

use std::collections::BTreeMap;
use std::path::PathBuf;

use surgforge_scene::{SceneParams, Units, build_scene};

fn main() {
    if let Err(e) = run() {
        eprintln!("scene_demo: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: scene_demo OUT_DIR [options]")?);
    let (mut seed, mut labels_path, mut mesh_dir) = (1u64, None, None);
    let mut params = SceneParams::default();
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => seed = value()?.parse()?,
            "--variants" => params.variants = value()?.parse()?,
            "--units" => params.units = if value()? == "m" { Units::M } else { Units::Mm },
            "--labels" => labels_path = Some(PathBuf::from(value()?)),
            "--meshes" => mesh_dir = Some(PathBuf::from(value()?)),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let values: BTreeMap<String, u8> =
        [("kidney", 1u8), ("tumor", 2), ("cyst", 3)].map(|(k, v)| (k.to_string(), v)).into();
    std::fs::create_dir_all(&out)?;
    let mut meshes = BTreeMap::new();
    let labels = match (labels_path, mesh_dir) {
        (Some(l), Some(dir)) => {
            let labels = surgforge_ct::nifti::read(&l)?.to_labels()?;
            for organ in values.keys() {
                let p = dir.join(format!("{organ}.ply"));
                if p.exists() {
                    meshes.insert(organ.clone(), surgforge_mesh::read_mesh(&p)?);
                }
            }
            labels
        }
        (None, None) => {
            let case = surgforge_scene::fixture::phantom_case(seed);
            meshes = case.meshes;
            let (labels, truth) = (case.labels, case.truth);
            std::fs::write(out.join("phantom_truth.json"), serde_json::to_string_pretty(&truth)?)?;
            labels
        }
        _ => return Err("--labels and --meshes go together".into()),
    };
    let metrics = build_scene(&labels, &meshes, &values, &params, &out)?;
    println!("{}", serde_json::to_string(&metrics)?);
    Ok(())
}
