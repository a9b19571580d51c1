//! File access for NIfTI: which files hold the header and the data (`.nii`, `.nii.gz`, `.hdr`/`.img`
//! pairs, either half gzipped), and streams over them that decompress gzip (multi-member too) on the
//! fly. Everything here names the file it failed on; parsing the bytes is [`super::header`]'s job.

use super::error::NiftiError;
use super::header::{self, Extension, HEADER2_LEN, HeaderError, NiftiHeader};
use flate2::bufread::MultiGzDecoder;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// Bytes read from a file per system call when inflating.
const READ_BUFFER: usize = 256 * 1024;

/// An open data stream and what is known of its length.
pub(crate) struct Stream {
    pub path: PathBuf,
    pub reader: Box<dyn Read + Send>,
    pub gzip: bool,
    /// The file's size on disk.
    pub file_len: u64,
    /// Bytes handed out so far (decompressed, for gzip).
    pub consumed: u64,
}

fn has_suffix(path: &Path, suffix: &str) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.len() >= suffix.len() && n[n.len() - suffix.len()..].eq_ignore_ascii_case(suffix))
}

/// Opens `path`, decompressing when it holds gzip data. A file named `.gz` must hold gzip data.
pub(crate) fn open(path: &Path) -> Result<Stream, NiftiError> {
    let err = |p: String| NiftiError::new(path, p);
    let file = File::open(path).map_err(|e| err(format!("cannot read: {e}")))?;
    let file_len = file.metadata().map_err(|e| err(format!("cannot read: {e}")))?.len();
    if file_len == 0 {
        return Err(err("file is empty".into()));
    }
    let mut buffered = BufReader::with_capacity(READ_BUFFER, file);
    let peek = buffered.fill_buf().map_err(|e| err(format!("cannot read: {e}")))?;
    let is_gz = peek.len() >= 2 && peek[..2] == [0x1f, 0x8b];
    if has_suffix(path, ".gz") && !is_gz {
        return Err(err("named .gz but is not gzip data (no gzip magic bytes)".into()));
    }
    let reader: Box<dyn Read + Send> = if is_gz { Box::new(MultiGzDecoder::new(buffered)) } else { Box::new(buffered) };
    Ok(Stream { path: path.to_path_buf(), reader, gzip: is_gz, file_len, consumed: 0 })
}

/// Reads until `buf` is full or the stream ends; returns the bytes read.
pub(crate) fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl Stream {
    /// Reads up to `buf.len()` bytes; fewer only at the end of the data.
    pub fn read_chunk(&mut self, buf: &mut [u8]) -> Result<usize, NiftiError> {
        match read_full(&mut self.reader, buf) {
            Ok(n) => {
                self.consumed += n as u64;
                Ok(n)
            }
            Err(e) => Err(self.failure(e)),
        }
    }

    fn failure(&self, e: std::io::Error) -> NiftiError {
        if self.gzip {
            let at = if self.consumed < header::HEADER_LEN as u64 { " inside the header" } else { "" };
            NiftiError::new(
                &self.path,
                format!("gzip stream is corrupt or truncated{at} after {} decompressed bytes: {e}", self.consumed),
            )
        } else {
            NiftiError::new(&self.path, format!("cannot read: {e}"))
        }
    }

    /// What the stream holds, for messages: "the 1234-byte file" or "the file's 5678 decompressed bytes".
    pub fn describe_end(&self) -> String {
        if self.gzip {
            format!("the file's {} decompressed bytes", self.consumed)
        } else {
            format!("the {}-byte file", self.file_len)
        }
    }

    /// Bytes left to read, when known without reading them (plain files).
    pub fn remaining(&self) -> Option<u64> {
        (!self.gzip).then(|| self.file_len.saturating_sub(self.consumed))
    }

    /// A capacity to reserve for `need` more bytes: exact when the data can hold them, bounded by what
    /// the file could plausibly inflate to otherwise, so a lying header cannot make us allocate
    /// terabytes before reading fails.
    pub fn capacity_for(&self, need: usize) -> usize {
        let plausible = if self.gzip { self.file_len.saturating_mul(64) } else { self.file_len };
        need.min(usize::try_from(plausible).unwrap_or(usize::MAX))
    }
}

/// An opened image: its header, extensions, and the stream positioned at the first data byte with the
/// data bytes already read past that point (`prefix`).
pub(crate) struct Opened {
    pub header: NiftiHeader,
    pub extensions: Vec<Extension>,
    pub stream: Stream,
    pub prefix: Vec<u8>,
}

/// The files of a .hdr/.img pair: `(header, data)`, or `None` for a single file.
fn pair_of(path: &Path) -> Option<(PathBuf, PathBuf)> {
    let name = path.file_name()?.to_str()?;
    let lower = name.to_ascii_lowercase();
    let with = |stem_len: usize, exts: [&str; 2]| -> PathBuf {
        let stem = &name[..stem_len];
        let candidates = exts.map(|e| path.with_file_name(format!("{stem}{e}")));
        candidates.iter().find(|p| p.exists()).unwrap_or(&candidates[0]).clone()
    };
    for (suffix, other) in [(".hdr.gz", [".img.gz", ".img"]), (".hdr", [".img", ".img.gz"])] {
        if lower.ends_with(suffix) {
            return Some((path.to_path_buf(), with(name.len() - suffix.len(), other)));
        }
    }
    for (suffix, other) in [(".img.gz", [".hdr.gz", ".hdr"]), (".img", [".hdr", ".hdr.gz"])] {
        if lower.ends_with(suffix) {
            return Some((with(name.len() - suffix.len(), other), path.to_path_buf()));
        }
    }
    None
}

fn header_error(stream: &Stream, got: usize, e: HeaderError) -> NiftiError {
    let problem = match e {
        HeaderError::Short(_) | HeaderError::Short2(_) if stream.gzip => {
            format!("gzip data ends inside the header: {got} decompressed bytes, {e}")
        }
        e => e.to_string(),
    };
    NiftiError::new(&stream.path, problem)
}

/// Opens `path` (any of the supported layouts), parses its header and extensions, and positions the
/// data stream at the first voxel.
pub(crate) fn open_image(path: &Path) -> Result<Opened, NiftiError> {
    let pair = pair_of(path);
    let header_path = pair.as_ref().map_or(path, |(h, _)| h.as_path());
    let mut stream = open(header_path)?;
    let mut head = vec![0u8; HEADER2_LEN];
    let got = stream.read_chunk(&mut head)?;
    head.truncate(got);
    let header = NiftiHeader::parse(&head).map_err(|e| header_error(&stream, got, e))?;
    let hdr_len = header.sizeof_hdr as usize;
    if pair.is_some() == header.is_single_file() {
        let problem = if header.is_single_file() {
            format!("magic {:?} says header and data share one file, but this is a .hdr/.img name", header.magic)
        } else {
            format!(
                "magic {:?} says the data is in a separate .img file, but this is not a .hdr/.img name",
                header.magic
            )
        };
        return Err(NiftiError::new(&stream.path, problem));
    }
    if let Some((_, data_path)) = pair {
        // The rest of the .hdr file holds the extensions; the data stream is the .img file.
        let mut rest = head.split_off(hdr_len);
        stream.reader.read_to_end(&mut rest).map_err(|e| stream.failure(e))?;
        let extensions = header::parse_extensions(&rest, header.big_endian);
        let mut data = open(&data_path)?;
        skip(&mut data, header.data_offset(), &header)?;
        return Ok(Opened { header, extensions, stream: data, prefix: Vec::new() });
    }
    let offset = header.data_offset();
    let mut prefix = Vec::new();
    if offset < head.len() as u64 {
        prefix = head.split_off(offset as usize);
    } else {
        let more = offset - head.len() as u64;
        let before = head.len();
        (&mut stream.reader).take(more).read_to_end(&mut head).map_err(|e| stream.failure(e))?;
        stream.consumed += (head.len() - before) as u64;
        if (head.len() as u64) < offset {
            return Err(NiftiError::new(
                &stream.path,
                format!("vox_offset {} is past the end of {}", header.vox_offset, stream.describe_end()),
            ));
        }
    }
    let extensions = header::parse_extensions(&head[hdr_len..], header.big_endian);
    Ok(Opened { header, extensions, stream, prefix })
}

/// Skips the `offset` bytes before a .img file's data.
fn skip(stream: &mut Stream, offset: u64, header: &NiftiHeader) -> Result<(), NiftiError> {
    let skipped =
        std::io::copy(&mut (&mut stream.reader).take(offset), &mut std::io::sink()).map_err(|e| stream.failure(e))?;
    stream.consumed += skipped;
    if skipped < offset {
        return Err(NiftiError::new(
            &stream.path,
            format!("vox_offset {} is past the end of {}", header.vox_offset, stream.describe_end()),
        ));
    }
    Ok(())
}

impl Opened {
    /// The message for data that ends after `have` of `need` bytes.
    pub fn short_data(&self, have: u64) -> NiftiError {
        let h = &self.header;
        NiftiError::new(
            &self.stream.path,
            format!(
                "data is short: {} voxels of {} need {} bytes after vox_offset {}, the file has {have}",
                h.voxel_count(),
                h.datatype.numpy_name(),
                h.data_len(),
                h.vox_offset
            ),
        )
    }

    /// Fails early, before allocating, when a plain file is too small for the data.
    pub fn check_plain_len(&self) -> Result<(), NiftiError> {
        if let Some(left) = self.stream.remaining() {
            let have = left + self.prefix.len() as u64;
            if have < self.header.data_len() as u64 {
                return Err(self.short_data(have));
            }
        }
        Ok(())
    }

    /// Reads all the voxel bytes into one buffer.
    pub fn read_all(mut self) -> Result<(NiftiHeader, Vec<Extension>, Vec<u8>), NiftiError> {
        self.check_plain_len()?;
        let need = self.header.data_len();
        let mut data = super::huge::with_capacity(self.stream.capacity_for(need).max(self.prefix.len().min(need)));
        let take = self.prefix.len().min(need);
        data.extend_from_slice(&self.prefix[..take]);
        let more = (need - take) as u64;
        let before = data.len();
        (&mut self.stream.reader).take(more).read_to_end(&mut data).map_err(|e| self.stream.failure(e))?;
        self.stream.consumed += (data.len() - before) as u64;
        if data.len() < need {
            return Err(self.short_data(data.len() as u64));
        }
        Ok((self.header, self.extensions, data))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_are_found_either_way() {
        let dir = tempfile::tempdir().unwrap();
        let h = dir.path().join("a.hdr");
        let i = dir.path().join("a.img.gz");
        std::fs::write(&i, b"x").unwrap();
        assert_eq!(pair_of(&h), Some((h.clone(), i.clone())));
        assert_eq!(pair_of(&dir.path().join("a.IMG")).unwrap().0, h);
        assert_eq!(pair_of(&dir.path().join("a.nii.gz")), None);
    }
}
