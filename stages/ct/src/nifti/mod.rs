//! NIfTI-1 and NIfTI-2 images: `.nii`, `.nii.gz` (multi-member gzip too) and `.hdr`/`.img` pairs (either
//! half gzipped), read and decoded.
//!
//! [`header`] parses the header over bytes; [`source`] finds the files and streams them (inflating on
//! the fly, so the compressed file is never held whole in memory); this module decodes stored voxels
//! (any datatype, either byte order, with scl_slope/scl_inter) to the canonical types: i16 Hounsfield
//! units for CTs and u8 labels. A single-member `.nii.gz` is inflated on two threads straight into the
//! final buffer ([`parallel_inflate`]) when a second core is free ([`Inflate`]); otherwise, or when
//! anything goes wrong there, it takes the streaming path, where [`read_hu`] inflates on one thread
//! while it converts on another.

pub mod header;
pub(crate) mod inflate;
pub mod parallel_inflate;
pub(crate) mod source;

use crate::volume::{Affine, Volume};
pub use header::{DataType, Extension, HeaderError, NiftiHeader};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A NIfTI file that could not be read or written: the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct NiftiError {
    pub path: PathBuf,
    pub problem: String,
}

impl NiftiError {
    pub(crate) fn new(path: &Path, problem: impl Into<String>) -> Self {
        NiftiError { path: path.to_path_buf(), problem: problem.into() }
    }
}

/// A NIfTI image held in memory: its header, its extensions and its voxel bytes as stored.
#[derive(Debug, Clone)]
pub struct NiftiImage {
    pub header: NiftiHeader,
    pub extensions: Vec<Extension>,
    /// The stored voxel bytes, exactly `voxel_count × datatype size` of them.
    pub data: Vec<u8>,
}

fn is_gzip(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

/// Reads a whole image: `.nii`, `.nii.gz`, or either file of a `.hdr`/`.img` pair (`.hdr.gz`,
/// `.img.gz` too).
pub fn read(path: &Path) -> Result<NiftiImage, NiftiError> {
    let opened = source::open_image(path)?;
    let two = Inflate::Auto.two_threads();
    if let Some(mut data) =
        two.then(|| inflate_parallel_with(&opened, 0, |len| vec![0u8; len], |b| b.as_mut_slice())).flatten()
    {
        data.truncate(opened.header.data_len());
        data.shrink_to_fit();
        return Ok(NiftiImage { header: opened.header, extensions: opened.extensions, data });
    }
    let (header, extensions, data) = opened.read_all()?;
    Ok(NiftiImage { header, extensions, data })
}

/// The two-thread inflate of a single-file `.nii.gz` into a buffer made by `alloc(bytes)` (zeroed, so
/// that its untouched pages stay unmapped), viewed as bytes by `bytes`, with room for at least
/// `min_bytes`: the stored data at its start. `None` when it does not apply (not gzip, a pair, several
/// members, a trailer that disagrees with the header) or fails for any reason: the caller then takes
/// the streaming path, which also names the problem.
fn inflate_parallel_with<B>(
    opened: &source::Opened,
    min_bytes: usize,
    alloc: impl FnOnce(usize) -> B,
    bytes: impl FnOnce(&mut B) -> &mut [u8],
) -> Option<B> {
    let h = &opened.header;
    if !opened.stream.gzip || !h.is_single_file() {
        return None;
    }
    let skip = usize::try_from(h.data_offset()).ok()?;
    let file = std::fs::File::open(&opened.stream.path).ok()?;
    let member = parallel_inflate::gzip_member(&file).ok()?;
    let total = member.isize as usize;
    let produced = total.checked_sub(skip)?;
    // A trailer that promises less than the header needs, or more than gzip could hold: let the
    // streaming path say what is wrong.
    if produced < h.data_len() || (total as u64) > opened.stream.file_len.saturating_mul(1032) {
        return None;
    }
    let mut buf = alloc(produced.max(min_bytes) + parallel_inflate::slack_for(produced));
    let n = parallel_inflate::inflate_gzip_file(&opened.stream.path, skip, bytes(&mut buf)).ok()?;
    (n == produced).then_some(buf)
}

/// Reads only the header and extensions (the data is not read, nor checked).
pub fn read_header(path: &Path) -> Result<(NiftiHeader, Vec<Extension>), NiftiError> {
    let opened = source::open_image(path)?;
    Ok((opened.header, opened.extensions))
}

/// Bytes handed from the inflating thread to the converting one at a time (a multiple of every
/// voxel size).
const CHUNK: usize = 512 * 1024;

/// Reads a CT straight into i16 Hounsfield units, as [`NiftiImage::to_hu`] converts them, without
/// holding the stored bytes: one thread reads and inflates while this one converts, so peak memory is
/// the volume plus a few chunks.
pub fn read_hu(path: &Path) -> Result<Volume<i16>, NiftiError> {
    read_hu_with(path, Inflate::Auto)
}

/// [`read_hu`] without the two-thread inflate: always the streaming path (one thread inflates with
/// flate2/zlib-rs, this one converts). For comparisons.
pub fn read_hu_streaming(path: &Path) -> Result<Volume<i16>, NiftiError> {
    read_hu_with(path, Inflate::Streaming)
}

/// How a single-file `.nii.gz` is inflated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Inflate {
    /// Two threads when a second core is free right now, else streaming: the number of runnable
    /// tasks in `/proc/loadavg` (its fourth field, `R/T`, which counts this thread) is below the core
    /// count (unknown counts as free). With every core busy, the kernel's per-session CPU share gives a
    /// second thread no time, and the streaming path costs less CPU (see the README). The 1-minute
    /// load average, used before, lags by a minute: right after a build it chose streaming on an idle
    /// machine.
    #[default]
    Auto,
    /// [`parallel_inflate`], falling back to streaming when it does not apply.
    TwoThreads,
    /// One thread inflates with flate2/zlib-rs, another converts.
    Streaming,
}

impl Inflate {
    fn two_threads(self) -> bool {
        match self {
            Inflate::TwoThreads => true,
            Inflate::Streaming => false,
            Inflate::Auto => {
                let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
                core_free(std::fs::read_to_string("/proc/loadavg").ok().as_deref(), cores)
            }
        }
    }
}

/// Whether `/proc/loadavg`'s runnable count (`loadavg`'s fourth field, `R/T`; `R` includes the
/// caller) leaves a core for a second thread.
fn core_free(loadavg: Option<&str>, cores: usize) -> bool {
    let runnable = loadavg
        .and_then(|s| s.split_whitespace().nth(3))
        .and_then(|f| f.split('/').next())
        .and_then(|r| r.parse::<usize>().ok());
    cores >= 2 && runnable.is_none_or(|r| r < cores)
}

#[cfg(test)]
mod inflate_choice_tests {
    use super::core_free;

    #[test]
    fn a_second_thread_only_when_fewer_tasks_run_than_there_are_cores() {
        // Ourselves alone on two cores: free; one other task running: busy.
        assert!(core_free(Some("3.90 2.10 1.00 1/245 9876\n"), 2));
        assert!(!core_free(Some("0.10 0.20 0.30 2/245 9876\n"), 2));
        assert!(core_free(Some("0.10 0.20 0.30 3/245 9876"), 4));
        assert!(!core_free(Some("0.10 0.20 0.30 4/245 9876"), 4));
        // One core: never; unknown: free.
        assert!(!core_free(Some("0.00 0.00 0.00 1/245 9876"), 1));
        assert!(core_free(None, 2));
        assert!(core_free(Some("garbage"), 2));
    }
}

/// [`read_hu`] with the inflate chosen by `inflate`.
pub fn read_hu_with(path: &Path, inflate: Inflate) -> Result<Volume<i16>, NiftiError> {
    let opened = source::open_image(path)?;
    opened.check_plain_len()?;
    let h = opened.header.clone();
    let dims = dims3_of(&h).map_err(|p| NiftiError::new(&opened.stream.path, p))?;
    let need = h.data_len();
    let voxels = h.voxel_count();
    if inflate.two_threads() {
        // The stored bytes land in the volume's own buffer and are converted in place.
        let buf = inflate_parallel_with(
            &opened,
            2 * voxels,
            |len| vec![0i16; len.div_ceil(2)],
            |b: &mut Vec<i16>| bytemuck::cast_slice_mut(b.as_mut_slice()),
        );
        if let Some(mut data) = buf {
            hu_in_place(&h, &mut data, voxels);
            data.truncate(voxels);
            data.shrink_to_fit();
            return Ok(Volume { dims, affine: h.affine(), data });
        }
    }
    let mut out: Vec<i16> = Vec::with_capacity(opened.stream.capacity_for(need) / h.datatype.size());
    let mut convert = HuConverter::new(&h);
    let source::Opened { mut stream, prefix, .. } = opened;
    let take = prefix.len().min(need);
    convert.push(&prefix[..take], &mut out);
    let (full_tx, full_rx) = std::sync::mpsc::sync_channel::<(Vec<u8>, usize)>(4);
    let (free_tx, free_rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let inflated = std::thread::scope(|s| {
        let producer = s.spawn(move || -> Result<(u64, source::Stream), NiftiError> {
            let mut left = (need - take) as u64;
            let mut total = 0u64;
            while left > 0 {
                let mut buf = free_rx.try_recv().unwrap_or_else(|_| vec![0u8; CHUNK]);
                let want = (CHUNK as u64).min(left) as usize;
                let n = stream.read_chunk(&mut buf[..want])?;
                total += n as u64;
                left -= n as u64;
                if n == 0 || full_tx.send((buf, n)).is_err() || n < want {
                    break;
                }
            }
            Ok((total, stream))
        });
        for (buf, n) in full_rx {
            convert.push(&buf[..n], &mut out);
            let _ = free_tx.send(buf);
        }
        match producer.join() {
            Ok(r) => r,
            Err(panic) => std::panic::resume_unwind(panic),
        }
    });
    let (total, stream) = inflated?;
    if out.len() < voxels {
        let have = take as u64 + total;
        return Err(NiftiError::new(
            &stream.path,
            format!(
                "data is short: {voxels} voxels of {} need {need} bytes after vox_offset {}, the file has {have}",
                h.datatype.numpy_name(),
                h.vox_offset
            ),
        ));
    }
    Ok(Volume { dims, affine: h.affine(), data: out })
}

/// Splits a single-file image (NIfTI-1 or -2) held in memory into header, extensions and data.
pub fn parse(bytes: &[u8]) -> Result<NiftiImage, String> {
    let header = NiftiHeader::parse(bytes).map_err(|e| e.to_string())?;
    if !header.is_single_file() {
        return Err(format!("magic {:?}: the data is in a separate .img file", header.magic));
    }
    let offset = header.data_offset();
    let need = header.data_len();
    if offset > bytes.len() as u64 {
        return Err(format!("vox_offset {} is past the end of the {}-byte file", header.vox_offset, bytes.len()));
    }
    let offset = offset as usize;
    let have = bytes.len() - offset;
    if have < need {
        return Err(format!(
            "data is short: {} voxels of {} need {need} bytes after vox_offset {offset}, the file has {have}",
            header.voxel_count(),
            header.datatype.numpy_name()
        ));
    }
    let extensions = header::parse_extensions(&bytes[header.sizeof_hdr as usize..offset], header.big_endian);
    Ok(NiftiImage { data: bytes[offset..offset + need].to_vec(), extensions, header })
}

/// The 3D shape; a 4D image with a single time point counts as 3D, anything more is an error.
fn dims3_of(h: &NiftiHeader) -> Result<[usize; 3], String> {
    let extra: usize = (4..=h.dim[0] as usize).map(|n| h.dim[n] as usize).product();
    if extra != 1 {
        return Err(format!(
            "a {}D image with {extra} volumes along dims 4..{}: a CT must be a single 3D volume",
            h.dim[0], h.dim[0]
        ));
    }
    Ok(h.spatial_dims())
}

/// Converts stored bytes, arriving in pieces that need not end on a voxel boundary, to HU.
struct HuConverter {
    datatype: DataType,
    big: bool,
    scaling: Option<(f64, f64)>,
    carry: Vec<u8>,
}

impl HuConverter {
    fn new(h: &NiftiHeader) -> Self {
        HuConverter { datatype: h.datatype, big: h.big_endian, scaling: h.scaling(), carry: Vec::new() }
    }

    fn push(&mut self, mut bytes: &[u8], out: &mut Vec<i16>) {
        let size = self.datatype.size();
        if !self.carry.is_empty() {
            let take = (size - self.carry.len()).min(bytes.len());
            self.carry.extend_from_slice(&bytes[..take]);
            bytes = &bytes[take..];
            if self.carry.len() < size {
                return;
            }
            let whole = std::mem::take(&mut self.carry);
            self.convert(&whole, out);
        }
        let whole = bytes.len() / size * size;
        self.convert(&bytes[..whole], out);
        self.carry.extend_from_slice(&bytes[whole..]);
    }

    fn convert(&self, bytes: &[u8], out: &mut Vec<i16>) {
        push_hu(self.datatype, self.big, self.scaling, bytes, out);
    }
}

/// Converts the stored voxels at the start of `buf` (viewed as bytes) to HU in place, as [`push_hu`]
/// does: `buf` holds at least `voxels` i16s and the stored bytes. Values of 2 bytes convert where they
/// are (in parallel); wider ones front to back (each HU value lands at or before its source), 1-byte
/// ones back to front.
fn hu_in_place(h: &NiftiHeader, buf: &mut [i16], voxels: usize) {
    use rayon::prelude::*;
    let (dt, big, scaling) = (h.datatype, h.big_endian, h.scaling());
    let size = dt.size();
    if dt == DataType::I16 && scaling.is_none() {
        if big != cfg!(target_endian = "big") {
            buf[..voxels].par_iter_mut().for_each(|v| *v = v.swap_bytes());
        }
        return;
    }
    let hu = move |c: &[u8]| {
        let v = raw_value(dt, big, c);
        hu_of(match scaling {
            None => v,
            Some((slope, inter)) => v * slope + inter,
        })
    };
    if size == 2 {
        buf[..voxels].par_iter_mut().for_each(|v| *v = hu(&v.to_ne_bytes()));
        return;
    }
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(buf);
    if size > 2 {
        let mut c = [0u8; 8];
        for k in 0..voxels {
            c[..size].copy_from_slice(&bytes[k * size..(k + 1) * size]);
            bytes[2 * k..2 * k + 2].copy_from_slice(&hu(&c[..size]).to_ne_bytes());
        }
    } else {
        for k in (0..voxels).rev() {
            let v = hu(&bytes[k..k + 1]);
            bytes[2 * k..2 * k + 2].copy_from_slice(&v.to_ne_bytes());
        }
    }
}

/// A scaled value as HU: rounded to the nearest integer and clamped to i16; NaN becomes -1024 (air).
#[inline]
fn hu_of(v: f64) -> i16 {
    if v.is_nan() { -1024 } else { v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16 }
}

/// Appends the HU values of whole stored voxels `bytes`.
fn push_hu(dt: DataType, big: bool, scaling: Option<(f64, f64)>, bytes: &[u8], out: &mut Vec<i16>) {
    match (dt, scaling) {
        (DataType::I16, None) if !big => out.extend(bytes.chunks_exact(2).map(|c| i16::from_le_bytes([c[0], c[1]]))),
        (DataType::I16, None) => out.extend(bytes.chunks_exact(2).map(|c| i16::from_be_bytes([c[0], c[1]]))),
        (_, None) => out.extend(bytes.chunks_exact(dt.size()).map(|c| hu_of(raw_value(dt, big, c)))),
        (_, Some((slope, inter))) => {
            out.extend(bytes.chunks_exact(dt.size()).map(|c| hu_of(raw_value(dt, big, c) * slope + inter)))
        }
    }
}

impl NiftiImage {
    /// The 3D shape; a 4D image with a single time point counts as 3D, anything more is an error.
    pub fn dims3(&self) -> Result<[usize; 3], String> {
        dims3_of(&self.header)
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
        let h = &self.header;
        let mut data = Vec::with_capacity(h.voxel_count());
        push_hu(h.datatype, h.big_endian, h.scaling(), &self.data, &mut data);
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

    /// A single-file image: `h`'s bytes, padding (or an extension) up to vox_offset, then `data`.
    fn image_bytes(h: &NiftiHeader, data: &[u8]) -> Vec<u8> {
        let mut b = h.to_bytes();
        b.resize(h.vox_offset as usize, 0);
        b.extend_from_slice(data);
        b
    }

    fn gz(bytes: &[u8]) -> Vec<u8> {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(1));
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    }

    /// Stored bytes of `values` as datatype `dt`, in the given byte order.
    fn stored(dt: DataType, big: bool, values: &[f64]) -> Vec<u8> {
        let mut out = Vec::new();
        for &v in values {
            let mut b: Vec<u8> = match dt {
                DataType::U8 => vec![v as u8],
                DataType::I8 => vec![v as i8 as u8],
                DataType::I16 => (v as i16).to_le_bytes().to_vec(),
                DataType::U16 => (v as u16).to_le_bytes().to_vec(),
                DataType::I32 => (v as i32).to_le_bytes().to_vec(),
                DataType::U32 => (v as u32).to_le_bytes().to_vec(),
                DataType::I64 => (v as i64).to_le_bytes().to_vec(),
                DataType::U64 => (v as u64).to_le_bytes().to_vec(),
                DataType::F32 => (v as f32).to_le_bytes().to_vec(),
                DataType::F64 => v.to_le_bytes().to_vec(),
            };
            if big {
                b.reverse();
            }
            out.extend(b);
        }
        out
    }

    const ALL: [DataType; 10] = [
        DataType::U8,
        DataType::I8,
        DataType::I16,
        DataType::U16,
        DataType::I32,
        DataType::U32,
        DataType::I64,
        DataType::U64,
        DataType::F32,
        DataType::F64,
    ];

    #[test]
    fn gz_and_plain_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["a.nii", "a.nii.gz"] {
            let p = dir.path().join(name);
            write(&p, &sample()).unwrap();
            let back = read(&p).unwrap().to_hu().unwrap();
            assert_eq!(back, sample());
            assert_eq!(read_hu(&p).unwrap(), sample());
        }
    }

    #[test]
    fn every_datatype_version_and_byte_order_reads() {
        let dir = tempfile::tempdir().unwrap();
        let values: Vec<f64> = (0..24).map(|n| (n * 5) as f64).collect();
        for dt in ALL {
            for big in [false, true] {
                for version in [1u8, 2] {
                    let mut h = NiftiHeader::for_volume([4, 3, 2], dt, &IDENTITY);
                    h.big_endian = big;
                    if version == 2 {
                        h.version = 2;
                        h.sizeof_hdr = 540;
                        h.magic = "n+2".into();
                        h.vox_offset = 544.0;
                    }
                    h.scl_slope = 2.0;
                    h.scl_inter = -10.0;
                    let bytes = image_bytes(&h, &stored(dt, big, &values));
                    let p = dir.path().join(format!("{dt:?}-{big}-{version}.nii.gz"));
                    std::fs::write(&p, gz(&bytes)).unwrap();
                    let img = read(&p).unwrap();
                    let got: Vec<f64> = img.scaled_values().collect();
                    let want: Vec<f64> = values.iter().map(|v| v * 2.0 - 10.0).collect();
                    assert_eq!(got, want, "{dt:?} big={big} v{version}");
                    assert_eq!(read_hu(&p).unwrap(), img.to_hu().unwrap());
                }
            }
        }
    }

    #[test]
    fn pairs_multi_member_gzip_and_extensions_read() {
        let dir = tempfile::tempdir().unwrap();
        let v = sample();
        let data: Vec<u8> = v.data.iter().flat_map(|x| x.to_le_bytes()).collect();
        // .hdr/.img, plain and gzipped
        let mut h = NiftiHeader::for_volume(v.dims, DataType::I16, &v.affine);
        h.magic = "ni1".into();
        h.vox_offset = 0.0;
        std::fs::write(dir.path().join("p.hdr"), h.to_bytes()).unwrap();
        std::fs::write(dir.path().join("p.img"), &data).unwrap();
        std::fs::write(dir.path().join("q.hdr.gz"), gz(&h.to_bytes())).unwrap();
        std::fs::write(dir.path().join("q.img.gz"), gz(&data)).unwrap();
        for name in ["p.hdr", "p.img", "q.hdr.gz", "q.img.gz"] {
            assert_eq!(read(&dir.path().join(name)).unwrap().to_hu().unwrap(), v, "{name}");
            assert_eq!(read_hu(&dir.path().join(name)).unwrap(), v, "{name}");
        }
        // extensions between header and data, and a gzip stream of several members
        let mut h = NiftiHeader::for_volume(v.dims, DataType::I16, &v.affine);
        h.vox_offset = 384.0;
        let mut bytes = h.to_bytes();
        bytes[348] = 1;
        bytes.extend_from_slice(&32i32.to_le_bytes());
        bytes.extend_from_slice(&6i32.to_le_bytes());
        bytes.resize(384, b'c');
        bytes.extend_from_slice(&data);
        let mut members = gz(&bytes[..100]);
        members.extend(gz(&bytes[100..300]));
        members.extend(gz(&bytes[300..]));
        let p = dir.path().join("ext.nii.gz");
        std::fs::write(&p, members).unwrap();
        let img = read(&p).unwrap();
        assert_eq!(img.extensions, vec![Extension { code: 6, size: 32 }]);
        assert_eq!(img.to_hu().unwrap(), v);
        assert_eq!(read_hu(&p).unwrap(), v);
    }

    /// Files large enough for the two-thread inflate (level 6: zlib-rs's level 1 writes one huge block),
    /// in several datatypes: the same volume as the streaming path, converted in place.
    #[test]
    fn parallel_inflate_matches_the_streaming_path() {
        let dir = tempfile::tempdir().unwrap();
        let mut x = 99u32;
        let mut noise = || {
            x = x.wrapping_mul(1664525).wrapping_add(1013904223);
            (x >> 20) as f64 - 2048.0
        };
        let cases = [
            (DataType::I16, false, 1.0, [512, 512, 8]),
            (DataType::I16, true, 2.0, [256, 256, 24]),
            (DataType::F32, false, 0.5, [256, 256, 16]),
            (DataType::U8, false, 1.0, [512, 512, 12]),
        ];
        for (dt, big, slope, dims) in cases {
            let mut h = NiftiHeader::for_volume(dims, dt, &IDENTITY);
            h.big_endian = big;
            h.scl_slope = slope;
            h.scl_inter = if slope == 1.0 { 0.0 } else { -100.0 };
            let n = dims.iter().product::<usize>();
            let values: Vec<f64> = (0..n)
                .map(|k| if dt == DataType::U8 { (noise() as i64 & 255) as f64 } else { noise() + (k % 7) as f64 })
                .collect();
            let bytes = image_bytes(&h, &stored(dt, big, &values));
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(6));
            e.write_all(&bytes).unwrap();
            let p = dir.path().join(format!("{dt:?}-{big}.nii.gz"));
            std::fs::write(&p, e.finish().unwrap()).unwrap();
            let auto = read_hu(&p).unwrap();
            let fast = read_hu_with(&p, Inflate::TwoThreads).unwrap();
            assert_eq!(fast, auto, "{dt:?} big={big}");
            assert_eq!(fast, read_hu_streaming(&p).unwrap(), "{dt:?} big={big}");
            let img = read(&p).unwrap();
            assert_eq!(img.data, bytes[h.vox_offset as usize..], "{dt:?} big={big}");
            assert_eq!(fast, img.to_hu().unwrap());
        }
    }

    #[test]
    fn unaligned_data_offsets_convert() {
        // vox_offset 357 puts f64 voxels across the streaming chunks' boundaries
        let mut h = NiftiHeader::for_volume([300, 300, 2], DataType::F64, &IDENTITY);
        h.vox_offset = 357.0;
        let values: Vec<f64> = (0..180_000).map(|n| (n % 3000) as f64 - 1000.4).collect();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("u.nii");
        std::fs::write(&p, image_bytes(&h, &stored(DataType::F64, false, &values))).unwrap();
        let hu = read_hu(&p).unwrap();
        assert_eq!(hu, read(&p).unwrap().to_hu().unwrap());
        assert_eq!(hu.data[1], -999);
    }

    /// KiTS19's files (after its April 2019 fix) store the axial axis first with an affine that says so:
    /// `[[0, 0, -px, 0], [0, -px, 0, 0], [-slice, 0, 0, 0]]`, a permutation, not a diagonal. Reading it
    /// as nibabel does and reorienting by the affine gives a RAS volume with the slices last.
    #[test]
    fn kits19_layout_reads_and_reorients_to_ras() {
        let a: Affine =
            [[0.0, 0.0, -0.78125, 0.0], [0.0, -0.78125, 0.0, 0.0], [-5.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let mut v = Volume::filled([6, 4, 4], a, 0i16);
        for (n, x) in v.data.iter_mut().enumerate() {
            *x = n as i16;
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("imaging.nii.gz");
        write(&p, &v).unwrap();
        let back = read_hu(&p).unwrap();
        assert_eq!(back.affine, a);
        assert_eq!(crate::orient::axcodes(&back.affine), "IPL");
        let ras = crate::orient::reorient(&back, crate::orient::reorientation_to_ras(&back.affine));
        assert_eq!(ras.dims, [4, 4, 6]);
        assert_eq!(crate::orient::axcodes(&ras.affine), "RAS");
        assert_eq!(ras.spacing(), [0.78125, 0.78125, 5.0]);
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

    /// Writes `bytes` as `name`, reads it with both readers and returns the message, which must name
    /// the file and agree between them.
    fn failure(name: &str, bytes: &[u8]) -> String {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        let msg = read(&p).unwrap_err().to_string();
        assert_eq!(read_hu(&p).unwrap_err().to_string(), msg);
        for how in [Inflate::TwoThreads, Inflate::Streaming] {
            assert_eq!(read_hu_with(&p, how).unwrap_err().to_string(), msg, "{how:?}");
        }
        assert!(msg.starts_with(&p.display().to_string()), "{msg}");
        assert!(!msg.contains('\n'), "{msg}");
        msg
    }

    #[test]
    fn broken_files_say_what_is_wrong() {
        let good = encode(&sample());
        // a larger, incompressible volume whose gzip stream can be cut inside the data
        let mut noisy = Volume::filled([64, 64, 8], IDENTITY, 0i16);
        let mut x = 12345u32;
        for v in noisy.data.iter_mut() {
            x = x.wrapping_mul(1664525).wrapping_add(1013904223);
            *v = (x >> 16) as i16;
        }
        let noisy_gz = gz(&encode(&noisy));
        let at = |at: usize, v: &[u8]| {
            let mut b = good.clone();
            b[at..at + v.len()].copy_from_slice(v);
            b
        };
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("empty.nii", vec![], "file is empty"),
            ("empty.nii.gz", vec![], "file is empty"),
            ("plain.nii.gz", good.clone(), "named .gz but is not gzip data"),
            ("trunc.nii.gz", noisy_gz[..noisy_gz.len() / 2].to_vec(), "gzip stream is corrupt or truncated after"),
            ("hdrcut.nii.gz", gz(&good[..200]), "gzip data ends inside the header: 200 decompressed bytes"),
            ("hdrtrunc.nii.gz", gz(&good)[..25].to_vec(), "truncated inside the header"),
            ("short.nii", good[..good.len() - 3].to_vec(), "data is short: 24 voxels of int16 need 48 bytes"),
            ("short.nii.gz", gz(&good[..good.len() - 3]), "data is short"),
            ("magic.nii", at(344, b"xx1"), "bad magic \"xx1\""),
            ("zero.nii", at(42, &0i16.to_le_bytes()), "dim[1] = 0: dimensions must be positive"),
            ("neg.nii", at(44, &(-3i16).to_le_bytes()), "dim[2] = -3: dimensions must be positive"),
            ("rank.nii", at(40, &8i16.to_le_bytes()), "dim[0] = 8: must be 1..=7"),
            ("rank0.nii", at(40, &0i16.to_le_bytes()), "dim[0] = 0"),
            ("sizeof.nii", at(0, &100i32.to_le_bytes()), "sizeof_hdr is 100"),
            ("type.nii", at(70, &77i16.to_le_bytes()), "unknown datatype code 77"),
            ("complex.nii", at(70, &1792i16.to_le_bytes()), "unsupported datatype complex128"),
            ("rgb.nii", at(70, &128i16.to_le_bytes()), "unsupported datatype RGB24"),
            ("offset.nii", at(108, &4000f32.to_le_bytes()), "vox_offset 4000 is past the end of the 400-byte file"),
            ("offset.nii.gz", gz(&at(108, &4000f32.to_le_bytes())), "vox_offset 4000 is past the end of the file's"),
            ("tiny.nii", good[..100].to_vec(), "shorter than a 348-byte NIfTI-1 header"),
        ];
        for (name, bytes, want) in cases {
            let msg = failure(name, &bytes);
            assert!(msg.contains(want), "{name}: {msg}");
        }
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.nii");
        assert!(read(&missing).unwrap_err().to_string().contains("cannot read"));
    }

    #[test]
    fn real_4d_is_rejected_and_singleton_time_accepted() {
        let mut h = NiftiHeader::for_volume([1, 1, 1], DataType::U8, &IDENTITY);
        h.dim[0] = 4;
        h.dim[4] = 2;
        let mut bytes = h.to_bytes();
        bytes.extend_from_slice(&[1, 2]);
        assert!(parse(&bytes).unwrap().dims3().unwrap_err().contains("2 volumes"));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("four.nii");
        std::fs::write(&p, &bytes).unwrap();
        let msg = read_hu(&p).unwrap_err().to_string();
        assert!(msg.starts_with(&p.display().to_string()) && msg.contains("a 4D image with 2 volumes"), "{msg}");
        h.dim[4] = 1;
        let mut bytes = h.to_bytes();
        bytes.push(1);
        assert_eq!(parse(&bytes).unwrap().dims3().unwrap(), [1, 1, 1]);
    }
}
