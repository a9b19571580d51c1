//! Reading images from files: whole ([`read`]), header only ([`read_header`]), or straight to HU
//! ([`read_hu`], on the two-thread inflate when it applies, else streaming and converting side by side).

use super::convert::{HuConverter, hu_in_place};
use super::error::NiftiError;
use super::header::{Extension, NiftiHeader};
use super::image::{NiftiImage, dims3_of};
use super::inflate_choice::Inflate;
use super::{huge, parallel_inflate, source};
use crate::volume::Volume;
use std::path::Path;

/// Reads a whole image: `.nii`, `.nii.gz`, or either file of a `.hdr`/`.img` pair (`.hdr.gz`,
/// `.img.gz` too). A single-member `.nii.gz` is inflated by our decoder straight into the data's
/// buffer, on two threads when a second core is free, else on one (with nothing to convert, the
/// streaming path would only add a copy; on a label map its zlib-rs inflate also cost more CPU).
pub fn read(path: &Path) -> Result<NiftiImage, NiftiError> {
    let opened = source::open_image(path)?;
    let threads = if Inflate::Auto.two_threads() { 2 } else { 1 };
    if let Some(mut data) = inflate_parallel_with(&opened, 0, threads, huge::zeroed::<u8>, |b| b.as_mut_slice()) {
        data.truncate(opened.header.data_len());
        data.shrink_to_fit();
        return Ok(NiftiImage { header: opened.header, extensions: opened.extensions, data });
    }
    let (header, extensions, data) = opened.read_all()?;
    Ok(NiftiImage { header, extensions, data })
}

/// Our inflate (on `threads` threads) of a single-file `.nii.gz` into a buffer made by `alloc(bytes)` (zeroed, so
/// that its untouched pages stay unmapped), viewed as bytes by `bytes`, with room for at least
/// `min_bytes`: the stored data at its start. `None` when it does not apply (not gzip, a pair, several
/// members, a trailer that disagrees with the header) or fails for any reason: the caller then takes
/// the streaming path, which also names the problem.
fn inflate_parallel_with<B>(
    opened: &source::Opened,
    min_bytes: usize,
    threads: usize,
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
    let n = parallel_inflate::inflate_gzip_file(&opened.stream.path, skip, bytes(&mut buf), threads).ok()?;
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
            2,
            |len| huge::zeroed::<i16>(len.div_ceil(2)),
            |b: &mut Vec<i16>| bytemuck::cast_slice_mut(b.as_mut_slice()),
        );
        if let Some(mut data) = buf {
            hu_in_place(&h, &mut data, voxels);
            data.truncate(voxels);
            data.shrink_to_fit();
            return Ok(Volume { dims, affine: h.affine(), data });
        }
    }
    let mut out: Vec<i16> = huge::with_capacity(opened.stream.capacity_for(need) / h.datatype.size());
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
