//! Mesh files: binary PLY, OBJ, binary STL and GLB. Encoders are pure functions from a mesh to
//! bytes (little-endian, deterministic); [`crate::write_mesh`] puts them on disk atomically.

mod glb;
mod obj;
mod ply;
mod stl;

use serde::{Deserialize, Serialize};

use crate::mesh::Mesh;

pub use glb::encode_glb;
pub use obj::encode_obj;
pub use ply::encode_ply;
pub use stl::encode_stl;

/// A mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MeshFormat {
    /// Binary little-endian PLY: float32 x y z (+ nx ny nz), `list uchar uint vertex_indices`.
    Ply,
    /// Wavefront OBJ: `v`, `vn`, `f a//a b//b c//c` (1-based), millimetres.
    Obj,
    /// Binary STL: facet normals, float32 millimetres.
    Stl,
    /// glTF 2.0 binary: POSITION, NORMAL and u32 indices; metres, as glTF prescribes.
    Glb,
}

impl MeshFormat {
    /// All formats, in a fixed order.
    pub const ALL: [MeshFormat; 4] = [MeshFormat::Ply, MeshFormat::Obj, MeshFormat::Stl, MeshFormat::Glb];

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Ply => "ply",
            MeshFormat::Obj => "obj",
            MeshFormat::Stl => "stl",
            MeshFormat::Glb => "glb",
        }
    }

    /// The format a path's extension names (case-insensitive), if any.
    pub fn from_path(path: &std::path::Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        MeshFormat::ALL.into_iter().find(|f| f.extension() == ext)
    }
}

/// The bytes of `mesh` in `format`; `normals` (one per vertex) are written where the format has
/// room for them (PLY, OBJ, GLB). STL always carries its own facet normals.
pub fn encode(mesh: &Mesh, normals: Option<&[[f32; 3]]>, format: MeshFormat) -> Vec<u8> {
    match format {
        MeshFormat::Ply => encode_ply(mesh, normals),
        MeshFormat::Obj => encode_obj(mesh, normals),
        MeshFormat::Stl => encode_stl(mesh),
        MeshFormat::Glb => encode_glb(mesh, normals),
    }
}

#[cfg(test)]
pub(crate) fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

#[cfg(test)]
pub(crate) fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
