//! The NIfTI-1 header as stored: a pure parser over bytes and a serializer, no I/O.

use crate::volume::Affine;
use serde::Serialize;

/// Bytes in a NIfTI-1 header.
pub const HEADER_LEN: usize = 348;

/// NIfTI datatype codes this reader understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DataType {
    U8,
    I8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl DataType {
    pub fn from_code(code: i16) -> Option<Self> {
        Some(match code {
            2 => DataType::U8,
            256 => DataType::I8,
            4 => DataType::I16,
            512 => DataType::U16,
            8 => DataType::I32,
            768 => DataType::U32,
            1024 => DataType::I64,
            1280 => DataType::U64,
            16 => DataType::F32,
            64 => DataType::F64,
            _ => return None,
        })
    }

    pub fn code(self) -> i16 {
        match self {
            DataType::U8 => 2,
            DataType::I8 => 256,
            DataType::I16 => 4,
            DataType::U16 => 512,
            DataType::I32 => 8,
            DataType::U32 => 768,
            DataType::I64 => 1024,
            DataType::U64 => 1280,
            DataType::F32 => 16,
            DataType::F64 => 64,
        }
    }

    /// Bytes per voxel.
    pub fn size(self) -> usize {
        match self {
            DataType::U8 | DataType::I8 => 1,
            DataType::I16 | DataType::U16 => 2,
            DataType::I32 | DataType::U32 | DataType::F32 => 4,
            DataType::I64 | DataType::U64 | DataType::F64 => 8,
        }
    }

    /// numpy's name for the type, as nibabel reports it.
    pub fn numpy_name(self) -> &'static str {
        match self {
            DataType::U8 => "uint8",
            DataType::I8 => "int8",
            DataType::I16 => "int16",
            DataType::U16 => "uint16",
            DataType::I32 => "int32",
            DataType::U32 => "uint32",
            DataType::I64 => "int64",
            DataType::U64 => "uint64",
            DataType::F32 => "float32",
            DataType::F64 => "float64",
        }
    }
}

/// The fields of a NIfTI-1 header that this project reads or writes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NiftiHeader {
    /// Whether the file was written big-endian.
    pub big_endian: bool,
    /// `dim[0..8]` as stored.
    pub dim: [i16; 8],
    pub datatype: DataType,
    pub bitpix: i16,
    /// `pixdim[0..8]`; `pixdim[0]` is qfac.
    pub pixdim: [f32; 8],
    pub vox_offset: f32,
    pub scl_slope: f32,
    pub scl_inter: f32,
    pub xyzt_units: u8,
    pub descrip: String,
    pub qform_code: i16,
    pub sform_code: i16,
    pub quatern: [f32; 3],
    pub qoffset: [f32; 3],
    pub srow: [[f32; 4]; 3],
    /// `ni1` (header and data in separate files) or `n+1` (one file).
    pub magic: String,
}

/// What is wrong with a header, without the file name (the caller adds it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeaderError {
    #[error("file is {0} bytes, shorter than the 348-byte NIfTI-1 header")]
    Short(usize),
    #[error("sizeof_hdr is {0} in either byte order, not 348: not a NIfTI-1 file")]
    SizeofHdr(i32),
    #[error("bad magic {0:?}: expected \"n+1\" or \"ni1\"")]
    Magic(String),
    #[error("dim[0] = {0}: must be 1..=7")]
    Rank(i16),
    #[error("dim[{0}] = {1}: dimensions must be positive")]
    Dim(usize, i16),
    #[error("unsupported datatype code {0}")]
    DataType(i16),
    #[error("vox_offset {0} is not a valid data offset (must be at least 348 for a single file)")]
    VoxOffset(f32),
}

struct Reader<'a> {
    bytes: &'a [u8],
    big: bool,
}

impl Reader<'_> {
    fn i16(&self, at: usize) -> i16 {
        let b = [self.bytes[at], self.bytes[at + 1]];
        if self.big { i16::from_be_bytes(b) } else { i16::from_le_bytes(b) }
    }
    fn f32(&self, at: usize) -> f32 {
        let b: [u8; 4] = self.bytes[at..at + 4].try_into().expect("4-byte slice");
        if self.big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
    }
    fn text(&self, at: usize, len: usize) -> String {
        let raw = &self.bytes[at..at + len];
        let end = raw.iter().position(|&b| b == 0).unwrap_or(len);
        String::from_utf8_lossy(&raw[..end]).into_owned()
    }
}

impl NiftiHeader {
    /// Parses the first 348 bytes of `bytes`.
    pub fn parse(bytes: &[u8]) -> Result<Self, HeaderError> {
        if bytes.len() < HEADER_LEN {
            return Err(HeaderError::Short(bytes.len()));
        }
        let le = i32::from_le_bytes(bytes[0..4].try_into().expect("4-byte slice"));
        let big = match le {
            348 => false,
            _ if i32::from_be_bytes(bytes[0..4].try_into().expect("4-byte slice")) == 348 => true,
            other => return Err(HeaderError::SizeofHdr(other)),
        };
        let r = Reader { bytes, big };
        let magic = r.text(344, 4);
        if magic != "n+1" && magic != "ni1" {
            return Err(HeaderError::Magic(magic));
        }
        let mut dim = [0i16; 8];
        for (n, d) in dim.iter_mut().enumerate() {
            *d = r.i16(40 + 2 * n);
        }
        if !(1..=7).contains(&dim[0]) {
            return Err(HeaderError::Rank(dim[0]));
        }
        for n in 1..=dim[0] as usize {
            if dim[n] <= 0 {
                return Err(HeaderError::Dim(n, dim[n]));
            }
        }
        let code = r.i16(70);
        let datatype = DataType::from_code(code).ok_or(HeaderError::DataType(code))?;
        let mut pixdim = [0f32; 8];
        for (n, p) in pixdim.iter_mut().enumerate() {
            *p = r.f32(76 + 4 * n);
        }
        let vox_offset = r.f32(108);
        if magic == "n+1" && !(vox_offset.is_finite() && vox_offset >= HEADER_LEN as f32) {
            return Err(HeaderError::VoxOffset(vox_offset));
        }
        let mut srow = [[0f32; 4]; 3];
        for (row, out) in srow.iter_mut().enumerate() {
            for (c, v) in out.iter_mut().enumerate() {
                *v = r.f32(280 + 16 * row + 4 * c);
            }
        }
        Ok(NiftiHeader {
            big_endian: big,
            dim,
            datatype,
            bitpix: r.i16(72),
            pixdim,
            vox_offset,
            scl_slope: r.f32(112),
            scl_inter: r.f32(116),
            xyzt_units: bytes[123],
            descrip: r.text(148, 80),
            qform_code: r.i16(252),
            sform_code: r.i16(254),
            quatern: [r.f32(256), r.f32(260), r.f32(264)],
            qoffset: [r.f32(268), r.f32(272), r.f32(276)],
            srow,
            magic,
        })
    }

    /// A little-endian single-file header for a 3D volume of `dims` voxels.
    pub fn for_volume(dims: [usize; 3], datatype: DataType, affine: &Affine) -> Self {
        let spacing = crate::volume::spacing_of(affine);
        let (qform_code, quatern, qfac) = match qform_of(affine) {
            Some((q, qfac)) => (1, q, qfac),
            None => (0, [0.0; 3], 1.0),
        };
        let mut srow = [[0f32; 4]; 3];
        for (r, row) in srow.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = affine[r][c] as f32;
            }
        }
        NiftiHeader {
            big_endian: false,
            dim: [3, dims[0] as i16, dims[1] as i16, dims[2] as i16, 1, 1, 1, 1],
            datatype,
            bitpix: (datatype.size() * 8) as i16,
            pixdim: [qfac, spacing[0] as f32, spacing[1] as f32, spacing[2] as f32, 1.0, 1.0, 1.0, 1.0],
            vox_offset: 352.0,
            scl_slope: 1.0,
            scl_inter: 0.0,
            xyzt_units: 2, // millimetres
            descrip: "surgforge".to_string(),
            qform_code,
            sform_code: 1,
            quatern,
            qoffset: [affine[0][3] as f32, affine[1][3] as f32, affine[2][3] as f32],
            srow,
            magic: "n+1".to_string(),
        }
    }

    /// The 348 header bytes followed by the 4-byte empty extension flag (352 bytes), little-endian.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = vec![0u8; 352];
        let put_i16 = |b: &mut [u8], at: usize, v: i16| b[at..at + 2].copy_from_slice(&v.to_le_bytes());
        let put_f32 = |b: &mut [u8], at: usize, v: f32| b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        b[0..4].copy_from_slice(&348i32.to_le_bytes());
        b[38] = b'r'; // regular, as nibabel writes
        for (n, d) in self.dim.iter().enumerate() {
            put_i16(&mut b, 40 + 2 * n, *d);
        }
        put_i16(&mut b, 70, self.datatype.code());
        put_i16(&mut b, 72, self.bitpix);
        for (n, p) in self.pixdim.iter().enumerate() {
            put_f32(&mut b, 76 + 4 * n, *p);
        }
        put_f32(&mut b, 108, self.vox_offset);
        put_f32(&mut b, 112, self.scl_slope);
        put_f32(&mut b, 116, self.scl_inter);
        b[123] = self.xyzt_units;
        let d = self.descrip.as_bytes();
        let n = d.len().min(79);
        b[148..148 + n].copy_from_slice(&d[..n]);
        put_i16(&mut b, 252, self.qform_code);
        put_i16(&mut b, 254, self.sform_code);
        for (n, v) in self.quatern.iter().chain(self.qoffset.iter()).enumerate() {
            put_f32(&mut b, 256 + 4 * n, *v);
        }
        for (r, row) in self.srow.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                put_f32(&mut b, 280 + 16 * r + 4 * c, *v);
            }
        }
        let m = self.magic.as_bytes();
        b[344..344 + m.len().min(3)].copy_from_slice(&m[..m.len().min(3)]);
        b
    }

    /// The spatial shape (dim[1..=3], missing axes as 1).
    pub fn spatial_dims(&self) -> [usize; 3] {
        let d = |n: usize| {
            if n <= self.dim[0] as usize { self.dim[n] as usize } else { 1 }
        };
        [d(1), d(2), d(3)]
    }

    /// The number of voxels over all stored dimensions.
    pub fn voxel_count(&self) -> usize {
        (1..=self.dim[0] as usize).map(|n| self.dim[n] as usize).product()
    }

    /// Scaling as nibabel applies it: a slope of 0 or NaN means no scaling.
    pub fn scaling(&self) -> Option<(f64, f64)> {
        let slope = self.scl_slope;
        if slope == 0.0 || !slope.is_finite() {
            return None;
        }
        let inter = if self.scl_inter.is_finite() { self.scl_inter } else { 0.0 };
        if slope == 1.0 && inter == 0.0 { None } else { Some((slope as f64, inter as f64)) }
    }

    /// The voxel → world affine, resolved as nibabel's `img.affine` does: the sform when
    /// sform_code > 0, else the qform when qform_code > 0, else nibabel's base affine
    /// (a diagonal of pixdim with x flipped, centred on the volume).
    pub fn affine(&self) -> Affine {
        if self.sform_code > 0 {
            let mut a = crate::volume::IDENTITY;
            for r in 0..3 {
                for c in 0..4 {
                    a[r][c] = self.srow[r][c] as f64;
                }
            }
            a
        } else if self.qform_code > 0 {
            self.qform_affine()
        } else {
            let d = self.spatial_dims();
            let p = [self.pixdim[1] as f64, self.pixdim[2] as f64, self.pixdim[3] as f64];
            let mut a = crate::volume::IDENTITY;
            let sign = [-1.0, 1.0, 1.0];
            for n in 0..3 {
                let p = if p[n] == 0.0 { 1.0 } else { p[n].abs() };
                a[n][n] = sign[n] * p;
                a[n][3] = -sign[n] * p * ((d[n] as f64 - 1.0) / 2.0);
            }
            a
        }
    }

    /// The qform affine (quaternion, qfac, pixdim, offsets), as nibabel's `get_qform`.
    pub fn qform_affine(&self) -> Affine {
        let [b, c, d] = self.quatern.map(|v| v as f64);
        // nibabel: a = sqrt(1 - (b²+c²+d²)), clamped at 0 for rounding error.
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let r = [
            [a * a + b * b - c * c - d * d, 2.0 * (b * c - a * d), 2.0 * (b * d + a * c)],
            [2.0 * (b * c + a * d), a * a + c * c - b * b - d * d, 2.0 * (c * d - a * b)],
            [2.0 * (b * d - a * c), 2.0 * (c * d + a * b), a * a + d * d - c * c - b * b],
        ];
        let qfac = if self.pixdim[0] < 0.0 { -1.0 } else { 1.0 };
        let zooms = [self.pixdim[1] as f64, self.pixdim[2] as f64, self.pixdim[3] as f64 * qfac];
        let mut m = crate::volume::IDENTITY;
        for (row, rrow) in r.iter().enumerate() {
            for c in 0..3 {
                m[row][c] = rrow[c] * zooms[c];
            }
            m[row][3] = self.qoffset[row] as f64;
        }
        m
    }
}

/// The quaternion (b, c, d) and qfac that represent `affine`'s rotation, or `None` when its columns are
/// not orthogonal (a sheared affine cannot be a qform).
fn qform_of(affine: &Affine) -> Option<([f32; 3], f32)> {
    let s = crate::volume::spacing_of(affine);
    if s.iter().any(|&v| v == 0.0) {
        return None;
    }
    let mut r = [[0.0f64; 3]; 3];
    for (row, rrow) in r.iter_mut().enumerate() {
        for c in 0..3 {
            rrow[c] = affine[row][c] / s[c];
        }
    }
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let dot: f64 = (0..3).map(|row| r[row][i] * r[row][j]).sum();
        if dot.abs() > 1e-6 {
            return None;
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    let qfac = if det < 0.0 {
        for row in r.iter_mut() {
            row[2] = -row[2];
        }
        -1.0
    } else {
        1.0
    };
    // Rotation matrix → unit quaternion (a, b, c, d) with a ≥ 0, as in nifti1_io's mat44_to_quatern.
    let trace = r[0][0] + r[1][1] + r[2][2];
    let (a, b, c, d) = if trace > 0.0 {
        let a = 0.5 * (1.0 + trace).sqrt();
        (a, 0.25 * (r[2][1] - r[1][2]) / a, 0.25 * (r[0][2] - r[2][0]) / a, 0.25 * (r[1][0] - r[0][1]) / a)
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let b = 0.5 * (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt();
        (0.25 * (r[2][1] - r[1][2]) / b, b, 0.25 * (r[0][1] + r[1][0]) / b, 0.25 * (r[0][2] + r[2][0]) / b)
    } else if r[1][1] > r[2][2] {
        let c = 0.5 * (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt();
        (0.25 * (r[0][2] - r[2][0]) / c, 0.25 * (r[0][1] + r[1][0]) / c, c, 0.25 * (r[1][2] + r[2][1]) / c)
    } else {
        let d = 0.5 * (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt();
        (0.25 * (r[1][0] - r[0][1]) / d, 0.25 * (r[0][2] + r[2][0]) / d, 0.25 * (r[1][2] + r[2][1]) / d, d)
    };
    let (b, c, d) = if a < 0.0 { (-b, -c, -d) } else { (b, c, d) };
    Some(([b as f32, c as f32, d as f32], qfac))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn affine_close(a: &Affine, b: &Affine, tol: f64) -> bool {
        a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| (x - y).abs() <= tol)
    }

    #[test]
    fn header_round_trips_and_qform_matches_sform() {
        let a: Affine = [[-0.8, 0.0, 0.0, 100.0], [0.0, -0.8, 0.0, 90.0], [0.0, 0.0, 2.5, -50.0], [0.0, 0.0, 0.0, 1.0]];
        let h = NiftiHeader::for_volume([10, 20, 30], DataType::I16, &a);
        let parsed = NiftiHeader::parse(&h.to_bytes()).unwrap();
        assert_eq!(parsed, h);
        assert!(affine_close(&parsed.affine(), &a, 1e-5));
        assert!(affine_close(&parsed.qform_affine(), &a, 1e-5));
    }

    #[test]
    fn left_handed_and_oblique_qform_round_trip() {
        let (s, c) = (0.3f64.sin(), 0.3f64.cos());
        // rotation about z, then a flipped third axis (left-handed), spacing 1.5 x 1 x 3
        let a: Affine = [[c * 1.5, -s, 0.0, 1.0], [s * 1.5, c, 0.0, 2.0], [0.0, 0.0, -3.0, 3.0], [0.0, 0.0, 0.0, 1.0]];
        let h = NiftiHeader::for_volume([4, 4, 4], DataType::U8, &a);
        assert_eq!(h.pixdim[0], -1.0);
        assert!(affine_close(&h.qform_affine(), &a, 1e-5));
    }

    #[test]
    fn broken_headers_are_named() {
        assert_eq!(NiftiHeader::parse(&[0u8; 10]), Err(HeaderError::Short(10)));
        assert!(matches!(NiftiHeader::parse(&[0u8; 352]), Err(HeaderError::SizeofHdr(0))));
        let good = NiftiHeader::for_volume([2, 2, 2], DataType::U8, &crate::volume::IDENTITY).to_bytes();
        let mut bad = good.clone();
        bad[344] = b'x';
        assert!(matches!(NiftiHeader::parse(&bad), Err(HeaderError::Magic(_))));
        let mut bad = good.clone();
        bad[40] = 9;
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Rank(9)));
        let mut bad = good.clone();
        bad[42..44].copy_from_slice(&0i16.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Dim(1, 0)));
        let mut bad = good.clone();
        bad[70..72].copy_from_slice(&99i16.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::DataType(99)));
        let mut bad = good;
        bad[108..112].copy_from_slice(&10f32.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::VoxOffset(10.0)));
    }

    #[test]
    fn big_endian_headers_parse() {
        let h = NiftiHeader::for_volume([3, 4, 5], DataType::I16, &crate::volume::IDENTITY);
        let le = h.to_bytes();
        // Re-encode every multi-byte field big-endian by swapping the known field widths.
        let mut be = le.clone();
        let swap = |b: &mut Vec<u8>, at: usize, w: usize| b[at..at + w].reverse();
        swap(&mut be, 0, 4);
        for n in 0..8 {
            swap(&mut be, 40 + 2 * n, 2);
        }
        swap(&mut be, 70, 2);
        swap(&mut be, 72, 2);
        for n in 0..8 {
            swap(&mut be, 76 + 4 * n, 4);
        }
        for at in [108, 112, 116] {
            swap(&mut be, at, 4);
        }
        swap(&mut be, 252, 2);
        swap(&mut be, 254, 2);
        for n in 0..18 {
            swap(&mut be, 256 + 4 * n, 4);
        }
        let parsed = NiftiHeader::parse(&be).unwrap();
        assert!(parsed.big_endian);
        assert_eq!(parsed.dim, h.dim);
        assert_eq!(parsed.affine(), h.affine());
    }
}
