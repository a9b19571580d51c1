//! A sample-sized phantom patient with its organ meshes: the scene stage's inputs for tests,
//! examples and benchmarks here and in the crates after it (feature `fixture`). The ct stage's
//! phantom (128 × 96 × 40 voxels of 2.8 × 2.8 × 5 mm, with a cyst), canonicalised to RAS as the ct
//! stage does, meshed like manifests/sample.toml (`decimate_ratio = 0.5`).

use std::collections::BTreeMap;

use surgforge_ct::LabelMap;
use surgforge_ct::orient::{reorient, reorientation_to_ras};
use surgforge_ct::phantom::{PhantomParams, PhantomTruth, make_phantom};
use surgforge_mesh::{Mesh, MeshParams, mesh_organ};

/// A phantom's label map, organ meshes (CT world mm), the KiTS label values and where the phantom
/// put the tumour.
pub struct PhantomCase {
    pub labels: LabelMap,
    pub meshes: BTreeMap<String, Mesh>,
    pub values: BTreeMap<String, u8>,
    pub truth: PhantomTruth,
}

/// Phantom `seed`.
pub fn phantom_case(seed: u64) -> PhantomCase {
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
    PhantomCase { labels, meshes, values, truth: ph.truth }
}
