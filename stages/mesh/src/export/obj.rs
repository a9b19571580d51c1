//! Wavefront OBJ (text).

use std::fmt::Write;

use crate::mesh::Mesh;

/// `v x y z` per vertex (shortest round-trip f32 text), `vn` when normals are given, and
/// `f a b c` (or `f a//a b//b c//c`) with 1-based indices.
pub fn encode_obj(mesh: &Mesh, normals: Option<&[[f32; 3]]>) -> Vec<u8> {
    let normals = normals.filter(|n| n.len() == mesh.vertices.len());
    let mut s = String::with_capacity(40 * mesh.vertices.len() + 30 * mesh.triangles.len());
    s.push_str("# surgforge-mesh, millimetres\n");
    for v in &mesh.vertices {
        let _ = writeln!(s, "v {} {} {}", v[0] as f32, v[1] as f32, v[2] as f32);
    }
    if let Some(n) = normals {
        for v in n {
            let _ = writeln!(s, "vn {} {} {}", v[0], v[1], v[2]);
        }
    }
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|v| v + 1);
        if normals.is_some() {
            let _ = writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}");
        } else {
            let _ = writeln!(s, "f {a} {b} {c}");
        }
    }
    s.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::unit_cube;

    #[test]
    fn lines() {
        let text = String::from_utf8(encode_obj(&unit_cube(), None)).expect("UTF-8");
        assert_eq!(text.lines().filter(|l| l.starts_with("v ")).count(), 8);
        assert!(text.contains("\nv 1 1 1\n"));
        assert!(text.contains("\nf 1 3 4\n"));
    }
}
