//! A scene made from a synthetic phantom, for examples, tests and benchmarks: the ct stage's
//! phantom (sample size, canonicalised to RAS), meshed like manifests/sample.toml, placed by the
//! scene stage with its default parameters.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_ct::orient::{reorient, reorientation_to_ras};
use surgforge_ct::phantom::{PhantomParams, make_phantom};
use surgforge_mesh::{MeshParams, mesh_organ};
use surgforge_scene::{SceneParams, build_scene};

use crate::ExpertError;
use crate::pose::{Rigid, rotation_vector};
use crate::raster::{RenderMesh, Shading, View};
use crate::shapes::{frustum, icosphere, square_facing_minus_z};

/// Writes the scene of phantom `seed` (128 × 96 × 40 voxels of 2.8 × 2.8 × 5 mm, with a cyst)
/// into `dir` (scene.json and meshes), as the scene stage would.
pub fn phantom_scene(seed: u64, dir: &Path) -> Result<(), ExpertError> {
    let ph = make_phantom(&PhantomParams {
        shape: [128, 96, 40],
        spacing: [2.8, 2.8, 5.0],
        seed,
        cyst: true,
        noise_hu: 0.0,
    });
    let labels = reorient(&ph.labels, reorientation_to_ras(&ph.labels.affine));
    let mp = MeshParams { decimate_ratio: 0.5, ..MeshParams::default() };
    let values: BTreeMap<String, u8> =
        [("kidney", 1u8), ("tumor", 2), ("cyst", 3)].map(|(k, v)| (k.to_string(), v)).into();
    let mut meshes = BTreeMap::new();
    for (organ, &v) in &values {
        if let Ok(m) = mesh_organ(&labels, v, &mp) {
            meshes.insert(organ.clone(), m.mesh);
        }
    }
    build_scene(&labels, &meshes, &values, &SceneParams::default(), dir)?;
    Ok(())
}

/// The renderer benchmark's scene, ~49k triangles seen from the origin looking along +z: an
/// ellipsoidal "kidney" (110 × 60 × 50 mm, 20k triangles) 160 mm away, a spherical "tumour"
/// (20k), a tessellated backdrop (8k) and two tool shafts with a tip.
pub fn benchmark_scene() -> Vec<(RenderMesh, Rigid, Shading)> {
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

/// The benchmark's camera: 224 × 224, fx = fy = 194 px (60° vertical field of view), at the origin.
pub fn benchmark_view() -> View {
    View {
        width: 224,
        height: 224,
        fx: 194.0,
        fy: 194.0,
        cx: 112.0,
        cy: 112.0,
        scene_to_camera: Rigid::IDENTITY,
        z_near: 5.0,
        z_far: 2000.0,
    }
}
