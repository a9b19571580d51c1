//! PLY 1.0: ascii, binary_little_endian and binary_big_endian.

use super::{DecodeError, push_fan, vertex_count_u32};
use crate::mesh::Mesh;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Little,
    Big,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: Kind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
}

impl Element {
    /// The fewest bytes one record can take in a binary body (lists counted as empty).
    fn min_binary_size(&self) -> usize {
        self.properties
            .iter()
            .map(|p| match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List { count, .. } => count.size(),
            })
            .sum()
    }
}

fn malformed(what: String) -> DecodeError {
    DecodeError::Malformed(what)
}

/// The header's elements and where the body starts.
fn parse_header(bytes: &[u8]) -> Result<(Encoding, Vec<Element>, usize), DecodeError> {
    let mut at = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(len) = bytes[at..].iter().position(|&b| b == b'\n') else {
            return Err(DecodeError::Truncated("PLY header without end_header".into()));
        };
        let raw = &bytes[at..at + len];
        at += len + 1;
        line_no += 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| malformed(format!("PLY header line {line_no} is not text")))?
            .trim_end_matches('\r');
        let mut words = line.split_ascii_whitespace();
        let keyword = words.next().unwrap_or("");
        if line_no == 1 {
            if line != "ply" {
                return Err(malformed("no `ply` magic on the first line".into()));
            }
            continue;
        }
        match keyword {
            "" | "comment" | "obj_info" => {}
            "format" => {
                let e = match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Little,
                    Some("binary_big_endian") => Encoding::Big,
                    other => return Err(DecodeError::Unsupported(format!("PLY format {other:?}"))),
                };
                if words.next() != Some("1.0") {
                    return Err(DecodeError::Unsupported(format!("PLY version on header line {line_no}")));
                }
                encoding = Some(e);
            }
            "element" => {
                let (Some(name), Some(count)) = (words.next(), words.next()) else {
                    return Err(malformed(format!("PLY header line {line_no}: `element NAME COUNT` expected")));
                };
                let count = count
                    .parse::<u64>()
                    .map_err(|_| malformed(format!("PLY element {name}: count {count:?} is not a number")))?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            "property" => {
                let Some(element) = elements.last_mut() else {
                    return Err(malformed(format!("PLY header line {line_no}: property before any element")));
                };
                let words: Vec<&str> = words.collect();
                let ty = |s: &str| {
                    Scalar::parse(s)
                        .ok_or_else(|| malformed(format!("PLY header line {line_no}: unknown property type {s:?}")))
                };
                let (kind, name) = match words.as_slice() {
                    ["list", count, item, name] => (Kind::List { count: ty(count)?, item: ty(item)? }, *name),
                    [scalar, name] => (Kind::Scalar(ty(scalar)?), *name),
                    _ => return Err(malformed(format!("PLY header line {line_no}: bad property {line:?}"))),
                };
                if let Kind::List { count, .. } = kind
                    && !count.is_integer()
                {
                    return Err(malformed(format!("PLY property {name}: a list count must be an integer type")));
                }
                element.properties.push(Property { name: name.to_string(), kind });
            }
            "end_header" => break,
            other => return Err(malformed(format!("PLY header line {line_no}: unknown keyword {other:?}"))),
        }
    }
    let encoding = encoding.ok_or_else(|| malformed("PLY header has no `format` line".into()))?;
    Ok((encoding, elements, at))
}

/// Reads numbers off the body, in the file's encoding.
struct Body<'a> {
    bytes: &'a [u8],
    at: usize,
    encoding: Encoding,
}

impl Body<'_> {
    fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }

    fn next_token(&mut self) -> Option<&[u8]> {
        let b = self.bytes;
        while self.at < b.len() && b[self.at].is_ascii_whitespace() {
            self.at += 1;
        }
        let start = self.at;
        while self.at < b.len() && !b[self.at].is_ascii_whitespace() {
            self.at += 1;
        }
        (self.at > start).then(|| &b[start..self.at])
    }

    fn read(&mut self, s: Scalar, what: &dyn Fn() -> String) -> Result<f64, DecodeError> {
        if self.encoding == Encoding::Ascii {
            let token =
                self.next_token().ok_or_else(|| DecodeError::Truncated(format!("PLY body ends in {}", what())))?;
            let text = std::str::from_utf8(token).unwrap_or("");
            let v: f64 = text.parse().map_err(|_| malformed(format!("PLY {}: {text:?} is not a number", what())))?;
            if s.is_integer() && v.fract() != 0.0 {
                return Err(malformed(format!("PLY {}: {text:?} is not an integer", what())));
            }
            return Ok(v);
        }
        let n = s.size();
        if self.remaining() < n {
            return Err(DecodeError::Truncated(format!(
                "PLY body ends in {} (byte {} of {})",
                what(),
                self.at,
                self.bytes.len()
            )));
        }
        let mut raw = [0u8; 8];
        raw[..n].copy_from_slice(&self.bytes[self.at..self.at + n]);
        self.at += n;
        if self.encoding == Encoding::Big {
            raw[..n].reverse();
        }
        let r4 = [raw[0], raw[1], raw[2], raw[3]];
        Ok(match s {
            Scalar::I8 => raw[0] as i8 as f64,
            Scalar::U8 => raw[0] as f64,
            Scalar::I16 => i16::from_le_bytes([raw[0], raw[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([raw[0], raw[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes(r4) as f64,
            Scalar::U32 => u32::from_le_bytes(r4) as f64,
            Scalar::F32 => f32::from_le_bytes(r4) as f64,
            Scalar::F64 => f64::from_le_bytes(raw),
        })
    }
}

pub(super) fn decode_ply(bytes: &[u8]) -> Result<Mesh, DecodeError> {
    let (encoding, elements, start) = parse_header(bytes)?;
    let mut body = Body { bytes, at: start, encoding };
    let mut mesh = Mesh::default();
    let mut seen_vertex = false;
    let mut seen_face = false;
    let mut poly: Vec<u32> = Vec::new();
    for element in &elements {
        // Every record takes at least one byte (binary: its fixed part; ASCII: a token and a
        // separator), so a count beyond that is a truncated file, caught before any allocation.
        let min = if encoding == Encoding::Ascii { 2 } else { element.min_binary_size().max(1) } as u64;
        if element.count.saturating_mul(min) > body.remaining() as u64 + 1 {
            return Err(DecodeError::Truncated(format!(
                "PLY element {} announces {} records but only {} bytes follow",
                element.name,
                element.count,
                body.remaining()
            )));
        }
        let count = element.count as usize;
        let prop = |name: &str| element.properties.iter().position(|p| p.name == name);
        if element.name == "vertex" && !seen_vertex {
            seen_vertex = true;
            vertex_count_u32(element.count, "PLY")?;
            let axes = ["x", "y", "z"].map(prop);
            let [Some(x), Some(y), Some(z)] = axes else {
                return Err(malformed(format!(
                    "PLY element vertex has no {} property",
                    ["x", "y", "z"][axes.iter().position(Option::is_none).unwrap_or(0)]
                )));
            };
            if let Some(p) =
                [x, y, z].iter().map(|&i| &element.properties[i]).find(|p| matches!(p.kind, Kind::List { .. }))
            {
                return Err(malformed(format!("PLY vertex property {} is a list", p.name)));
            }
            mesh.vertices.reserve(count);
            let mut record = vec![0.0; element.properties.len()];
            for i in 0..count {
                for (k, p) in element.properties.iter().enumerate() {
                    let what = || format!("vertex {i} property {}", p.name);
                    record[k] = read_property(&mut body, p, &what, None)?.unwrap_or(0.0);
                }
                mesh.vertices.push([record[x], record[y], record[z]]);
            }
        } else if element.name == "face" && !seen_face {
            seen_face = true;
            let Some(list) = prop("vertex_indices").or_else(|| prop("vertex_index")) else {
                return Err(malformed("PLY element face has no vertex_indices list".into()));
            };
            if !matches!(element.properties[list].kind, Kind::List { .. }) {
                return Err(malformed("PLY face property vertex_indices is not a list".into()));
            }
            mesh.triangles.reserve(count);
            for i in 0..count {
                for (k, p) in element.properties.iter().enumerate() {
                    let what = || format!("face {i} property {}", p.name);
                    if k == list {
                        read_property(&mut body, p, &what, Some(&mut poly))?;
                        if poly.len() < 3 {
                            return Err(malformed(format!("PLY face {i} has {} vertices", poly.len())));
                        }
                        push_fan(&poly, &mut mesh.triangles);
                    } else {
                        read_property(&mut body, p, &what, None)?;
                    }
                }
            }
        } else {
            for i in 0..count {
                for p in &element.properties {
                    let what = || format!("{} {i} property {}", element.name, p.name);
                    read_property(&mut body, p, &what, None)?;
                }
            }
        }
    }
    if !seen_vertex {
        return Err(malformed("PLY file has no vertex element".into()));
    }
    Ok(mesh)
}

/// Reads one property: a scalar's value, or a list and `None`; a list's items go into `indices`
/// (checked to be vertex indices) when it is given, and are skipped otherwise.
fn read_property(
    body: &mut Body<'_>,
    p: &Property,
    what: &dyn Fn() -> String,
    mut indices: Option<&mut Vec<u32>>,
) -> Result<Option<f64>, DecodeError> {
    match p.kind {
        Kind::Scalar(s) => body.read(s, what).map(Some),
        Kind::List { count, item } => {
            let n = body.read(count, what)?;
            if !(0.0..=u32::MAX as f64).contains(&n) {
                return Err(malformed(format!("PLY {}: list length {n}", what())));
            }
            if let Some(list) = indices.as_deref_mut() {
                list.clear();
            }
            // Each item read fails at the end of the body, so a huge `n` cannot loop for long.
            for _ in 0..n as u64 {
                let v = body.read(item, what)?;
                if let Some(list) = indices.as_deref_mut() {
                    if !(v >= 0.0 && v <= u32::MAX as f64 && v.fract() == 0.0) {
                        return Err(malformed(format!("PLY {}: {v} is not a vertex index", what())));
                    }
                    list.push(v as u32);
                }
            }
            Ok(None)
        }
    }
}
