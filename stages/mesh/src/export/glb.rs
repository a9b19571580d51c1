//! glTF 2.0 binary (GLB).

use serde_json::json;

use crate::mesh::Mesh;

/// glTF prescribes metres; meshes are in millimetres.
const METRES_PER_MM: f64 = 0.001;

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

/// One scene, one node, one mesh with one triangle primitive: POSITION (float32 VEC3, metres, with
/// the exact min/max the spec requires), NORMAL (unit float32 VEC3) when `normals` is given, and
/// u32 indices. Axes are the mesh's own (no Y-up rotation), so the file lines up with the other
/// formats. JSON keys are sorted, so the bytes are deterministic.
pub fn encode_glb(mesh: &Mesh, normals: Option<&[[f32; 3]]>) -> Vec<u8> {
    let normals = normals.filter(|n| n.len() == mesh.vertices.len());
    let nv = mesh.vertices.len();
    let positions: Vec<[f32; 3]> = mesh.vertices.iter().map(|v| v.map(|c| (c * METRES_PER_MM) as f32)).collect();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if nv == 0 {
        lo = [0.0; 3];
        hi = [0.0; 3];
    }
    let mut bin: Vec<u8> = Vec::with_capacity(24 * nv + 12 * mesh.triangles.len());
    for p in &positions {
        for c in p {
            bin.extend_from_slice(&c.to_le_bytes());
        }
    }
    let pos_len = bin.len();
    if let Some(n) = normals {
        for v in n {
            // The spec requires unit normals; an unused vertex gets +z.
            let v = if v.iter().all(|c| *c == 0.0) { [0.0, 0.0, 1.0] } else { *v };
            for c in v {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    let idx_offset = bin.len();
    for t in &mesh.triangles {
        for v in t {
            bin.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut views = vec![json!({"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": ARRAY_BUFFER})];
    let mut accessors = vec![json!({
        "bufferView": 0, "componentType": FLOAT, "count": nv, "type": "VEC3",
        "min": lo.map(|x| x as f64), "max": hi.map(|x| x as f64),
    })];
    let mut attributes = serde_json::Map::new();
    attributes.insert("POSITION".into(), json!(0));
    if normals.is_some() {
        views.push(json!({"buffer": 0, "byteOffset": pos_len, "byteLength": pos_len, "target": ARRAY_BUFFER}));
        accessors.push(json!({"bufferView": 1, "componentType": FLOAT, "count": nv, "type": "VEC3"}));
        attributes.insert("NORMAL".into(), json!(1));
    }
    let idx_view = views.len();
    views.push(json!({
        "buffer": 0, "byteOffset": idx_offset, "byteLength": bin.len() - idx_offset,
        "target": ELEMENT_ARRAY_BUFFER,
    }));
    let idx_accessor = accessors.len();
    accessors.push(json!({
        "bufferView": idx_view, "componentType": UNSIGNED_INT, "count": 3 * mesh.triangles.len(), "type": "SCALAR",
    }));
    let doc = json!({
        "asset": {"version": "2.0", "generator": "surgforge-mesh"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": idx_accessor, "mode": 4}]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": views,
        "accessors": accessors,
    });
    let mut json_bytes = serde_json::to_vec(&doc).unwrap_or_default();
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cleanup::vertex_normals;
    use crate::export::{f32_at, u32_at};
    use crate::mesh::tests::unit_cube;

    #[test]
    fn chunks_and_accessors() {
        let m = unit_cube();
        let n = vertex_normals(&m);
        let b = encode_glb(&m, Some(&n));
        assert_eq!(&b[..4], b"glTF");
        assert_eq!(u32_at(&b, 4), 2);
        assert_eq!(u32_at(&b, 8) as usize, b.len());
        let jlen = u32_at(&b, 12) as usize;
        assert_eq!(jlen % 4, 0);
        assert_eq!(&b[16..20], b"JSON");
        let doc: serde_json::Value = serde_json::from_slice(&b[20..20 + jlen]).expect("JSON chunk");
        assert_eq!(doc["accessors"][0]["max"][0], 0.001f32 as f64);
        assert_eq!(doc["accessors"][2]["count"], 36);
        let bin_at = 20 + jlen;
        assert_eq!(u32_at(&b, bin_at) as usize, 8 * 24 + 36 * 4);
        assert_eq!(&b[bin_at + 4..bin_at + 8], b"BIN\0");
        assert_eq!(f32_at(&b, bin_at + 8 + 12), 0.001);
    }
}
