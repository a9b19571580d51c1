//! Binary STL, with identical corners welded into shared vertices.

use std::collections::HashMap;

use super::{DecodeError, vertex_count_u32};
use crate::mesh::Mesh;

const HEADER: usize = 80;
const RECORD: usize = 50;

/// The triangle count a binary STL announces, if `bytes` are at least its header.
fn announced(bytes: &[u8]) -> Option<u64> {
    let c = bytes.get(HEADER..HEADER + 4)?;
    Some(u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as u64)
}

/// Whether `bytes` have exactly the length of a binary STL with the triangle count they announce.
pub(super) fn is_binary_stl(bytes: &[u8]) -> bool {
    announced(bytes).is_some_and(|n| (HEADER + 4) as u64 + RECORD as u64 * n == bytes.len() as u64)
}

pub(super) fn decode_stl(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    let ascii = bytes.starts_with(b"solid") && !is_binary_stl(bytes);
    let Some(n) = announced(bytes) else {
        if ascii {
            return Err(DecodeError::Unsupported("ASCII STL (only binary STL is read)".into()));
        }
        return Err(DecodeError::Truncated(format!(
            "binary STL needs an 84-byte header, the file has {}",
            bytes.len()
        )));
    };
    let need = (HEADER + 4) as u64 + RECORD as u64 * n;
    if (bytes.len() as u64) < need {
        if ascii {
            return Err(DecodeError::Unsupported("ASCII STL (only binary STL is read)".into()));
        }
        return Err(DecodeError::Truncated(format!(
            "binary STL announces {n} triangles ({need} bytes), the file has {}",
            bytes.len()
        )));
    }
    vertex_count_u32(3 * n, "STL")?;
    let n = n as usize;
    let mut mesh = Mesh { vertices: Vec::with_capacity(n / 2 + 3), triangles: Vec::with_capacity(n) };
    let mut index: HashMap<[u32; 3], u32> = HashMap::with_capacity(n / 2 + 3);
    for rec in bytes[HEADER + 4..need as usize].chunks_exact(RECORD) {
        let mut tri = [0u32; 3];
        for (c, slot) in tri.iter_mut().enumerate() {
            let at = 12 + 12 * c;
            // −0 and +0 are the same point: weld them (x + 0.0 turns −0 into +0).
            let p: [f32; 3] = std::array::from_fn(|a| {
                let b = &rec[at + 4 * a..at + 4 * a + 4];
                f32::from_le_bytes([b[0], b[1], b[2], b[3]]) + 0.0
            });
            let next = mesh.vertices.len() as u32;
            *slot = *index.entry(p.map(f32::to_bits)).or_insert_with(|| {
                mesh.vertices.push(p.map(f64::from));
                next
            });
        }
        mesh.triangles.push(tri);
    }
    Ok(mesh)
}
