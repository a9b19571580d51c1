//! STL, binary and ASCII (one or several `solid`s), with identical corners welded into shared
//! vertices.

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

/// Whether `bytes` look like ASCII STL: `solid` first (after blanks) and not a binary STL whose header
/// merely starts with that word.
pub(super) fn is_ascii_stl(bytes: &[u8]) -> bool {
    let start = bytes.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(bytes.len());
    bytes[start..].get(..5).is_some_and(|w| w.eq_ignore_ascii_case(b"solid")) && !is_binary_stl(bytes)
}

pub(super) fn decode_stl(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    if is_ascii_stl(bytes) {
        return decode_ascii(bytes);
    }
    let Some(n) = announced(bytes) else {
        return Err(DecodeError::Truncated(format!(
            "binary STL needs an 84-byte header, the file has {}",
            bytes.len()
        )));
    };
    let need = (HEADER + 4) as u64 + RECORD as u64 * n;
    if (bytes.len() as u64) < need {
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

/// ASCII STL: `solid [name]`, then `facet normal i j k` / `outer loop` / three `vertex x y z` /
/// `endloop` / `endfacet` per triangle, then `endsolid [name]`; several solids follow one another
/// (as multi-part exports write them) and become one mesh. Keywords in any case; the normals are
/// not used (the winding says the side). Corners with bit-identical coordinates (−0 = +0) are welded.
fn decode_ascii(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| DecodeError::Malformed(format!("ASCII STL is not UTF-8 text (byte {})", e.valid_up_to())))?;
    let mut mesh = Mesh::default();
    let mut index: HashMap<[u64; 3], u32> = HashMap::new();
    let mut solids = 0usize;
    // The corners of the facet being read, and whether a loop is open.
    let mut corners: Vec<u32> = Vec::with_capacity(3);
    let (mut in_facet, mut in_loop) = (false, false);
    for (line_no, line) in text.lines().enumerate() {
        let line_no = line_no + 1;
        let bad = |what: String| DecodeError::Malformed(format!("ASCII STL line {line_no}: {what}"));
        let mut words = line.split_ascii_whitespace();
        let Some(keyword) = words.next() else { continue };
        match keyword.to_ascii_lowercase().as_str() {
            "solid" => solids += 1,
            "facet" => {
                if in_facet || solids == 0 {
                    return Err(bad("`facet` inside a facet or before `solid`".into()));
                }
                in_facet = true;
            }
            "endfacet" => {
                if !in_facet || in_loop {
                    return Err(bad("`endfacet` without a closed `outer loop`".into()));
                }
                in_facet = false;
            }
            "outer" => {
                if in_loop || !in_facet {
                    return Err(bad("`outer loop` outside a facet of a solid".into()));
                }
                in_loop = true;
                corners.clear();
            }
            "vertex" => {
                if !in_loop {
                    return Err(bad("`vertex` outside `outer loop`".into()));
                }
                if corners.len() == 3 {
                    return Err(bad("a facet with more than 3 vertices".into()));
                }
                let mut p = [0.0f64; 3];
                for (a, c) in p.iter_mut().enumerate() {
                    let w = words.next().ok_or_else(|| bad(format!("`vertex` has {a} coordinates, 3 needed")))?;
                    // + 0.0 turns −0 into +0, so the two weld.
                    *c = w.parse::<f64>().map_err(|_| bad(format!("{w:?} is not a number")))? + 0.0;
                }
                let next = vertex_count_u32(mesh.vertices.len() as u64, "ASCII STL")?;
                corners.push(*index.entry(p.map(f64::to_bits)).or_insert_with(|| {
                    mesh.vertices.push(p);
                    next
                }));
            }
            "endloop" => {
                if !in_loop || corners.len() != 3 {
                    return Err(bad(format!("a facet with {} vertices (3 needed)", corners.len())));
                }
                mesh.triangles.push([corners[0], corners[1], corners[2]]);
                in_loop = false;
            }
            "endsolid" => {}
            other => return Err(bad(format!("unknown keyword {other:?}"))),
        }
    }
    if solids == 0 {
        return Err(DecodeError::Malformed("ASCII STL without `solid`".into()));
    }
    if in_facet {
        return Err(DecodeError::Truncated("ASCII STL ends inside a facet".into()));
    }
    Ok(mesh)
}
