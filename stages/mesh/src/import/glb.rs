//! glTF 2.0 binary (GLB): triangle primitives from the embedded BIN chunk, metres → millimetres.

use serde_json::Value;

use super::{DecodeError, vertex_count_u32};
use crate::mesh::Mesh;

/// glTF positions are metres; meshes are millimetres.
const MM_PER_METRE: f64 = 1000.0;

const FLOAT: u64 = 5126;
const UNSIGNED_BYTE: u64 = 5121;
const UNSIGNED_SHORT: u64 = 5123;
const UNSIGNED_INT: u64 = 5125;
const TRIANGLES: u64 = 4;

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    let c = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

fn malformed(what: String) -> DecodeError {
    DecodeError::Malformed(format!("GLB {what}"))
}

/// The JSON document and the BIN chunk (empty when absent).
fn chunks(bytes: &[u8]) -> Result<(Value, &[u8]), DecodeError> {
    let header = |what: &str| DecodeError::Truncated(format!("GLB {what}: the file has {} bytes", bytes.len()));
    if bytes.len() < 12 {
        return Err(header("needs a 12-byte header"));
    }
    if &bytes[..4] != b"glTF" {
        return Err(malformed("has no `glTF` magic".into()));
    }
    let version = u32_at(bytes, 4).unwrap_or(0);
    if version != 2 {
        return Err(DecodeError::Unsupported(format!("GLB version {version} (2 is read)")));
    }
    let total = u32_at(bytes, 8).unwrap_or(0) as usize;
    if total > bytes.len() {
        return Err(DecodeError::Truncated(format!("GLB header says {total} bytes, the file has {}", bytes.len())));
    }
    let bytes = &bytes[..total];
    let mut at = 12;
    let mut json = None;
    let mut bin: &[u8] = &[];
    while at < bytes.len() {
        let (Some(len), Some(kind)) = (u32_at(bytes, at), bytes.get(at + 4..at + 8)) else {
            return Err(DecodeError::Truncated(format!("GLB chunk header at byte {at}")));
        };
        let start = at + 8;
        let end = start
            .checked_add(len as usize)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| DecodeError::Truncated(format!("GLB chunk at byte {at} announces {len} bytes")))?;
        match kind {
            b"JSON" if json.is_none() => {
                json = Some(
                    serde_json::from_slice::<Value>(&bytes[start..end])
                        .map_err(|e| malformed(format!("JSON chunk: {e}")))?,
                )
            }
            b"BIN\0" if bin.is_empty() => bin = &bytes[start..end],
            _ => {}
        }
        at = end;
    }
    let json = json.ok_or_else(|| DecodeError::Truncated("GLB without a JSON chunk".into()))?;
    Ok((json, bin))
}

fn field<'a>(v: &'a Value, key: &str, what: &str) -> Result<&'a Value, DecodeError> {
    v.get(key).ok_or_else(|| malformed(format!("{what} has no {key}")))
}

fn uint(v: &Value, key: &str, what: &str) -> Result<u64, DecodeError> {
    field(v, key, what)?.as_u64().ok_or_else(|| malformed(format!("{what}.{key} is not a non-negative integer")))
}

fn uint_or(v: &Value, key: &str, default: u64, what: &str) -> Result<u64, DecodeError> {
    if v.get(key).is_none() { Ok(default) } else { uint(v, key, what) }
}

fn item<'a>(doc: &'a Value, list: &str, i: u64) -> Result<&'a Value, DecodeError> {
    doc.get(list)
        .and_then(|l| l.get(usize::try_from(i).ok()?))
        .ok_or_else(|| malformed(format!("{list}[{i}] does not exist")))
}

/// An accessor's elements as byte slices of `elem` bytes each, bounds-checked against its view.
fn accessor<'b>(
    doc: &Value,
    bin: &'b [u8],
    index: u64,
    component: &[u64],
    ty: &str,
    elem: &dyn Fn(u64) -> usize,
) -> Result<(u64, Vec<&'b [u8]>), DecodeError> {
    let what = format!("accessors[{index}]");
    let a = item(doc, "accessors", index)?;
    if a.get("sparse").is_some() {
        return Err(DecodeError::Unsupported(format!("GLB {what} is sparse")));
    }
    let ct = uint(a, "componentType", &what)?;
    if !component.contains(&ct) {
        return Err(DecodeError::Unsupported(format!("GLB {what}: componentType {ct}")));
    }
    if field(a, "type", &what)?.as_str() != Some(ty) {
        return Err(DecodeError::Unsupported(format!("GLB {what}: type is not {ty}")));
    }
    let count = uint(a, "count", &what)?;
    let size = elem(ct);
    let view_index = uint(a, "bufferView", &what)?;
    let view = item(doc, "bufferViews", view_index)?;
    let vwhat = format!("bufferViews[{view_index}]");
    if uint(view, "buffer", &vwhat)? != 0 || item(doc, "buffers", 0)?.get("uri").is_some() {
        return Err(DecodeError::Unsupported(format!("GLB {vwhat}: only the embedded BIN buffer is read")));
    }
    let v_off = uint_or(view, "byteOffset", 0, &vwhat)?;
    let v_len = uint(view, "byteLength", &vwhat)?;
    let stride = uint_or(view, "byteStride", size as u64, &vwhat)?.max(size as u64);
    let a_off = uint_or(a, "byteOffset", 0, &what)?;
    if v_off.saturating_add(v_len) > bin.len() as u64 {
        return Err(DecodeError::Truncated(format!(
            "GLB {vwhat} ends at byte {} of a {}-byte BIN chunk",
            v_off.saturating_add(v_len),
            bin.len()
        )));
    }
    let need =
        if count == 0 { 0 } else { a_off.saturating_add(stride.saturating_mul(count - 1)).saturating_add(size as u64) };
    if need > v_len {
        return Err(DecodeError::Truncated(format!(
            "GLB {what}: {count} elements need {need} bytes of {vwhat}'s {v_len}"
        )));
    }
    let base = (v_off + a_off) as usize;
    let elems = (0..count as usize).map(|i| &bin[base + i * stride as usize..][..size]).collect();
    Ok((ct, elems))
}

pub(super) fn decode_glb(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    let (doc, bin) = chunks(bytes)?;
    let mut mesh = Mesh::default();
    let meshes = doc.get("meshes").and_then(Value::as_array).ok_or_else(|| malformed("has no meshes".into()))?;
    for (mi, m) in meshes.iter().enumerate() {
        let prims = m
            .get("primitives")
            .and_then(Value::as_array)
            .ok_or_else(|| malformed(format!("meshes[{mi}] has no primitives")))?;
        for (pi, p) in prims.iter().enumerate() {
            let what = format!("meshes[{mi}].primitives[{pi}]");
            let mode = uint_or(p, "mode", TRIANGLES, &what)?;
            if mode != TRIANGLES {
                return Err(DecodeError::Unsupported(format!("GLB {what}: mode {mode} (only triangles are read)")));
            }
            let pos = uint(field(p, "attributes", &what)?, "POSITION", &format!("{what}.attributes"))?;
            let (_, points) = accessor(&doc, bin, pos, &[FLOAT], "VEC3", &|_| 12)?;
            let offset = mesh.vertices.len() as u64;
            vertex_count_u32(offset + points.len() as u64, "GLB")?;
            mesh.vertices.extend(points.iter().map(|e| {
                std::array::from_fn(|a| {
                    f32::from_le_bytes([e[4 * a], e[4 * a + 1], e[4 * a + 2], e[4 * a + 3]]) as f64 * MM_PER_METRE
                })
            }));
            let n = points.len() as u64;
            let indices: Vec<u64> = match p.get("indices") {
                None => (0..n).collect(),
                Some(i) => {
                    let i = i.as_u64().ok_or_else(|| malformed(format!("{what}.indices is not an integer")))?;
                    let size = |ct| match ct {
                        UNSIGNED_BYTE => 1,
                        UNSIGNED_SHORT => 2,
                        _ => 4,
                    };
                    let (ct, elems) =
                        accessor(&doc, bin, i, &[UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT], "SCALAR", &size)?;
                    elems
                        .iter()
                        .map(|e| match ct {
                            UNSIGNED_BYTE => e[0] as u64,
                            UNSIGNED_SHORT => u16::from_le_bytes([e[0], e[1]]) as u64,
                            _ => u32::from_le_bytes([e[0], e[1], e[2], e[3]]) as u64,
                        })
                        .collect()
                }
            };
            if !indices.len().is_multiple_of(3) {
                return Err(malformed(format!("{what}: {} indices are not whole triangles", indices.len())));
            }
            if let Some(bad) = indices.iter().find(|&&k| k >= n) {
                return Err(malformed(format!("{what}: index {bad} is beyond its {n} vertices")));
            }
            mesh.triangles.extend(indices.chunks_exact(3).map(|t| [0, 1, 2].map(|c| (t[c] + offset) as u32)));
        }
    }
    Ok(mesh)
}
