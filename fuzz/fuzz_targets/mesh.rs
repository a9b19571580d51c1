//! Mesh import (PLY, STL, OBJ, GLB) over arbitrary bytes, the first byte picking the format: never a
//! panic; what decodes has finite positions and indices that name vertices; format detection too.
#![no_main]

use libfuzzer_sys::fuzz_target;
use surgforge_mesh::export::MeshFormat;
use surgforge_mesh::import::{decode, detect_format};

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else { return };
    let format = MeshFormat::ALL[pick as usize % MeshFormat::ALL.len()];
    let _ = detect_format(std::path::Path::new("input"), bytes);
    if let Ok(mesh) = decode(bytes, format) {
        let n = mesh.vertices.len();
        assert!(mesh.vertices.iter().flatten().all(|c| c.is_finite()));
        assert!(mesh.triangles.iter().flatten().all(|&v| (v as usize) < n));
    }
});
