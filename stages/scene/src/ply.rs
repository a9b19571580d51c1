//! A reader for the mesh stage's PLY files: binary little-endian, `vertex` with float32 x y z (any
//! further float32 properties skipped), `face` with `list uchar uint|int vertex_indices`, triangles.
//! Parsing is a pure function of the bytes; [`read_ply`] adds the file.

use std::path::Path;

use surgforge_mesh::Mesh;

use crate::SceneError;

/// Reads a mesh-stage PLY file (world millimetres).
pub fn read_ply(path: &Path) -> Result<Mesh, SceneError> {
    let bytes = std::fs::read(path).map_err(|source| SceneError::Io { path: path.to_path_buf(), source })?;
    parse_ply(&bytes).map_err(|why| SceneError::BadMeshFile { path: path.to_path_buf(), why })
}

/// Parses the bytes of a binary little-endian triangle PLY.
pub fn parse_ply(bytes: &[u8]) -> Result<Mesh, String> {
    let end = bytes.windows(11).position(|w| w == b"end_header\n").ok_or("no end_header line")? + 11;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not UTF-8")?;
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err("not a PLY file (no 'ply' magic)".into());
    }
    let (mut nv, mut nf) = (None, None);
    let mut vertex_props: Vec<(String, usize)> = Vec::new();
    let mut face_index_size = None;
    let mut element = "";
    for line in lines {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", "binary_little_endian", "1.0"] => {}
            ["format", other, ..] => {
                return Err(format!("format {other} is not supported (binary_little_endian only)"));
            }
            ["element", "vertex", n] => {
                element = "vertex";
                nv = Some(n.parse::<usize>().map_err(|_| format!("bad vertex count {n}"))?);
            }
            ["element", "face", n] => {
                element = "face";
                nf = Some(n.parse::<usize>().map_err(|_| format!("bad face count {n}"))?);
            }
            ["element", other, _] => return Err(format!("element {other} is not supported")),
            ["property", "list", count, index, _] if element == "face" => {
                if *count != "uchar" && *count != "uint8" {
                    return Err(format!("face list count type {count} is not supported"));
                }
                face_index_size = Some(match *index {
                    "uint" | "int" | "uint32" | "int32" => 4,
                    other => return Err(format!("face index type {other} is not supported")),
                });
            }
            ["property", ty, name] if element == "vertex" => {
                let size = match *ty {
                    "float" | "float32" => 4,
                    other => return Err(format!("vertex property type {other} is not supported")),
                };
                vertex_props.push((name.to_string(), size));
            }
            _ => {}
        }
    }
    let nv = nv.ok_or("no vertex element")?;
    let nf = nf.unwrap_or(0);
    let isz = face_index_size.ok_or("no face index list")?;
    let stride: usize = vertex_props.iter().map(|p| p.1).sum();
    let offset = |name: &str| -> Result<usize, String> {
        let mut off = 0;
        for (n, s) in &vertex_props {
            if n == name {
                return Ok(off);
            }
            off += s;
        }
        Err(format!("vertex property {name} missing"))
    };
    let (ox, oy, oz) = (offset("x")?, offset("y")?, offset("z")?);
    let f32_at = |at: usize| -> Result<f64, String> {
        let b = bytes.get(at..at + 4).ok_or("file ends inside the vertex data")?;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
    };
    let mut mesh = Mesh { vertices: Vec::with_capacity(nv), triangles: Vec::with_capacity(nf) };
    for v in 0..nv {
        let base = end + v * stride;
        mesh.vertices.push([f32_at(base + ox)?, f32_at(base + oy)?, f32_at(base + oz)?]);
    }
    let mut at = end + nv * stride;
    for f in 0..nf {
        let count = *bytes.get(at).ok_or("file ends inside the face data")?;
        if count != 3 {
            return Err(format!("face {f} has {count} corners; triangles only"));
        }
        let mut t = [0u32; 3];
        for (c, slot) in t.iter_mut().enumerate() {
            let p = at + 1 + c * isz;
            let b = bytes.get(p..p + 4).ok_or("file ends inside the face data")?;
            *slot = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            if *slot as usize >= nv {
                return Err(format!("face {f} names vertex {slot} of {nv}"));
            }
        }
        mesh.triangles.push(t);
        at += 1 + 3 * isz;
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use surgforge_mesh::export::encode_ply;

    #[test]
    fn round_trips_the_mesh_stage_encoder() {
        let m = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.5]],
            triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
        };
        for normals in [None, Some(vec![[0.0f32, 0.0, 1.0]; 4])] {
            let back = parse_ply(&encode_ply(&m, normals.as_deref())).unwrap();
            assert_eq!(back, m);
        }
        assert!(parse_ply(b"ply\nformat ascii 1.0\nend_header\n").unwrap_err().contains("ascii"));
        let mut cut = encode_ply(&m, None);
        cut.truncate(cut.len() - 3);
        assert!(parse_ply(&cut).is_err());
    }
}
