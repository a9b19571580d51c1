//! The NIfTI-1 and NIfTI-2 header as stored: a pure parser over bytes and a serializer, no I/O.
//!
//! Both versions parse into one [`NiftiHeader`] whose fields have NIfTI-2's widths (i64 dims, f64
//! reals), so NIfTI-1 values convert exactly. Validation rejects what would make the data unreadable
//! (bad sizes, magic, dims, datatypes, offsets) and nothing that nibabel merely warns about.

use crate::volume::Affine;
use serde::Serialize;

/// Bytes in a NIfTI-1 header.
pub const HEADER_LEN: usize = 348;
/// Bytes in a NIfTI-2 header.
pub const HEADER2_LEN: usize = 540;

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

/// Names of the NIfTI datatypes that exist but are not scalar voxels a CT can hold.
fn unsupported_datatype(code: i16) -> Option<&'static str> {
    Some(match code {
        1 => "binary (1 bit)",
        32 => "complex64",
        128 => "RGB24",
        1536 => "float128",
        1792 => "complex128",
        2048 => "complex256",
        2304 => "RGBA32",
        _ => return None,
    })
}

/// A NIfTI header as stored, either version. Integer and real fields are widened to NIfTI-2's types.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NiftiHeader {
    /// 1 or 2.
    pub version: u8,
    /// Whether the file was written big-endian.
    pub big_endian: bool,
    /// 348 or 540.
    pub sizeof_hdr: i32,
    /// `n+1`/`n+2` (header and data in one file) or `ni1`/`ni2` (a .hdr/.img pair).
    pub magic: String,
    /// `dim[0..8]` as stored.
    pub dim: [i64; 8],
    pub dim_info: u8,
    pub intent_p: [f64; 3],
    pub intent_code: i32,
    pub intent_name: String,
    pub datatype: DataType,
    pub bitpix: i16,
    pub slice_start: i64,
    pub slice_end: i64,
    pub slice_code: i32,
    /// `pixdim[0..8]`; `pixdim[0]` is qfac.
    pub pixdim: [f64; 8],
    /// Byte offset of the data in the data file.
    pub vox_offset: f64,
    pub scl_slope: f64,
    pub scl_inter: f64,
    pub cal_max: f64,
    pub cal_min: f64,
    pub slice_duration: f64,
    pub toffset: f64,
    pub xyzt_units: i32,
    pub descrip: String,
    pub aux_file: String,
    pub qform_code: i32,
    pub sform_code: i32,
    pub quatern: [f64; 3],
    pub qoffset: [f64; 3],
    pub srow: [[f64; 4]; 3],
}

/// What is wrong with a header, without the file name (the caller adds it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeaderError {
    #[error("file is {0} bytes, shorter than a 348-byte NIfTI-1 header")]
    Short(usize),
    #[error("file is {0} bytes, shorter than the 540-byte NIfTI-2 header it announces")]
    Short2(usize),
    #[error("sizeof_hdr is {0}, not 348 (NIfTI-1) or 540 (NIfTI-2) in either byte order: not a NIfTI file")]
    SizeofHdr(i32),
    #[error("bad magic {0:?}: expected \"n+1\" or \"ni1\" (NIfTI-1), \"n+2\" or \"ni2\" (NIfTI-2)")]
    Magic(String),
    #[error("NIfTI-2 end-of-line check bytes are {0:?}, not [13, 10, 26, 10]: the file was mangled in transfer")]
    EolCheck([u8; 4]),
    #[error("dim[0] = {0}: must be 1..=7")]
    Rank(i64),
    #[error("dim[{0}] = {1}: dimensions must be positive")]
    Dim(usize, i64),
    #[error("dimensions {0:?} hold more voxels than can be addressed")]
    TooLarge(Vec<i64>),
    #[error("unsupported datatype {name} (code {code}): only real scalar voxels (u8..u64, i8..i64, f32, f64)")]
    Unsupported { code: i16, name: &'static str },
    #[error("unknown datatype code {0}")]
    DataType(i16),
    #[error("vox_offset {0} is not a valid data offset (a single file's data starts after its header)")]
    VoxOffset(f64),
    #[error("scl_slope is {slope} but scl_inter is {inter}: a valid slope needs a finite intercept")]
    Intercept { slope: f64, inter: f64 },
}

/// Reads fields of one byte order; every offset is checked against the length by [`NiftiHeader::parse`].
struct Fields<'a> {
    bytes: &'a [u8],
    big: bool,
}

impl Fields<'_> {
    fn arr<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.bytes[at..at + N]);
        if self.big {
            b.reverse();
        }
        b
    }
    fn i16(&self, at: usize) -> i16 {
        i16::from_le_bytes(self.arr(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.arr(at))
    }
    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.arr(at))
    }
    fn f32(&self, at: usize) -> f64 {
        f32::from_le_bytes(self.arr(at)) as f64
    }
    fn f64(&self, at: usize) -> f64 {
        f64::from_le_bytes(self.arr(at))
    }
    fn text(&self, at: usize, len: usize) -> String {
        let raw = &self.bytes[at..at + len];
        let end = raw.iter().position(|&b| b == 0).unwrap_or(len);
        String::from_utf8_lossy(&raw[..end]).into_owned()
    }
}

/// Writes fields in one byte order into a zeroed buffer.
struct Put {
    b: Vec<u8>,
    big: bool,
}

impl Put {
    fn raw(&mut self, at: usize, mut le: Vec<u8>) {
        if self.big {
            le.reverse();
        }
        self.b[at..at + le.len()].copy_from_slice(&le);
    }
    fn i16(&mut self, at: usize, v: i16) {
        self.raw(at, v.to_le_bytes().to_vec());
    }
    fn i32(&mut self, at: usize, v: i32) {
        self.raw(at, v.to_le_bytes().to_vec());
    }
    fn i64(&mut self, at: usize, v: i64) {
        self.raw(at, v.to_le_bytes().to_vec());
    }
    fn f32(&mut self, at: usize, v: f64) {
        self.raw(at, (v as f32).to_le_bytes().to_vec());
    }
    fn f64(&mut self, at: usize, v: f64) {
        self.raw(at, v.to_le_bytes().to_vec());
    }
    fn text(&mut self, at: usize, len: usize, s: &str) {
        let s = s.as_bytes();
        let n = s.len().min(len - 1);
        self.b[at..at + n].copy_from_slice(&s[..n]);
    }
}

/// Field offsets that differ between the versions.
struct Layout {
    version: u8,
    len: usize,
}

impl NiftiHeader {
    /// Parses a NIfTI-1 or NIfTI-2 header from the start of `bytes` (which may go on past it).
    pub fn parse(bytes: &[u8]) -> Result<Self, HeaderError> {
        if bytes.len() < 4 {
            return Err(HeaderError::Short(bytes.len()));
        }
        let first: [u8; 4] = [bytes[0], bytes[1], bytes[2], bytes[3]];
        let (big, layout) = match (i32::from_le_bytes(first), i32::from_be_bytes(first)) {
            (348, _) => (false, Layout { version: 1, len: HEADER_LEN }),
            (_, 348) => (true, Layout { version: 1, len: HEADER_LEN }),
            (540, _) => (false, Layout { version: 2, len: HEADER2_LEN }),
            (_, 540) => (true, Layout { version: 2, len: HEADER2_LEN }),
            (other, _) => {
                if bytes.len() < HEADER_LEN {
                    return Err(HeaderError::Short(bytes.len()));
                }
                return Err(HeaderError::SizeofHdr(other));
            }
        };
        if bytes.len() < layout.len {
            return Err(if layout.version == 1 {
                HeaderError::Short(bytes.len())
            } else {
                HeaderError::Short2(bytes.len())
            });
        }
        let f = Fields { bytes, big };
        let h = if layout.version == 1 { Self::parse_v1(&f)? } else { Self::parse_v2(&f)? };
        h.validate()?;
        Ok(h)
    }

    fn parse_v1(f: &Fields) -> Result<Self, HeaderError> {
        let magic = f.text(344, 4);
        if magic != "n+1" && magic != "ni1" {
            return Err(HeaderError::Magic(magic));
        }
        let datatype = datatype_of(f.i16(70))?;
        Ok(NiftiHeader {
            version: 1,
            big_endian: f.big,
            sizeof_hdr: 348,
            magic,
            dim: std::array::from_fn(|n| f.i16(40 + 2 * n) as i64),
            dim_info: f.bytes[39],
            intent_p: [f.f32(56), f.f32(60), f.f32(64)],
            intent_code: f.i16(68) as i32,
            intent_name: f.text(328, 16),
            datatype,
            bitpix: f.i16(72),
            slice_start: f.i16(74) as i64,
            slice_end: f.i16(120) as i64,
            slice_code: f.bytes[122] as i32,
            pixdim: std::array::from_fn(|n| f.f32(76 + 4 * n)),
            vox_offset: f.f32(108),
            scl_slope: f.f32(112),
            scl_inter: f.f32(116),
            cal_max: f.f32(124),
            cal_min: f.f32(128),
            slice_duration: f.f32(132),
            toffset: f.f32(136),
            xyzt_units: f.bytes[123] as i32,
            descrip: f.text(148, 80),
            aux_file: f.text(228, 24),
            qform_code: f.i16(252) as i32,
            sform_code: f.i16(254) as i32,
            quatern: [f.f32(256), f.f32(260), f.f32(264)],
            qoffset: [f.f32(268), f.f32(272), f.f32(276)],
            srow: std::array::from_fn(|r| std::array::from_fn(|c| f.f32(280 + 16 * r + 4 * c))),
        })
    }

    fn parse_v2(f: &Fields) -> Result<Self, HeaderError> {
        let magic = f.text(4, 4);
        if magic != "n+2" && magic != "ni2" {
            return Err(HeaderError::Magic(magic));
        }
        let eol = [f.bytes[8], f.bytes[9], f.bytes[10], f.bytes[11]];
        if eol != [13, 10, 26, 10] && eol != [0; 4] {
            return Err(HeaderError::EolCheck(eol));
        }
        let datatype = datatype_of(f.i16(12))?;
        Ok(NiftiHeader {
            version: 2,
            big_endian: f.big,
            sizeof_hdr: 540,
            magic,
            dim: std::array::from_fn(|n| f.i64(16 + 8 * n)),
            dim_info: f.bytes[524],
            intent_p: [f.f64(80), f.f64(88), f.f64(96)],
            intent_code: f.i32(504),
            intent_name: f.text(508, 16),
            datatype,
            bitpix: f.i16(14),
            slice_start: f.i64(224),
            slice_end: f.i64(232),
            slice_code: f.i32(496),
            pixdim: std::array::from_fn(|n| f.f64(104 + 8 * n)),
            vox_offset: f.i64(168) as f64,
            scl_slope: f.f64(176),
            scl_inter: f.f64(184),
            cal_max: f.f64(192),
            cal_min: f.f64(200),
            slice_duration: f.f64(208),
            toffset: f.f64(216),
            xyzt_units: f.i32(500),
            descrip: f.text(240, 80),
            aux_file: f.text(320, 24),
            qform_code: f.i32(344),
            sform_code: f.i32(348),
            quatern: [f.f64(352), f.f64(360), f.f64(368)],
            qoffset: [f.f64(376), f.f64(384), f.f64(392)],
            srow: std::array::from_fn(|r| std::array::from_fn(|c| f.f64(400 + 32 * r + 8 * c))),
        })
    }

    fn validate(&self) -> Result<(), HeaderError> {
        let rank = self.dim[0];
        if !(1..=7).contains(&rank) {
            return Err(HeaderError::Rank(rank));
        }
        for n in 1..=rank as usize {
            if self.dim[n] <= 0 {
                return Err(HeaderError::Dim(n, self.dim[n]));
            }
        }
        let stored = &self.dim[1..=rank as usize];
        let bytes = stored
            .iter()
            .try_fold(self.datatype.size() as u64, |acc, &d| acc.checked_mul(d as u64))
            .filter(|&b| b <= isize::MAX as u64);
        if bytes.is_none() {
            return Err(HeaderError::TooLarge(stored.to_vec()));
        }
        // A single file's data starts after its header; a pair's .img may start anywhere.
        let min_offset = if self.is_single_file() { self.sizeof_hdr as f64 } else { 0.0 };
        if !(self.vox_offset.is_finite() && self.vox_offset >= min_offset) {
            return Err(HeaderError::VoxOffset(self.vox_offset));
        }
        if self.scl_slope != 0.0 && self.scl_slope.is_finite() && !self.scl_inter.is_finite() {
            return Err(HeaderError::Intercept { slope: self.scl_slope, inter: self.scl_inter });
        }
        Ok(())
    }

    /// Whether header and data share one file (`n+1`, `n+2`) rather than a .hdr/.img pair.
    pub fn is_single_file(&self) -> bool {
        self.magic.starts_with("n+")
    }

    /// The byte offset of the voxel data in the data file.
    pub fn data_offset(&self) -> u64 {
        self.vox_offset as u64
    }

    /// The number of bytes of voxel data.
    pub fn data_len(&self) -> usize {
        self.voxel_count() * self.datatype.size()
    }

    /// A little-endian single-file NIfTI-1 header for a 3D volume of `dims` voxels. Every real field
    /// holds a value that survives the f32 round trip, so parsing [`Self::to_bytes`] gives it back.
    pub fn for_volume(dims: [usize; 3], datatype: DataType, affine: &Affine) -> Self {
        let f = |v: f64| v as f32 as f64;
        let spacing = crate::volume::spacing_of(affine);
        let (qform_code, quatern, qfac) = match qform_of(affine) {
            Some((q, qfac)) => (1, q.map(|v| v as f64), qfac as f64),
            None => (0, [0.0; 3], 1.0),
        };
        NiftiHeader {
            version: 1,
            big_endian: false,
            sizeof_hdr: 348,
            magic: "n+1".to_string(),
            dim: [3, dims[0] as i64, dims[1] as i64, dims[2] as i64, 1, 1, 1, 1],
            dim_info: 0,
            intent_p: [0.0; 3],
            intent_code: 0,
            intent_name: String::new(),
            datatype,
            bitpix: (datatype.size() * 8) as i16,
            slice_start: 0,
            slice_end: 0,
            slice_code: 0,
            pixdim: [qfac, f(spacing[0]), f(spacing[1]), f(spacing[2]), 1.0, 1.0, 1.0, 1.0],
            vox_offset: 352.0,
            scl_slope: 1.0,
            scl_inter: 0.0,
            cal_max: 0.0,
            cal_min: 0.0,
            slice_duration: 0.0,
            toffset: 0.0,
            xyzt_units: 2, // millimetres
            descrip: "surgforge".to_string(),
            aux_file: String::new(),
            qform_code,
            sform_code: 1,
            quatern,
            qoffset: [f(affine[0][3]), f(affine[1][3]), f(affine[2][3])],
            srow: std::array::from_fn(|r| std::array::from_fn(|c| f(affine[r][c]))),
        }
    }

    /// The header bytes followed by the 4-byte empty extension flag, in the header's version and byte
    /// order (352 bytes for NIfTI-1, 544 for NIfTI-2). Integer fields are truncated to NIfTI-1's widths
    /// there.
    pub fn to_bytes(&self) -> Vec<u8> {
        let len = if self.version == 2 { HEADER2_LEN } else { HEADER_LEN };
        let mut p = Put { b: vec![0u8; len + 4], big: self.big_endian };
        if self.version == 2 {
            p.i32(0, 540);
            p.text(4, 4, &self.magic);
            p.b[8..12].copy_from_slice(&[13, 10, 26, 10]);
            p.i16(12, self.datatype.code());
            p.i16(14, self.bitpix);
            for n in 0..8 {
                p.i64(16 + 8 * n, self.dim[n]);
                p.f64(104 + 8 * n, self.pixdim[n]);
            }
            for n in 0..3 {
                p.f64(80 + 8 * n, self.intent_p[n]);
                p.f64(352 + 8 * n, self.quatern[n]);
                p.f64(376 + 8 * n, self.qoffset[n]);
            }
            p.i64(168, self.vox_offset as i64);
            p.f64(176, self.scl_slope);
            p.f64(184, self.scl_inter);
            p.f64(192, self.cal_max);
            p.f64(200, self.cal_min);
            p.f64(208, self.slice_duration);
            p.f64(216, self.toffset);
            p.i64(224, self.slice_start);
            p.i64(232, self.slice_end);
            p.text(240, 80, &self.descrip);
            p.text(320, 24, &self.aux_file);
            p.i32(344, self.qform_code);
            p.i32(348, self.sform_code);
            for (r, row) in self.srow.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    p.f64(400 + 32 * r + 8 * c, *v);
                }
            }
            p.i32(496, self.slice_code);
            p.i32(500, self.xyzt_units);
            p.i32(504, self.intent_code);
            p.text(508, 16, &self.intent_name);
            p.b[524] = self.dim_info;
        } else {
            p.i32(0, 348);
            p.b[38] = b'r'; // regular, as nibabel writes
            p.b[39] = self.dim_info;
            for n in 0..8 {
                p.i16(40 + 2 * n, self.dim[n] as i16);
                p.f32(76 + 4 * n, self.pixdim[n]);
            }
            for n in 0..3 {
                p.f32(56 + 4 * n, self.intent_p[n]);
                p.f32(256 + 4 * n, self.quatern[n]);
                p.f32(268 + 4 * n, self.qoffset[n]);
            }
            p.i16(68, self.intent_code as i16);
            p.i16(70, self.datatype.code());
            p.i16(72, self.bitpix);
            p.i16(74, self.slice_start as i16);
            p.f32(108, self.vox_offset);
            p.f32(112, self.scl_slope);
            p.f32(116, self.scl_inter);
            p.i16(120, self.slice_end as i16);
            p.b[122] = self.slice_code as u8;
            p.b[123] = self.xyzt_units as u8;
            p.f32(124, self.cal_max);
            p.f32(128, self.cal_min);
            p.f32(132, self.slice_duration);
            p.f32(136, self.toffset);
            p.text(148, 80, &self.descrip);
            p.text(228, 24, &self.aux_file);
            p.i16(252, self.qform_code as i16);
            p.i16(254, self.sform_code as i16);
            for (r, row) in self.srow.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    p.f32(280 + 16 * r + 4 * c, *v);
                }
            }
            p.text(328, 16, &self.intent_name);
            p.text(344, 4, &self.magic);
        }
        p.b
    }

    /// The spatial shape (dim[1..=3], missing axes as 1).
    pub fn spatial_dims(&self) -> [usize; 3] {
        let d = |n: usize| {
            if n <= self.dim[0] as usize { self.dim[n] as usize } else { 1 }
        };
        [d(1), d(2), d(3)]
    }

    /// The shape as nibabel reports it: `dim[1..=dim[0]]`.
    pub fn shape(&self) -> Vec<usize> {
        (1..=self.dim[0] as usize).map(|n| self.dim[n] as usize).collect()
    }

    /// The number of voxels over all stored dimensions.
    pub fn voxel_count(&self) -> usize {
        (1..=self.dim[0] as usize).map(|n| self.dim[n] as usize).product()
    }

    /// Scaling as nibabel applies it: a slope of 0 or NaN (or infinite) means no scaling; so does
    /// slope 1 with intercept 0.
    pub fn scaling(&self) -> Option<(f64, f64)> {
        let (slope, inter) = self.slope_inter()?;
        if slope == 1.0 && inter == 0.0 { None } else { Some((slope, inter)) }
    }

    /// nibabel's `get_slope_inter()`: `None` when the slope is 0 or not finite.
    pub fn slope_inter(&self) -> Option<(f64, f64)> {
        let slope = self.scl_slope;
        if slope == 0.0 || !slope.is_finite() {
            return None;
        }
        Some((slope, self.scl_inter))
    }

    /// nibabel's sform_code and qform_code after its header fixes: codes outside 0..=5 count as 0.
    pub fn effective_codes(&self) -> (i32, i32) {
        let fix = |c: i32| if (0..=5).contains(&c) { c } else { 0 };
        (fix(self.sform_code), fix(self.qform_code))
    }

    /// pixdim[1..=3] after nibabel's header fixes: zeros become 1, negatives their absolute value.
    fn zooms(&self) -> [f64; 3] {
        [1, 2, 3].map(|n| {
            let p = self.pixdim[n];
            if p == 0.0 { 1.0 } else { p.abs() }
        })
    }

    /// The voxel → world affine, resolved as nibabel's `img.affine` (`get_best_affine`): the sform when
    /// sform_code ≠ 0, else the qform when qform_code ≠ 0, else nibabel's base affine (a diagonal of
    /// pixdim with x flipped, centred on the volume). Codes are taken after nibabel's fixes.
    pub fn affine(&self) -> Affine {
        let (sform_code, qform_code) = self.effective_codes();
        if sform_code != 0 {
            self.sform_affine()
        } else if qform_code != 0 {
            self.qform_affine()
        } else {
            let d = self.spatial_dims();
            let p = self.zooms();
            let mut a = crate::volume::IDENTITY;
            let sign = [-1.0, 1.0, 1.0];
            for n in 0..3 {
                a[n][n] = sign[n] * p[n];
                a[n][3] = -sign[n] * p[n] * ((d[n] as f64 - 1.0) / 2.0);
            }
            a
        }
    }

    /// The sform rows as an affine, whatever the sform_code.
    pub fn sform_affine(&self) -> Affine {
        let mut a = crate::volume::IDENTITY;
        a[..3].copy_from_slice(&self.srow);
        a
    }

    /// The qform affine (quaternion, qfac, pixdim, offsets), as nibabel's `get_qform`: the quaternion is
    /// completed with a = √(1 − b² − c² − d²) (0 within 3 ε of f32 or f64) and normalised; qfac is −1
    /// only when pixdim[0] is exactly −1.
    pub fn qform_affine(&self) -> Affine {
        let [b, c, d] = self.quatern;
        let eps = if self.version == 2 { f64::EPSILON } else { f32::EPSILON as f64 };
        let w2 = 1.0 - (b * b + c * c + d * d);
        // nibabel raises for w2 < −3ε; the rotation below stays finite, so take a = 0 there too.
        let a = if w2.abs() < 3.0 * eps || w2 < 0.0 { 0.0 } else { w2.sqrt() };
        let n = a * a + b * b + c * c + d * d;
        let rot = if n < f64::EPSILON {
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        } else {
            let s = 2.0 / n;
            let (x, y, z) = (b * s, c * s, d * s);
            let (wx, wy, wz) = (a * x, a * y, a * z);
            let (xx, xy, xz) = (b * x, b * y, b * z);
            let (yy, yz, zz) = (c * y, c * z, d * z);
            [
                [1.0 - (yy + zz), xy - wz, xz + wy],
                [xy + wz, 1.0 - (xx + zz), yz - wx],
                [xz - wy, yz + wx, 1.0 - (xx + yy)],
            ]
        };
        let qfac = if self.pixdim[0] == -1.0 { -1.0 } else { 1.0 };
        let z = self.zooms();
        let zooms = [z[0], z[1], z[2] * qfac];
        let mut m = crate::volume::IDENTITY;
        for (row, rrow) in rot.iter().enumerate() {
            for c in 0..3 {
                m[row][c] = rrow[c] * zooms[c];
            }
            m[row][3] = self.qoffset[row];
        }
        m
    }
}

fn datatype_of(code: i16) -> Result<DataType, HeaderError> {
    DataType::from_code(code).ok_or_else(|| match unsupported_datatype(code) {
        Some(name) => HeaderError::Unsupported { code, name },
        None => HeaderError::DataType(code),
    })
}

/// A header extension: its code and size as stored (the size counts its 8-byte preamble).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Extension {
    pub code: i32,
    pub size: usize,
}

/// Parses the extensions in `bytes`, the region after the header: a 4-byte flag (`extension[0] != 0`
/// means extensions follow) and then `esize, ecode, data` records up to the end of `bytes`. Lenient as
/// nibabel is: a record that does not fit ends the list.
pub fn parse_extensions(bytes: &[u8], big_endian: bool) -> Vec<Extension> {
    let mut out = Vec::new();
    if bytes.len() < 4 || bytes[0] == 0 {
        return out;
    }
    let f = Fields { bytes, big: big_endian };
    let mut at = 4;
    while at + 8 <= bytes.len() {
        let size = f.i32(at);
        if size < 8 || at + size as usize > bytes.len() {
            break;
        }
        out.push(Extension { code: f.i32(at + 4), size: size as usize });
        at += size as usize;
    }
    out
}

/// The quaternion (b, c, d) and qfac that represent `affine`'s rotation, or `None` when its columns are
/// not orthogonal (a sheared affine cannot be a qform).
pub(crate) fn qform_of(affine: &Affine) -> Option<([f32; 3], f32)> {
    let s = crate::volume::spacing_of(affine);
    if s.contains(&0.0) {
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

    const LPS: Affine = [[-0.8, 0.0, 0.0, 100.0], [0.0, -0.8, 0.0, 90.0], [0.0, 0.0, 2.5, -50.0], [0.0, 0.0, 0.0, 1.0]];

    #[test]
    fn header_round_trips_and_qform_matches_sform() {
        let h = NiftiHeader::for_volume([10, 20, 30], DataType::I16, &LPS);
        let parsed = NiftiHeader::parse(&h.to_bytes()).unwrap();
        assert_eq!(parsed, h);
        assert!(affine_close(&parsed.affine(), &LPS, 1e-5));
        assert!(affine_close(&parsed.qform_affine(), &LPS, 1e-5));
    }

    #[test]
    fn both_versions_and_byte_orders_round_trip() {
        for version in [1u8, 2] {
            for big_endian in [false, true] {
                let mut h = NiftiHeader::for_volume([3, 4, 5], DataType::F64, &LPS);
                h.version = version;
                h.big_endian = big_endian;
                if version == 2 {
                    h.sizeof_hdr = 540;
                    h.magic = "n+2".into();
                    h.vox_offset = 544.0;
                }
                h.scl_slope = 0.5;
                h.scl_inter = -3.0;
                h.intent_name = "hello".into();
                h.dim_info = 57;
                let b = h.to_bytes();
                assert_eq!(b.len(), if version == 2 { 544 } else { 352 });
                let back = NiftiHeader::parse(&b).unwrap();
                assert_eq!(back, h, "v{version} big={big_endian}");
                assert_eq!(back.scaling(), Some((0.5, -3.0)));
            }
        }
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
    fn precedence_follows_nibabel() {
        let mut h = NiftiHeader::for_volume([4, 4, 4], DataType::U8, &LPS);
        h.srow[0][3] = 7.0; // sform and qform now disagree
        assert_eq!(h.affine()[0][3], 7.0, "sform wins when sform_code != 0");
        h.sform_code = 0;
        assert_eq!(h.affine()[0][3], 100.0, "then the qform");
        h.sform_code = 9; // invalid: nibabel resets it to 0
        assert_eq!(h.affine()[0][3], 100.0);
        h.sform_code = -1; // also invalid
        assert_eq!(h.affine()[0][3], 100.0);
        h.qform_code = 0;
        // base affine: x flipped, centred
        assert_eq!(h.affine()[0], [-0.800000011920929, 0.0, 0.0, 0.800000011920929 * 1.5]);
        assert_eq!(h.affine()[2][2], 2.5);
        // qfac other than exactly -1 means +1 (nibabel's fix)
        let mut q = NiftiHeader::for_volume([2, 2, 2], DataType::U8, &crate::volume::IDENTITY);
        q.sform_code = 0;
        q.pixdim[0] = 0.0;
        assert_eq!(q.qform_affine()[2][2], 1.0);
        q.pixdim[0] = -1.0;
        assert_eq!(q.qform_affine()[2][2], -1.0);
        // pixdim 0 counts as 1, negative as its absolute value
        q.pixdim[1] = 0.0;
        q.pixdim[2] = -2.0;
        assert_eq!(q.qform_affine()[0][0], 1.0);
        assert_eq!(q.qform_affine()[1][1], 2.0);
    }

    #[test]
    fn slope_zero_or_nan_means_no_scaling() {
        let mut h = NiftiHeader::for_volume([2, 2, 2], DataType::I16, &crate::volume::IDENTITY);
        for s in [0.0, f64::NAN, 1.0] {
            h.scl_slope = s;
            h.scl_inter = 0.0;
            assert_eq!(h.scaling(), None);
        }
        h.scl_slope = 2.0;
        h.scl_inter = f64::NAN;
        assert!(matches!(NiftiHeader::parse(&h.to_bytes()), Err(HeaderError::Intercept { .. })));
    }

    #[test]
    fn broken_headers_are_named() {
        assert_eq!(NiftiHeader::parse(&[0u8; 10]), Err(HeaderError::Short(10)));
        assert!(matches!(NiftiHeader::parse(&[0u8; 352]), Err(HeaderError::SizeofHdr(0))));
        let good = NiftiHeader::for_volume([2, 2, 2], DataType::U8, &crate::volume::IDENTITY).to_bytes();
        assert_eq!(NiftiHeader::parse(&good[..200]), Err(HeaderError::Short(200)));
        let mut bad = good.clone();
        bad[344] = b'x';
        assert!(matches!(NiftiHeader::parse(&bad), Err(HeaderError::Magic(_))));
        let mut bad = good.clone();
        bad[40] = 9;
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Rank(9)));
        bad[40..42].copy_from_slice(&(-1i16).to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Rank(-1)));
        let mut bad = good.clone();
        bad[42..44].copy_from_slice(&0i16.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Dim(1, 0)));
        bad[42..44].copy_from_slice(&(-5i16).to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::Dim(1, -5)));
        let mut bad = good.clone();
        bad[70..72].copy_from_slice(&99i16.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::DataType(99)));
        bad[70..72].copy_from_slice(&32i16.to_le_bytes());
        let msg = NiftiHeader::parse(&bad).unwrap_err().to_string();
        assert!(msg.contains("complex64"), "{msg}");
        bad[70..72].copy_from_slice(&128i16.to_le_bytes());
        assert!(NiftiHeader::parse(&bad).unwrap_err().to_string().contains("RGB24"));
        let mut bad = good.clone();
        bad[108..112].copy_from_slice(&10f32.to_le_bytes());
        assert_eq!(NiftiHeader::parse(&bad), Err(HeaderError::VoxOffset(10.0)));
        let mut bad = good;
        bad[0..4].copy_from_slice(&349i32.to_le_bytes());
        assert!(NiftiHeader::parse(&bad).unwrap_err().to_string().contains("sizeof_hdr is 349"));
        // NIfTI-2 announced but cut short, and a mangled EOL check
        let mut h2 = NiftiHeader::for_volume([2, 2, 2], DataType::U8, &crate::volume::IDENTITY);
        h2.version = 2;
        h2.sizeof_hdr = 540;
        h2.magic = "n+2".into();
        h2.vox_offset = 544.0;
        let b2 = h2.to_bytes();
        assert_eq!(NiftiHeader::parse(&b2[..400]), Err(HeaderError::Short2(400)));
        let mut bad = b2;
        bad[8] = 10;
        assert!(matches!(NiftiHeader::parse(&bad), Err(HeaderError::EolCheck(_))));
    }

    #[test]
    fn extensions_are_listed() {
        let mut region = vec![1u8, 0, 0, 0];
        region.extend_from_slice(&16i32.to_le_bytes());
        region.extend_from_slice(&6i32.to_le_bytes());
        region.extend_from_slice(b"comment\0");
        region.extend_from_slice(&[0u8; 5]); // padding that holds no record
        assert_eq!(parse_extensions(&region, false), vec![Extension { code: 6, size: 16 }]);
        assert!(parse_extensions(&[0, 0, 0, 0], false).is_empty());
        region[4..8].copy_from_slice(&1000i32.to_le_bytes());
        assert!(parse_extensions(&region, false).is_empty());
    }
}
