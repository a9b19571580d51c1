//! Wavefront OBJ: `v` and `f`; everything else is skipped.

use super::{DecodeError, push_fan, vertex_count_u32};
use crate::mesh::Mesh;

pub(super) fn decode_obj(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    let mut mesh = Mesh::default();
    let mut poly: Vec<u32> = Vec::new();
    // The largest 1-based index used before its vertex existed (OBJ allows forward references);
    // checked at the end.
    let mut max_forward: Option<(u64, usize)> = None;
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line_no = i + 1;
        let bad = |what: String| DecodeError::Malformed(format!("OBJ line {line_no}: {what}"));
        let raw = raw.split(|&b| b == b'#').next().unwrap_or(&[]);
        let line = std::str::from_utf8(raw).map_err(|_| bad("not UTF-8 text".into()))?;
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            Some("v") => {
                let mut p = [0.0; 3];
                for (a, c) in p.iter_mut().enumerate() {
                    let w = words.next().ok_or_else(|| bad(format!("`v` has {a} coordinates, 3 needed")))?;
                    *c = w.parse().map_err(|_| bad(format!("{w:?} is not a number")))?;
                }
                mesh.vertices.push(p);
            }
            Some("f") => {
                poly.clear();
                let n = mesh.vertices.len() as i64;
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let k: i64 = first.parse().map_err(|_| bad(format!("face corner {w:?} has no vertex index")))?;
                    let idx = match k {
                        0 => return Err(bad("vertex index 0 (OBJ indices start at 1)".into())),
                        k if k > 0 => {
                            if k > n {
                                let k = k as u64;
                                if max_forward.is_none_or(|(m, _)| k > m) {
                                    max_forward = Some((k, line_no));
                                }
                            }
                            k - 1
                        }
                        k => {
                            if -k > n {
                                return Err(bad(format!("relative index {k} with only {n} vertices so far")));
                            }
                            n + k
                        }
                    };
                    let idx = u32::try_from(idx).map_err(|_| bad(format!("vertex index {k} does not fit 32 bits")))?;
                    poly.push(idx);
                }
                if poly.len() < 3 {
                    return Err(bad(format!("a face with {} vertices", poly.len())));
                }
                push_fan(&poly, &mut mesh.triangles);
            }
            _ => {}
        }
    }
    vertex_count_u32(mesh.vertices.len() as u64, "OBJ")?;
    if let Some((k, line_no)) = max_forward
        && k > mesh.vertices.len() as u64
    {
        return Err(DecodeError::Malformed(format!(
            "OBJ line {line_no}: vertex index {k} is beyond the {} vertices of the file",
            mesh.vertices.len()
        )));
    }
    Ok(mesh)
}
