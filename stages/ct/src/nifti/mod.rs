//! NIfTI-1 files: `.nii` and `.nii.gz` (multi-member gzip too), read into memory and decoded.
//!
//! The header is parsed by [`header`] over bytes; this module only adds file access, gzip and the
//! conversion of stored voxels (any datatype, either byte order, with scl_slope/scl_inter) to the
//! canonical types: i16 Hounsfield units for CTs and u8 labels.

pub mod header;

use crate::volume::{Affine, Volume};
use flate2::read::MultiGzDecoder;
pub use header::{DataType, HeaderError, NiftiHeader};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// A NIfTI file that could not be read or written: the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct NiftiError {
    pub path: PathBuf,
    pub problem: String,
}

impl NiftiError {
    fn new(path: &Path, problem: impl Into<String>) -> Self {
        NiftiError { path: path.to_path_buf(), problem: problem.into() }
    }
}

/// A NIfTI image held in memory: its header and its voxel bytes as stored.
#[derive(Debug, Clone)]
pub struct NiftiImage {
    pub header: NiftiHeader,
    /// The stored voxel bytes, exactly `voxel_count × datatype size` of them.
    pub data: Vec<u8>,
}

fn is_gzip(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

/// Reads a whole `.nii` or `.nii.gz` file.
pub fn read(path: &Path) -> Result<NiftiImage, NiftiError> {
    let raw = std::fs::read(path).map_err(|e| NiftiError::new(path, format!("cannot read: {e}")))?;
    if raw.is_empty() {
        return Err(NiftiError::new(path, "file is empty"));
    }
    let bytes = if is_gzip(path) {
        if raw.len() < 2 || raw[0] != 0x1f || raw[1] != 0x8b {
            return Err(NiftiError::new(path, "named .gz but is not gzip data (no gzip magic bytes)"));
        }
        let mut out = Vec::with_capacity(raw.len() * 3);
        if let Err(e) = MultiGzDecoder::new(&raw[..]).read_to_end(&mut out) {
            let at = if out.len() < header::HEADER_LEN { " inside the header" } else { "" };
            return Err(NiftiError::new(
                path,
                format!("gzip stream is corrupt or truncated{at} after {} decompressed bytes: {e}", out.len()),
            ));
        }
        out
    } else {
        raw
    };
    parse(&bytes).map_err(|problem| NiftiError::new(path, problem))
}

/// Splits a single-file NIfTI-1 image held in memory into header and data.
pub fn parse(bytes: &[u8]) -> Result<NiftiImage, String> {
    let header = NiftiHeader::parse(bytes).map_err(|e| e.to_string())?;
    if header.magic != "n+1" {
        return Err("a header-only (ni1) file: its data is in a separate .img file, not supported here".into());
    }
    let offset = header.vox_offset as usize;
    let need =
        header.voxel_count().checked_mul(header.datatype.size()).ok_or("dimensions overflow the address space")?;
    if offset > bytes.len() {
        return Err(format!("vox_offset {offset} is past the end of the {}-byte file", bytes.len()));
    }
    let have = bytes.len() - offset;
    if have < need {
        return Err(format!(
            "data is short: {} voxels of {} need {need} bytes after vox_offset {offset}, the file has {have}",
            header.voxel_count(),
            header.datatype.numpy_name()
        ));
    }
    Ok(NiftiImage { data: bytes[offset..offset + need].to_vec(), header })
}

impl NiftiImage {
    /// The 3D shape; a 4D image with a single time point counts as 3D, anything more is an error.
    pub fn dims3(&self) -> Result<[usize; 3], String> {
        let h = &self.header;
        let extra: usize = (4..=h.dim[0] as usize).map(|n| h.dim[n] as usize).product();
        if extra != 1 {
            return Err(format!(
                "a {}D image with {extra} volumes along dims 4..{}: a CT must be a single 3D volume",
                h.dim[0], h.dim[0]
            ));
        }
        Ok(h.spatial_dims())
    }

    pub fn affine(&self) -> Affine {
        self.header.affine()
    }

    /// Every voxel's scaled value (slope and intercept applied), in storage order.
    pub fn scaled_values(&self) -> impl Iterator<Item = f64> + '_ {
        let dt = self.header.datatype;
        let big = self.header.big_endian;
        let (slope, inter) = self.header.scaling().unwrap_or((1.0, 0.0));
        self.data.chunks_exact(dt.size()).map(move |c| raw_value(dt, big, c) * slope + inter)
    }

    /// The volume as i16 Hounsfield units: scaled values rounded to the nearest integer and clamped to
    /// the i16 range. NaNs become -1024 (air).
    pub fn to_hu(&self) -> Result<Volume<i16>, String> {
        let dims = self.dims3()?;
        let data: Vec<i16> = if self.header.datatype == DataType::I16 && self.header.scaling().is_none() {
            let big = self.header.big_endian;
            self.data
                .chunks_exact(2)
                .map(|c| if big { i16::from_be_bytes([c[0], c[1]]) } else { i16::from_le_bytes([c[0], c[1]]) })
                .collect()
        } else {
            self.scaled_values()
                .map(|v| if v.is_nan() { -1024 } else { v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16 })
                .collect()
        };
        Ok(Volume { dims, affine: self.affine(), data })
    }

    /// The volume as u8 labels. Values must be whole numbers in 0..=255.
    pub fn to_labels(&self) -> Result<Volume<u8>, String> {
        let dims = self.dims3()?;
        let mut data = Vec::with_capacity(self.header.voxel_count());
        for (n, v) in self.scaled_values().enumerate() {
            let r = v.round();
            if !(0.0..=255.0).contains(&r) || (v - r).abs() > 1e-3 {
                return Err(format!("voxel {n} holds {v}: a label map needs whole values in 0..=255"));
            }
            data.push(r as u8);
        }
        Ok(Volume { dims, affine: self.affine(), data })
    }
}

fn raw_value(dt: DataType, big: bool, c: &[u8]) -> f64 {
    macro_rules! num {
        ($t:ty) => {{
            let b = c.try_into().expect("chunk of the type's size");
            (if big { <$t>::from_be_bytes(b) } else { <$t>::from_le_bytes(b) }) as f64
        }};
    }
    match dt {
        DataType::U8 => c[0] as f64,
        DataType::I8 => c[0] as i8 as f64,
        DataType::I16 => num!(i16),
        DataType::U16 => num!(u16),
        DataType::I32 => num!(i32),
        DataType::U32 => num!(u32),
        DataType::I64 => num!(i64),
        DataType::U64 => num!(u64),
        DataType::F32 => num!(f32),
        DataType::F64 => num!(f64),
    }
}

/// Voxel types that can be written.
pub trait StoredVoxel: Copy {
    const DATATYPE: DataType;
    fn put(self, out: &mut Vec<u8>);
}

impl StoredVoxel for i16 {
    const DATATYPE: DataType = DataType::I16;
    fn put(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

impl StoredVoxel for u8 {
    const DATATYPE: DataType = DataType::U8;
    fn put(self, out: &mut Vec<u8>) {
        out.push(self);
    }
}

/// The bytes of a single-file little-endian NIfTI-1 image of `volume` (sform and qform code 1).
pub fn encode<T: StoredVoxel>(volume: &Volume<T>) -> Vec<u8> {
    let header = NiftiHeader::for_volume(volume.dims, T::DATATYPE, &volume.affine);
    let mut out = header.to_bytes();
    out.reserve(volume.data.len() * T::DATATYPE.size());
    for &v in &volume.data {
        v.put(&mut out);
    }
    out
}

/// Writes `volume` to `path` (gzip-compressed when it ends in .gz, at level 1 as nibabel does, with no
/// timestamp in the gzip header so the bytes are reproducible). The file appears whole or not at all:
/// it is written beside its destination and renamed.
pub fn write<T: StoredVoxel>(path: &Path, volume: &Volume<T>) -> Result<(), NiftiError> {
    let bytes = encode(volume);
    let tmp = path.with_extension(format!("{}.partial", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let file = std::fs::File::create(&tmp)?;
        let mut file = std::io::BufWriter::new(file);
        if is_gzip(path) {
            let mut gz = flate2::GzBuilder::new().mtime(0).write(&mut file, flate2::Compression::new(1));
            gz.write_all(&bytes)?;
            gz.finish()?;
        } else {
            file.write_all(&bytes)?;
        }
        file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        NiftiError::new(path, format!("cannot write: {e}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::IDENTITY;

    fn sample() -> Volume<i16> {
        let mut v = Volume::filled([4, 3, 2], IDENTITY, 0i16);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as i16 * 100 - 1000;
        }
        v.affine[0][0] = -0.75; // exactly representable in the f32 header
        v.affine[0][3] = 12.5;
        v
    }

    #[test]
    fn gz_and_plain_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["a.nii", "a.nii.gz"] {
            let p = dir.path().join(name);
            write(&p, &sample()).unwrap();
            let back = read(&p).unwrap().to_hu().unwrap();
            assert_eq!(back, sample());
        }
    }

    #[test]
    fn writes_are_reproducible() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.nii.gz"), dir.path().join("b.nii.gz"));
        write(&a, &sample()).unwrap();
        write(&b, &sample()).unwrap();
        assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    }

    #[test]
    fn scaling_and_float_data_are_applied() {
        let mut h = NiftiHeader::for_volume([2, 1, 1], DataType::F32, &IDENTITY);
        h.scl_slope = 2.0;
        h.scl_inter = -1024.0;
        let mut bytes = h.to_bytes();
        bytes.extend_from_slice(&10.4f32.to_le_bytes());
        bytes.extend_from_slice(&f32::NAN.to_le_bytes());
        let img = parse(&bytes).unwrap();
        assert_eq!(img.to_hu().unwrap().data, vec![-1003, -1024]);
    }

    #[test]
    fn broken_files_say_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.nii.gz");
        std::fs::write(&p, b"").unwrap();
        assert!(read(&p).unwrap_err().to_string().ends_with("file is empty"));
        std::fs::write(&p, b"plain text").unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("not gzip"));
        write(&p, &sample()).unwrap();
        let full = std::fs::read(&p).unwrap();
        std::fs::write(&p, &full[..full.len() / 2]).unwrap();
        let msg = read(&p).unwrap_err().to_string();
        assert!(msg.contains("x.nii.gz") && msg.contains("truncated"), "{msg}");
        let q = dir.path().join("short.nii");
        write(&q, &sample()).unwrap();
        let full = std::fs::read(&q).unwrap();
        std::fs::write(&q, &full[..full.len() - 3]).unwrap();
        assert!(read(&q).unwrap_err().to_string().contains("data is short"));
    }

    #[test]
    fn real_4d_is_rejected_and_singleton_time_accepted() {
        let mut h = NiftiHeader::for_volume([1, 1, 1], DataType::U8, &IDENTITY);
        h.dim[0] = 4;
        h.dim[4] = 2;
        let mut bytes = h.to_bytes();
        bytes.extend_from_slice(&[1, 2]);
        assert!(parse(&bytes).unwrap().dims3().unwrap_err().contains("2 volumes"));
        h.dim[4] = 1;
        let mut bytes = h.to_bytes();
        bytes.push(1);
        assert_eq!(parse(&bytes).unwrap().dims3().unwrap(), [1, 1, 1]);
    }
}
