//! Writing images: [`encode`] to single-file little-endian NIfTI-1 bytes, [`write`] to a `.nii` or
//! reproducible `.nii.gz` file that appears whole or not at all.

use super::error::NiftiError;
use super::header::{DataType, NiftiHeader};
use crate::volume::Volume;
use std::io::Write;
use std::path::Path;

/// How a path's name says to store the file: `.nii.gz` gzip-compressed, `.nii` raw; anything else
/// is refused (a NIfTI under another name, or a raw file called `.gz`, is what no reader expects).
pub fn is_gzip(path: &Path) -> Result<bool, NiftiError> {
    let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    if name.ends_with(".nii.gz") {
        Ok(true)
    } else if name.ends_with(".nii") {
        Ok(false)
    } else {
        Err(NiftiError::new(path, "cannot write: a NIfTI file's name must end in .nii or .nii.gz"))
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
    let gzip = is_gzip(path)?;
    let bytes = encode(volume);
    let tmp = path.with_extension(format!("{}.partial", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let file = std::fs::File::create(&tmp)?;
        let mut file = std::io::BufWriter::new(file);
        if gzip {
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
    use crate::volume::{IDENTITY, Volume};

    #[test]
    fn the_name_decides_compression_and_others_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let v = Volume::filled([2, 2, 2], IDENTITY, 3u8);
        for (name, gz) in [("a.nii.gz", true), ("B.NII.GZ", true), ("c.nii", false)] {
            let p = dir.path().join(name);
            write(&p, &v).unwrap();
            let b = std::fs::read(&p).unwrap();
            assert_eq!(b.starts_with(&[0x1f, 0x8b]), gz, "{name}");
        }
        for name in ["d.gz", "e.tmp", "f"] {
            let p = dir.path().join(name);
            let e = write(&p, &v).unwrap_err();
            assert!(e.to_string().contains(".nii or .nii.gz"), "{e}");
            assert!(!p.exists());
        }
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3, "no partial files left");
    }
}
