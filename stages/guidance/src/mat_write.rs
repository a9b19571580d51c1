//! A MAT v5 writer for what [`crate::mat`] reads: tests build files with it, and synthetic
//! demonstrations are written in the study's layout with it. Doubles as `miDOUBLE`, other numeric
//! classes in their own type, text as UTF-16 (`miUINT16`, as MATLAB writes it), names in the small
//! element format when they fit; each variable optionally as `miCOMPRESSED` (zlib, level 6: fixed,
//! so the same file gives the same bytes).

use std::io::Write;

use crate::mat::{MatArray, MatFile, MatValue, NumericClass};

fn tag(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    if data.len() <= 4 && ty != 14 {
        out.extend_from_slice(&(((data.len() as u32) << 16) | ty).to_le_bytes());
        let mut d = [0u8; 4];
        d[..data.len()].copy_from_slice(data);
        out.extend_from_slice(&d);
        return;
    }
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    while !out.len().is_multiple_of(8) {
        out.push(0);
    }
}

/// The characters of a char array's text in the file's column-major order. The reader gives a
/// matrix of `rows` > 1 rows as its rows joined by `\n`: where `text` is exactly that (`rows` rows of
/// equal length, a `\n` after each but the last, whatever the rows hold, `\n` included), the rows
/// are interleaved; any other text (one row, or rows that are not equal) is written in order, as the
/// reader took it. So what the reader gives, this writes back unchanged.
fn char_matrix_order(text: &str, rows: usize) -> Vec<char> {
    let chars: Vec<char> = text.chars().collect();
    if rows > 1 && (chars.len() + 1).is_multiple_of(rows) {
        let cols = (chars.len() + 1) / rows - 1;
        let joined = (1..rows).all(|r| chars[r * (cols + 1) - 1] == '\n');
        if joined {
            return (0..cols)
                .flat_map(|c| (0..rows).map(move |r| (r, c)))
                .map(|(r, c)| chars[r * (cols + 1) + c])
                .collect();
        }
    }
    chars
}

fn matrix(a: &MatArray) -> Vec<u8> {
    let mut body = Vec::new();
    let (class, flags_extra) = match &a.value {
        MatValue::Empty => return Vec::new(),
        MatValue::Cell(_) => (1u32, 0u32),
        MatValue::Char(_) => (4, 0),
        MatValue::Numeric { class, logical, .. } => (class.class_id() as u32, if *logical { 0x200 } else { 0 }),
    };
    let mut flags = (class | flags_extra).to_le_bytes().to_vec();
    flags.extend_from_slice(&[0; 4]);
    // Array flags are always written in full (8 + 8 bytes), as MATLAB does.
    body.extend_from_slice(&6u32.to_le_bytes());
    body.extend_from_slice(&8u32.to_le_bytes());
    body.extend_from_slice(&flags);
    let dims: Vec<u8> = a.dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect();
    tag(&mut body, 5, &dims);
    tag(&mut body, 1, a.name.as_bytes());
    match &a.value {
        MatValue::Cell(cells) => {
            for c in cells {
                tag(&mut body, 14, &matrix(c));
            }
        }
        MatValue::Char(s) => {
            let mut units = Vec::new();
            for c in char_matrix_order(s, a.dims.first().copied().unwrap_or(1)) {
                for u in c.encode_utf16(&mut [0; 2]) {
                    units.extend_from_slice(&u.to_le_bytes());
                }
            }
            tag(&mut body, 4, &units);
        }
        MatValue::Numeric { class, real, .. } => {
            let (ty, bytes): (u32, Vec<u8>) = match class {
                NumericClass::Double => (9, real.iter().flat_map(|v| v.to_le_bytes()).collect()),
                NumericClass::Single => (7, real.iter().flat_map(|v| (*v as f32).to_le_bytes()).collect()),
                NumericClass::Int8 => (1, real.iter().map(|v| *v as i8 as u8).collect()),
                NumericClass::Uint8 => (2, real.iter().map(|v| *v as u8).collect()),
                NumericClass::Int16 => (3, real.iter().flat_map(|v| (*v as i16).to_le_bytes()).collect()),
                NumericClass::Uint16 => (4, real.iter().flat_map(|v| (*v as u16).to_le_bytes()).collect()),
                NumericClass::Int32 => (5, real.iter().flat_map(|v| (*v as i32).to_le_bytes()).collect()),
                NumericClass::Uint32 => (6, real.iter().flat_map(|v| (*v as u32).to_le_bytes()).collect()),
                NumericClass::Int64 => (12, real.iter().flat_map(|v| (*v as i64).to_le_bytes()).collect()),
                NumericClass::Uint64 => (13, real.iter().flat_map(|v| (*v as u64).to_le_bytes()).collect()),
            };
            tag(&mut body, ty, &bytes);
        }
        MatValue::Empty => {}
    }
    body
}

/// The file's bytes; each variable compressed when `compress`.
pub fn encode(file: &MatFile, compress: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut header = file.header.as_bytes().to_vec();
    header.resize(116, b' ');
    out.extend_from_slice(&header);
    out.extend_from_slice(&[0; 8]);
    out.extend_from_slice(&0x0100u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    for v in &file.variables {
        let mut element = Vec::new();
        tag(&mut element, 14, &matrix(v));
        if compress {
            let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::new(6));
            // Writing into a Vec cannot fail.
            let _ = z.write_all(&element);
            let packed = z.finish().unwrap_or_default();
            out.extend_from_slice(&15u32.to_le_bytes());
            out.extend_from_slice(&(packed.len() as u32).to_le_bytes());
            out.extend_from_slice(&packed);
        } else {
            out.extend_from_slice(&element);
        }
    }
    out
}
