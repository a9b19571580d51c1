//! Binary little-endian PLY.

use crate::mesh::Mesh;

/// PLY 1.0 binary_little_endian: `vertex` with float x y z (and nx ny nz when `normals` is given),
/// `face` with `list uchar uint vertex_indices`.
pub fn encode_ply(mesh: &Mesh, normals: Option<&[[f32; 3]]>) -> Vec<u8> {
    let normals = normals.filter(|n| n.len() == mesh.vertices.len());
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment surgforge-mesh, millimetres\n");
    header +=
        &format!("element vertex {}\nproperty float x\nproperty float y\nproperty float z\n", mesh.vertices.len());
    if normals.is_some() {
        header += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    header += &format!("element face {}\nproperty list uchar uint vertex_indices\nend_header\n", mesh.triangles.len());
    let per_vertex = if normals.is_some() { 24 } else { 12 };
    let mut out = Vec::with_capacity(header.len() + per_vertex * mesh.vertices.len() + 13 * mesh.triangles.len());
    out.extend_from_slice(header.as_bytes());
    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        if let Some(n) = normals {
            for c in n[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for v in t {
            out.extend_from_slice(&v.to_le_bytes());
        }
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
        let m = unit_cube();
        let b = encode_ply(&m, None);
        let end = b.windows(11).position(|w| w == b"end_header\n").expect("a header") + 11;
        let head = std::str::from_utf8(&b[..end]).expect("ASCII header");
        assert!(head.contains("element vertex 8\n") && head.contains("element face 12\n"));
        assert_eq!(b.len(), end + 8 * 12 + 12 * 13);
        assert_eq!(f32_at(&b, end + 12), 1.0);
        let f0 = end + 8 * 12;
        assert_eq!(b[f0], 3);
        assert_eq!(u32_at(&b, f0 + 1), m.triangles[0][0]);
        let n = vec![[0.0f32, 0.0, 1.0]; 8];
        assert_eq!(encode_ply(&m, Some(&n)).len(), b.len() + 8 * 12 + 54);
    }
}
