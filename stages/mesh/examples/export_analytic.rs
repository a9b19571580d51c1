//! Writes an analytic sphere and torus mesh (smoothed and decimated with the default parameters)
//! in PLY, STL, OBJ and GLB into the directory given as the first argument, plus `meshes.json` with
//! our volume (mL), watertightness and genus for each, so that another tool can check the files.
//!
//!     cargo run -q --release -p surgforge-mesh --example export_analytic -- DIR

use std::collections::BTreeMap;
use std::path::PathBuf;

use surgforge_ct::Volume;
use surgforge_ct::volume::Affine;
use surgforge_mesh::{MeshFormat, MeshParams, mesh_organ, write_mesh};

/// A label map at 0.8 × 0.9 × 1.25 mm (x flipped: negative determinant) with label 1 where
/// `inside(world mm)`.
fn analytic(dims: [usize; 3], inside: impl Fn([f64; 3]) -> bool) -> Volume<u8> {
    let s = [-0.8, 0.9, 1.25];
    let affine: Affine = [
        [s[0], 0.0, 0.0, -s[0] * (dims[0] as f64 - 1.0) / 2.0 + 10.0],
        [0.0, s[1], 0.0, -s[1] * (dims[1] as f64 - 1.0) / 2.0 - 20.0],
        [0.0, 0.0, s[2], -s[2] * (dims[2] as f64 - 1.0) / 2.0 + 30.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let mut v = Volume::filled(dims, affine, 0u8);
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let w = v.world([i as f64, j as f64, k as f64]);
                let idx = v.index(i, j, k);
                v.data[idx] = inside([w[0] - 10.0, w[1] + 20.0, w[2] - 30.0]) as u8;
            }
        }
    }
    v
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = PathBuf::from(std::env::args().nth(1).ok_or("usage: export_analytic DIR")?);
    std::fs::create_dir_all(&dir)?;
    let sphere = analytic([40, 36, 28], |p| p[0] * p[0] + p[1] * p[1] + p[2] * p[2] <= 144.0);
    let torus = analytic([56, 50, 20], |p| {
        let q = (p[0] * p[0] + p[1] * p[1]).sqrt() - 14.0;
        q * q + p[2] * p[2] <= 36.0
    });
    let mut summary = BTreeMap::new();
    for (name, labels) in [("sphere", &sphere), ("torus", &torus)] {
        let organ = mesh_organ(labels, 1, &MeshParams::default())?;
        let mut files = BTreeMap::new();
        for format in MeshFormat::ALL {
            let file = format!("{name}.{}", format.extension());
            write_mesh(&dir.join(&file), &organ.mesh, format)?;
            files.insert(format.extension(), file);
        }
        let qa = &organ.report.qa;
        summary.insert(
            name,
            serde_json::json!({
                "files": files,
                "volume_mm3": organ.mesh.signed_volume_mm3(),
                "volume_ml": qa.volume_ml,
                "watertight": qa.watertight,
                "genus": qa.genus,
                "triangles": qa.triangles,
                "vertices": qa.vertices,
                "glb_unit": "m",
            }),
        );
    }
    std::fs::write(dir.join("meshes.json"), serde_json::to_vec_pretty(&summary)?)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
