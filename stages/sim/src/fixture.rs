//! A scene made from the scene crate's phantom patient, for examples, tests and benchmarks, and the
//! renderer benchmark's scene (feature `fixture`).

use std::path::Path;

use surgforge_scene::{SceneParams, build_scene};

use crate::SimError;
use crate::pose::{Rigid, rotation_vector};
use crate::raster::{RenderMesh, Shading, View};
use crate::shapes::{frustum, icosphere, square_facing_minus_z};

/// Writes the scene of phantom `seed` (the scene crate's fixture patient) into `dir` (scene.json and
/// meshes), as the scene stage would with its default parameters.
pub fn phantom_scene(seed: u64, dir: &Path) -> Result<(), SimError> {
    let case = surgforge_scene::fixture::phantom_case(seed);
    build_scene(&case.labels, &case.meshes, &case.values, &SceneParams::default(), dir)?;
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

/// Process CPU time so far, seconds (utime + stime from /proc/self/stat), for the timing examples:
/// on a busy machine it shows the work per frame or step that wall-clock time hides.
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<f64> = after.split_whitespace().map(|x| x.parse().unwrap_or(0.0)).collect();
    // utime and stime are fields 14 and 15 of the line (11 and 12 after the command name), in ticks.
    (f.get(11).copied().unwrap_or(0.0) + f.get(12).copied().unwrap_or(0.0)) / 100.0
}
