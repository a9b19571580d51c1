//! A sans-io reader for MATLAB Level 5 MAT-files (v5/v7, not the HDF5-based v7.3): enough for the
//! camera-guidance study's files and what `scipy.io.savemat` writes for them.
//!
//! [`parse`] is a pure function over bytes; [`read_mat`] only reads the file. Supported: little-endian
//! files; `miMATRIX` elements of class cell, char (UTF-8, UTF-16/`miUINT16`, UTF-32 data) and every
//! real numeric class (double, single, int8…uint64; data stored in any numeric type, as MATLAB does
//! when it narrows integral doubles), logical flags, empty matrices; the small data element format;
//! `miCOMPRESSED` (zlib) variables. Refused with [`MatError::Unsupported`]: big-endian files,
//! complex, sparse, struct and object arrays.
//!
//! Never panics: every length read from the file is checked against the bytes left before anything
//! is allocated or indexed, counts are multiplied with overflow checks, cells nest at most
//! [`MAX_DEPTH`] deep, and a compressed variable inflates to at most [`MAX_INFLATED`] bytes.
//! Arrays are column-major, as in the file.

use std::io::Read;
use std::path::Path;

use serde::Serialize;

/// Deepest nesting of cells accepted.
pub const MAX_DEPTH: usize = 16;
/// Largest inflated size of one compressed variable (bytes).
pub const MAX_INFLATED: u64 = 1 << 30;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

/// Why bytes are not a MAT-file this reader takes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MatError {
    /// The bytes end before what a tag or header announces.
    #[error("truncated: {0}")]
    Truncated(String),
    /// The bytes break the format's rules.
    #[error("malformed: {0}")]
    Malformed(String),
    /// A valid file that uses something this reader does not handle.
    #[error("unsupported: {0}")]
    Unsupported(String),
    #[error("{file}: {problem}")]
    File { file: std::path::PathBuf, problem: String },
}

/// The numeric classes (MATLAB's `mxDOUBLE_CLASS` …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NumericClass {
    Double,
    Single,
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Int64,
    Uint64,
}

impl NumericClass {
    fn from_class(c: u8) -> Option<NumericClass> {
        use NumericClass::*;
        Some(match c {
            6 => Double,
            7 => Single,
            8 => Int8,
            9 => Uint8,
            10 => Int16,
            11 => Uint16,
            12 => Int32,
            13 => Uint32,
            14 => Int64,
            15 => Uint64,
            _ => return None,
        })
    }

    /// MATLAB's class number.
    pub fn class_id(self) -> u8 {
        self as u8 + 6
    }
}

/// A value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MatValue {
    /// Real numbers, column-major, as `f64` (exact for every class but 64-bit integers past 2⁵³).
    Numeric { class: NumericClass, logical: bool, real: Vec<f64> },
    /// Text; rows of a multi-row char array are joined with `\n`.
    Char(String),
    /// Cells, column-major.
    Cell(Vec<MatArray>),
    /// A zero-length `miMATRIX` (MATLAB writes `[]` in a cell so).
    Empty,
}

/// A named array (the name is empty inside cells).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MatArray {
    pub name: String,
    pub dims: Vec<usize>,
    pub value: MatValue,
}

impl MatArray {
    /// Cell `(row, col)` of a 2-D cell array.
    pub fn cell(&self, row: usize, col: usize) -> Option<&MatArray> {
        match (&self.value, self.dims.as_slice()) {
            (MatValue::Cell(c), [rows, cols]) if row < *rows && col < *cols => c.get(row + col * rows),
            _ => None,
        }
    }
}

/// A parsed file: the header's text and the variables in file order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MatFile {
    pub header: String,
    pub variables: Vec<MatArray>,
}

impl MatFile {
    pub fn variable(&self, name: &str) -> Option<&MatArray> {
        self.variables.iter().find(|v| v.name == name)
    }
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    b.get(at..at.checked_add(4)?).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// One data element: its type, its data, and where the next one starts.
struct Element<'a> {
    ty: u32,
    data: &'a [u8],
    next: usize,
}

fn element<'a>(b: &'a [u8], at: usize, what: &str) -> Result<Element<'a>, MatError> {
    let w0 = u32_at(b, at).ok_or_else(|| MatError::Truncated(format!("{what}: tag at byte {at} past the end")))?;
    if w0 >> 16 != 0 {
        // Small data element: 2 bytes count, 2 bytes type, up to 4 bytes of data in the same 8.
        let (n, ty) = ((w0 >> 16) as usize, w0 & 0xffff);
        if n > 4 {
            return Err(MatError::Malformed(format!(
                "{what}: small element at byte {at} claims {n} bytes (at most 4)"
            )));
        }
        let data = b
            .get(at + 4..at + 4 + n)
            .ok_or_else(|| MatError::Truncated(format!("{what}: small element at byte {at}")))?;
        return Ok(Element { ty, data, next: (at + 8).min(b.len()) });
    }
    let n = u32_at(b, at + 4).ok_or_else(|| MatError::Truncated(format!("{what}: tag at byte {at} past the end")))?
        as usize;
    let start = at + 8;
    let left = b.len().saturating_sub(start);
    if n > left {
        return Err(MatError::Truncated(format!("{what}: element at byte {at} claims {n} bytes, {left} left")));
    }
    let end = start + n;
    // Elements are padded to 8 bytes, except compressed ones; a last element may lack its padding.
    let next = if w0 == MI_COMPRESSED { end } else { (end + (8 - end % 8) % 8).min(b.len()) };
    Ok(Element { ty: w0, data: &b[start..end], next })
}

fn type_size(ty: u32) -> Option<usize> {
    Some(match ty {
        MI_INT8 | MI_UINT8 | MI_UTF8 => 1,
        MI_INT16 | MI_UINT16 | MI_UTF16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE | MI_UTF32 => 4,
        MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
        _ => return None,
    })
}

/// Numeric data of any numeric type as `f64`.
fn numbers(e: &Element, what: &str) -> Result<Vec<f64>, MatError> {
    let size = type_size(e.ty)
        .filter(|_| !matches!(e.ty, MI_UTF8 | MI_UTF16 | MI_UTF32))
        .ok_or_else(|| MatError::Malformed(format!("{what}: data type {} is not numeric", e.ty)))?;
    if !e.data.len().is_multiple_of(size) {
        return Err(MatError::Malformed(format!("{what}: {} bytes are not whole values of {size}", e.data.len())));
    }
    let c = e.data.chunks_exact(size);
    Ok(match e.ty {
        MI_INT8 => c.map(|v| v[0] as i8 as f64).collect(),
        MI_UINT8 => c.map(|v| v[0] as f64).collect(),
        MI_INT16 => c.map(|v| i16::from_le_bytes([v[0], v[1]]) as f64).collect(),
        MI_UINT16 => c.map(|v| u16::from_le_bytes([v[0], v[1]]) as f64).collect(),
        MI_INT32 => c.map(|v| i32::from_le_bytes([v[0], v[1], v[2], v[3]]) as f64).collect(),
        MI_UINT32 => c.map(|v| u32::from_le_bytes([v[0], v[1], v[2], v[3]]) as f64).collect(),
        MI_SINGLE => c.map(|v| f32::from_le_bytes([v[0], v[1], v[2], v[3]]) as f64).collect(),
        MI_INT64 => c.map(|v| i64::from_le_bytes(v.try_into().unwrap_or([0; 8])) as f64).collect(),
        MI_UINT64 => c.map(|v| u64::from_le_bytes(v.try_into().unwrap_or([0; 8])) as f64).collect(),
        _ => c.map(|v| f64::from_le_bytes(v.try_into().unwrap_or([0; 8]))).collect(),
    })
}

/// A stored value converted to the array's class as MATLAB converts: integers round half away from
/// zero and saturate at the type's range, NaN becomes 0; `single` keeps single precision.
fn in_class(class: NumericClass, v: f64) -> f64 {
    use NumericClass::*;
    let r = v.round();
    match class {
        Double => v,
        Single => v as f32 as f64,
        Int8 => r as i8 as f64,
        Uint8 => r as u8 as f64,
        Int16 => r as i16 as f64,
        Uint16 => r as u16 as f64,
        Int32 => r as i32 as f64,
        Uint32 => r as u32 as f64,
        Int64 => r as i64 as f64,
        Uint64 => r as u64 as f64,
    }
}

/// Column-major char codes → text, rows joined with `\n`.
fn text(e: &Element, dims: &[usize], what: &str) -> Result<String, MatError> {
    let chars: Vec<char> = match e.ty {
        MI_UTF8 | MI_UINT8 | MI_INT8 => String::from_utf8_lossy(e.data).chars().collect(),
        MI_UTF16 | MI_UINT16 => {
            let units: Vec<u16> = e.data.chunks_exact(2).map(|v| u16::from_le_bytes([v[0], v[1]])).collect();
            char::decode_utf16(units).map(|c| c.unwrap_or(char::REPLACEMENT_CHARACTER)).collect()
        }
        MI_UTF32 | MI_UINT32 | MI_INT32 => e
            .data
            .chunks_exact(4)
            .map(|v| {
                char::from_u32(u32::from_le_bytes([v[0], v[1], v[2], v[3]])).unwrap_or(char::REPLACEMENT_CHARACTER)
            })
            .collect(),
        t => return Err(MatError::Malformed(format!("{what}: char data of type {t}"))),
    };
    let rows = dims.first().copied().unwrap_or(1);
    // No characters: the empty text, whatever the rows (a fuzz finding: 184 million rows of nothing
    // were 184 million empty lines, 4.4 GB, from a file of a few hundred bytes).
    if rows <= 1 || chars.is_empty() || !chars.len().is_multiple_of(rows) {
        return Ok(chars.into_iter().collect());
    }
    let cols = chars.len() / rows;
    let lines: Vec<String> = (0..rows).map(|r| (0..cols).map(|c| chars[r + c * rows]).collect()).collect();
    Ok(lines.join("\n"))
}

fn matrix(b: &[u8], depth: usize, what: &str) -> Result<MatArray, MatError> {
    if b.is_empty() {
        return Ok(MatArray { name: String::new(), dims: vec![0, 0], value: MatValue::Empty });
    }
    if depth > MAX_DEPTH {
        return Err(MatError::Unsupported(format!("{what}: cells nested deeper than {MAX_DEPTH}")));
    }
    let flags = element(b, 0, what)?;
    if flags.ty != MI_UINT32 || flags.data.len() != 8 {
        return Err(MatError::Malformed(format!("{what}: array flags are not 8 bytes of miUINT32")));
    }
    let f = u32_at(flags.data, 0).unwrap_or(0);
    let (class, complex, logical) = ((f & 0xff) as u8, f & 0x800 != 0, f & 0x200 != 0);
    let dims_e = element(b, flags.next, what)?;
    if dims_e.ty != MI_INT32 || dims_e.data.len() % 4 != 0 || dims_e.data.len() < 8 {
        return Err(MatError::Malformed(format!("{what}: dimensions are not at least two miINT32")));
    }
    let mut dims = Vec::with_capacity(dims_e.data.len() / 4);
    let mut count: usize = 1;
    for v in dims_e.data.chunks_exact(4) {
        let d = i32::from_le_bytes([v[0], v[1], v[2], v[3]]);
        let d = usize::try_from(d).map_err(|_| MatError::Malformed(format!("{what}: negative dimension {d}")))?;
        count = count.checked_mul(d).ok_or_else(|| MatError::Malformed(format!("{what}: dimensions overflow")))?;
        dims.push(d);
    }
    let name_e = element(b, dims_e.next, what)?;
    if name_e.ty != MI_INT8 && name_e.ty != MI_UINT8 {
        return Err(MatError::Malformed(format!("{what}: array name is not miINT8")));
    }
    let name = String::from_utf8_lossy(name_e.data).into_owned();
    let what = if name.is_empty() { what.to_string() } else { format!("{what} '{name}'") };
    let mut at = name_e.next;
    let value = match class {
        1 => {
            // Each cell is a whole element (≥ 8 bytes): a count the bytes cannot hold is refused
            // before anything is allocated.
            let left = b.len().saturating_sub(at);
            if count > left / 8 {
                return Err(MatError::Truncated(format!("{what}: {count} cells cannot fit in {left} bytes")));
            }
            let mut cells = Vec::with_capacity(count);
            for i in 0..count {
                let cw = format!("{what} cell {i}");
                let e = element(b, at, &cw)?;
                if e.ty != MI_MATRIX {
                    return Err(MatError::Malformed(format!("{cw}: type {} is not miMATRIX", e.ty)));
                }
                cells.push(matrix(e.data, depth + 1, &cw)?);
                at = e.next;
            }
            MatValue::Cell(cells)
        }
        4 => {
            if count == 0 && at >= b.len() {
                MatValue::Char(String::new())
            } else {
                MatValue::Char(text(&element(b, at, &what)?, &dims, &what)?)
            }
        }
        c => {
            let Some(nc) = NumericClass::from_class(c) else {
                let kind = match c {
                    2 => "struct arrays",
                    3 => "object arrays",
                    5 => "sparse arrays",
                    _ => "this array class",
                };
                return Err(MatError::Unsupported(format!("{what}: {kind} (class {c})")));
            };
            if complex {
                return Err(MatError::Unsupported(format!("{what}: complex numbers")));
            }
            let real = if count == 0 && at >= b.len() { Vec::new() } else { numbers(&element(b, at, &what)?, &what)? };
            if real.len() != count {
                return Err(MatError::Malformed(format!("{what}: {} values for dimensions {dims:?}", real.len())));
            }
            // A value already of the class is left as it is; others (doubles with fractions in a
            // uint32 array, say) are what MATLAB would hold.
            let real =
                if nc == NumericClass::Double { real } else { real.into_iter().map(|v| in_class(nc, v)).collect() };
            MatValue::Numeric { class: nc, logical, real }
        }
    };
    Ok(MatArray { name, dims, value })
}

/// Parses a whole MAT v5 file (see the module documentation).
pub fn parse(bytes: &[u8]) -> Result<MatFile, MatError> {
    if bytes.len() < 128 {
        return Err(MatError::Truncated(format!("{} bytes, shorter than the 128-byte header", bytes.len())));
    }
    match &bytes[126..128] {
        b"IM" => {}
        b"MI" => return Err(MatError::Unsupported("big-endian MAT-file".into())),
        _ => {
            return Err(MatError::Malformed(
                "no MAT v5 endian indicator at byte 126 (HDF5-based v7.3 files are not read)".into(),
            ));
        }
    }
    let header = String::from_utf8_lossy(&bytes[..116]).trim_end_matches([' ', '\0']).to_string();
    let mut variables = Vec::new();
    let mut at = 128;
    while at < bytes.len() {
        let what = format!("variable {} at byte {at}", variables.len());
        let e = element(bytes, at, &what)?;
        let var = match e.ty {
            MI_MATRIX => matrix(e.data, 0, &what)?,
            MI_COMPRESSED => {
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(e.data)
                    .take(MAX_INFLATED + 1)
                    .read_to_end(&mut inflated)
                    .map_err(|err| MatError::Malformed(format!("{what}: zlib: {err}")))?;
                if inflated.len() as u64 > MAX_INFLATED {
                    return Err(MatError::Unsupported(format!("{what}: inflates past {MAX_INFLATED} bytes")));
                }
                let inner = element(&inflated, 0, &what)?;
                if inner.ty != MI_MATRIX {
                    return Err(MatError::Malformed(format!("{what}: compressed type {} is not miMATRIX", inner.ty)));
                }
                matrix(inner.data, 0, &what)?
            }
            t => return Err(MatError::Unsupported(format!("{what}: top-level element of type {t}"))),
        };
        variables.push(var);
        at = e.next;
    }
    Ok(MatFile { header, variables })
}

/// Reads and parses a MAT-file.
pub fn read_mat(path: &Path) -> Result<MatFile, MatError> {
    let bytes = std::fs::read(path).map_err(|e| MatError::File { file: path.to_path_buf(), problem: e.to_string() })?;
    parse(&bytes).map_err(|e| MatError::File { file: path.to_path_buf(), problem: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mat_write::encode;
    use proptest::prelude::*;

    fn sample() -> MatFile {
        let num = |class, real: Vec<f64>, dims: Vec<usize>| MatArray {
            name: String::new(),
            dims,
            value: MatValue::Numeric { class, logical: false, real },
        };
        let chr = |s: &str| MatArray {
            name: String::new(),
            dims: vec![1, s.chars().count()],
            value: MatValue::Char(s.into()),
        };
        let cells = vec![
            chr("Variable"),
            chr("leftTool position"),
            chr("Data"),
            num(NumericClass::Double, vec![0.5, -1.25, 3.0, 4.0, 5.0, 6.0], vec![2, 3]),
            chr("Description"),
            num(NumericClass::Uint8, vec![0.0, 1.0, 1.0], vec![1, 3]),
            MatArray { name: String::new(), dims: vec![0, 0], value: MatValue::Empty },
            chr("µm — ü"),
        ];
        MatFile {
            header: "MATLAB 5.0 MAT-file, surgforge test".into(),
            variables: vec![MatArray { name: "data".into(), dims: vec![2, 4], value: MatValue::Cell(cells) }],
        }
    }

    #[test]
    fn round_trips_plain_and_compressed() {
        for compress in [false, true] {
            let bytes = encode(&sample(), compress);
            let back = parse(&bytes).expect("parse");
            assert_eq!(back, sample(), "compress {compress}");
            let data = back.variable("data").expect("data");
            assert_eq!(data.cell(1, 1), Some(&sample().variables[0].value_cells()[3]));
        }
    }

    #[test]
    fn char_arrays_round_trip_whatever_their_text_holds() {
        // A fuzz finding: a one-row text holding a newline was written as two rows. Rows joined by the
        // reader (equal length, one `\n` between) are interleaved again, anything else kept in order.
        let cases: [(&str, Vec<usize>); 7] = [
            ("\0\0\0\0\0\0\ntton", vec![1, 11]),
            ("ab\ncd", vec![2, 2]),
            ("a\nb\nc\n\nd\ne", vec![3, 3]),
            ("abc", vec![2, 2]),
            ("\n\n", vec![3, 0]),
            ("", vec![184_549_376, 0]),
            ("x\ny\nz", vec![2, 3]),
        ];
        for (text, dims) in cases {
            let file = MatFile {
                header: "MATLAB 5.0 MAT-file".into(),
                variables: vec![MatArray { name: "t".into(), dims: dims.clone(), value: MatValue::Char(text.into()) }],
            };
            for compress in [false, true] {
                let back = parse(&encode(&file, compress)).expect("parse");
                let again = parse(&encode(&back, compress)).expect("parse");
                assert_eq!(again, back, "{text:?} {dims:?}");
                if dims[0] == 1 || text == "ab\ncd" || text == "a\nb\nc\n\nd\ne" {
                    assert_eq!(back.variables[0].value, MatValue::Char(text.into()), "{text:?} {dims:?}");
                }
            }
        }
        // The column-major order of a 2×2 matrix in the file: a, c, b, d.
        let file = MatFile {
            header: "MATLAB 5.0 MAT-file".into(),
            variables: vec![MatArray { name: "t".into(), dims: vec![2, 2], value: MatValue::Char("ab\ncd".into()) }],
        };
        let bytes = encode(&file, false);
        let units: Vec<u8> = "acbd".encode_utf16().flat_map(|u| u.to_le_bytes()).collect();
        assert!(bytes.windows(units.len()).any(|w| w == units.as_slice()));
    }

    #[test]
    fn values_stored_in_another_type_take_the_arrays_class() {
        // A fuzz finding: a uint32 array whose data are doubles with fractions kept the fractions, so
        // it did not survive a write (which stores uint32). MATLAB rounds half away from zero,
        // saturates and makes NaN 0; single keeps single precision.
        let stored = vec![0.5, -0.5, 1.5, 2.49, -3.7, f64::NAN, 1e12, -1.0, 0.1];
        let file = MatFile {
            header: "MATLAB 5.0 MAT-file".into(),
            variables: vec![MatArray {
                name: "v".into(),
                dims: vec![1, stored.len()],
                value: MatValue::Numeric { class: NumericClass::Double, logical: false, real: stored },
            }],
        };
        let bytes = encode(&file, false);
        let cases: [(u8, NumericClass, Vec<f64>); 3] = [
            (13, NumericClass::Uint32, vec![1.0, 0.0, 2.0, 2.0, 0.0, 0.0, 4294967295.0, 0.0, 0.0]),
            (8, NumericClass::Int8, vec![1.0, -1.0, 2.0, 2.0, -4.0, 0.0, 127.0, -1.0, 0.0]),
            (
                7,
                NumericClass::Single,
                vec![0.5, -0.5, 1.5, 2.49f32 as f64, -3.7f32 as f64, f64::NAN, 1e12f32 as f64, -1.0, 0.1f32 as f64],
            ),
        ];
        for (class_byte, class, want) in cases {
            let mut b = bytes.clone();
            b[128 + 16] = class_byte;
            let back = parse(&b).expect("parse");
            let MatValue::Numeric { class: got_class, real, .. } = &back.variables[0].value else {
                panic!("not numeric: {:?}", back.variables[0].value)
            };
            assert_eq!(*got_class, class);
            assert_eq!(format!("{real:?}"), format!("{want:?}"), "{class:?}");
            for compress in [false, true] {
                assert_eq!(format!("{:?}", parse(&encode(&back, compress)).expect("again")), format!("{back:?}"));
            }
        }
    }

    #[test]
    fn refuses_broken_files_clearly() {
        let good = encode(&sample(), false);
        assert!(matches!(parse(&good[..100]), Err(MatError::Truncated(_))));
        let e = parse(&good[..good.len() - 20]).unwrap_err();
        assert!(matches!(e, MatError::Truncated(_)), "{e}");
        assert!(e.to_string().contains("variable 0"), "{e}");
        let mut be = good.clone();
        be[126..128].copy_from_slice(b"MI");
        assert!(matches!(parse(&be), Err(MatError::Unsupported(_))));
        let mut bad_class = good.clone();
        bad_class[128 + 16] = 2; // the variable's class byte → struct
        assert!(parse(&bad_class).unwrap_err().to_string().contains("struct"));
        let gz = encode(&sample(), true);
        let mut bad_zlib = gz.clone();
        let mid = 128 + 8 + (gz.len() - 136) / 2;
        bad_zlib[mid] ^= 0xff;
        assert!(parse(&bad_zlib).is_err());
    }

    #[test]
    fn lying_lengths_are_errors_not_allocations() {
        let good = encode(&sample(), false);
        let with = |at: usize, v: &[u8]| {
            let mut b = good.clone();
            b[at..at + v.len()].copy_from_slice(v);
            b
        };
        // The variable's element, then one inside it, claiming 4 GiB.
        let e = parse(&with(132, &u32::MAX.to_le_bytes())).unwrap_err();
        let left = good.len() - 136;
        assert_eq!(
            e,
            MatError::Truncated(format!(
                "variable 0 at byte 128: element at byte 128 claims 4294967295 bytes, {left} left"
            ))
        );
        assert!(matches!(parse(&with(156, &u32::MAX.to_le_bytes())), Err(MatError::Truncated(_))));
        // Dimensions of 2³¹-1 × 2³¹-1 cells.
        let huge = [i32::MAX.to_le_bytes(), i32::MAX.to_le_bytes()].concat();
        let e = parse(&with(160, &huge)).unwrap_err();
        assert!(matches!(&e, MatError::Truncated(m) if m.contains("4611686014132420609 cells cannot fit")), "{e}");
        // A compressed variable claiming 4 GiB of zlib data.
        let gz = encode(&sample(), true);
        let mut lie = gz.clone();
        lie[132..136].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(parse(&lie), Err(MatError::Truncated(_))));
    }

    impl MatArray {
        fn value_cells(&self) -> &[MatArray] {
            match &self.value {
                MatValue::Cell(c) => c,
                _ => &[],
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn never_panics_on_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = parse(&bytes);
            let mut with_header = encode(&sample(), false)[..128].to_vec();
            with_header.extend_from_slice(&bytes);
            let _ = parse(&with_header);
        }

        #[test]
        fn never_panics_on_mutated_files(compress in any::<bool>(), edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
            let mut b = encode(&sample(), compress);
            for (at, v) in edits {
                let i = at % b.len();
                b[i] = v;
            }
            let keep = b.len() - cut % 16;
            let _ = parse(&b[..keep]);
        }
    }
}
