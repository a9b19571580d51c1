//! Binary STL.

use crate::mesh::{Mesh, norm, triangle_normal};

/// 80-byte header, u32 triangle count, then per triangle the unit facet normal, three float32
/// corners and a zero u16 attribute.
pub fn encode_stl(mesh: &Mesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.triangles.len());
    let mut header = [0u8; 80];
    let text = b"surgforge-mesh binary STL, millimetres";
    header[..text.len()].copy_from_slice(text);
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.triangles.len() as u32).to_le_bytes());
    for t in &mesh.triangles {
        let p = mesh.corners(t);
        let n = triangle_normal(p);
        let l = norm(n);
        let n = if l > 0.0 { n.map(|x| x / l) } else { [0.0; 3] };
        for c in n.iter().chain(p.iter().flatten()) {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::{f32_at, u32_at};
    use crate::mesh::tests::unit_cube;

    #[test]
    fn layout() {
        let b = encode_stl(&unit_cube());
        assert_eq!(b.len(), 84 + 12 * 50);
        assert_eq!(u32_at(&b, 80), 12);
        // First triangle is on z = 0, facing −z.
        assert_eq!(f32_at(&b, 84 + 8), -1.0);
    }
}
