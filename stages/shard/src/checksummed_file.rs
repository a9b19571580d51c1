//! [`ChecksummedFile`]: an output file whose SHA-256 and size are computed while it is written.
//!
//! The writer (parquet, MCAP) fills 1 MiB buffers; a helper thread hashes each buffer and writes it
//! to the file, then hands it back. So encoding and hashing + the kernel's page-cache copy run on
//! two cores, every byte is hashed while it is still in cache, and no file is ever held whole in
//! memory or read back for its checksum. (A whole-file buffer means touching ~200 MB of fresh
//! pages on every run, expensive on a VM, then reading them again, cold, to hash and to write; these
//! three buffers are reused and stay in cache.)

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, channel, sync_channel};
use std::thread::JoinHandle;

use sha2::{Digest, Sha256};

use crate::error::{Result, ShardError};
use crate::input::hex;

/// Bytes per buffer handed to the helper thread.
const CHUNK: usize = 1 << 20;
/// Buffers in flight: one being filled, two queued or being hashed.
const BUFFERS: usize = 3;

/// What a finished file is: its lowercase hex SHA-256 and its size in bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Checksum {
    pub sha256: String,
    pub size: u64,
}

/// A file being written (see the module doc). Call [`ChecksummedFile::finish`]; dropping it
/// unfinished leaves a partial file behind (the caller removes its temporary directory).
pub(crate) struct ChecksummedFile {
    path: PathBuf,
    buf: Vec<u8>,
    allocated: usize,
    full: Option<SyncSender<Vec<u8>>>,
    empty: Receiver<Vec<u8>>,
    worker: Option<JoinHandle<io::Result<Checksum>>>,
}

impl ChecksummedFile {
    /// Creates `path` (and its parent directories).
    pub(crate) fn create(path: &Path) -> Result<ChecksummedFile> {
        let io_err = |source: io::Error| ShardError::Io { path: path.to_path_buf(), source };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io_err)?;
        }
        let mut file = std::fs::File::create(path).map_err(io_err)?;
        let (full, queued) = sync_channel::<Vec<u8>>(BUFFERS - 1);
        let (give_back, empty) = channel::<Vec<u8>>();
        let worker = std::thread::Builder::new()
            .name("sha256-write".into())
            .spawn(move || -> io::Result<Checksum> {
                let mut h = Sha256::new();
                let mut size = 0u64;
                for b in queued {
                    h.update(&b);
                    file.write_all(&b)?;
                    size += b.len() as u64;
                    // The writer may have finished and gone: then nobody needs the buffer back.
                    let _ = give_back.send(b);
                }
                file.flush()?;
                Ok(Checksum { sha256: hex(&h.finalize()), size })
            })
            .map_err(io_err)?;
        Ok(ChecksummedFile {
            path: path.to_path_buf(),
            buf: Vec::with_capacity(CHUNK),
            allocated: 1,
            full: Some(full),
            empty,
            worker: Some(worker),
        })
    }

    /// Hands the current buffer to the helper thread and takes an empty one.
    fn send(&mut self) -> io::Result<()> {
        let next = if self.allocated < BUFFERS {
            self.allocated += 1;
            Vec::with_capacity(CHUNK)
        } else {
            match self.empty.recv() {
                Ok(mut b) => {
                    b.clear();
                    b
                }
                Err(_) => return Err(self.worker_error()),
            }
        };
        let full = std::mem::replace(&mut self.buf, next);
        let sent = self.full.as_ref().map(|s| s.send(full).is_ok()).unwrap_or(false);
        if sent { Ok(()) } else { Err(self.worker_error()) }
    }

    /// The helper thread stopped early: its I/O error.
    fn worker_error(&mut self) -> io::Error {
        self.full = None;
        match self.worker.take().map(JoinHandle::join) {
            Some(Ok(Err(e))) => e,
            Some(Err(_)) => io::Error::other("the checksum thread panicked"),
            _ => io::Error::other("the checksum thread stopped"),
        }
    }

    /// Writes what is buffered, closes the file and returns its checksum.
    pub(crate) fn finish(mut self) -> Result<Checksum> {
        let path = self.path.clone();
        let io_err = |source: io::Error| ShardError::Io { path: path.clone(), source };
        if !self.buf.is_empty() {
            self.send().map_err(io_err)?;
        }
        self.full = None;
        match self.worker.take().map(JoinHandle::join) {
            Some(Ok(r)) => r.map_err(io_err),
            Some(Err(_)) => Err(io_err(io::Error::other("the checksum thread panicked"))),
            None => Err(io_err(io::Error::other("the checksum thread stopped"))),
        }
    }
}

impl Write for ChecksummedFile {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let n = data.len().min(CHUNK - self.buf.len());
        self.buf.extend_from_slice(&data[..n]);
        if self.buf.len() == CHUNK {
            self.send()?;
        }
        Ok(n)
    }

    /// Buffers are written when full and at [`ChecksummedFile::finish`]; a flush in between
    /// would only make smaller writes.
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Drop for ChecksummedFile {
    fn drop(&mut self) {
        self.full = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_and_bytes_match_a_plain_write() {
        let tmp = tempfile::tempdir().unwrap();
        let data: Vec<u8> = (0..(3 * CHUNK + 12_345)).map(|i| (i * 7 + i / 991) as u8).collect();
        let path = tmp.path().join("a/b/file.bin");
        let mut f = ChecksummedFile::create(&path).unwrap();
        // Odd-sized writes across buffer boundaries.
        for piece in data.chunks(777_777) {
            f.write_all(piece).unwrap();
        }
        let c = f.finish().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), data);
        assert_eq!(c, Checksum { sha256: crate::input::sha256_hex(&data), size: data.len() as u64 });

        let empty = tmp.path().join("empty");
        let c = ChecksummedFile::create(&empty).unwrap().finish().unwrap();
        assert_eq!(c, Checksum { sha256: crate::input::sha256_hex(b""), size: 0 });
        // A parent that is a file: the error names the path.
        let e = ChecksummedFile::create(&path.join("x")).err().unwrap().to_string();
        assert!(e.contains("file.bin"), "{e}");
    }
}
