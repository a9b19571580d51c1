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
