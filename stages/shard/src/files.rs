//! Small file helpers shared by [`crate::write`], [`crate::release`] and [`crate::diff`]: writing a
//! file with its parent directories, swapping a directory in by renames, the SHA256SUMS text and
//! reading a version's dataset.json. The lowest layer of the file work: it uses no other module
//! that writes or checks datasets.

use std::path::Path;

use crate::error::{Result, ShardError, io_err};
use crate::manifest::DatasetManifest;

/// Writes `bytes` to `path`, creating its parent directories.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    }
    std::fs::write(path, bytes).map_err(io_err(path))
}

/// A fresh temporary directory `.<base>.tmp-<pid>` in `parent` for building `<base>`, after removing
/// what killed writers left there: `.<base>.tmp-<pid>` and `.<base>.old-<pid>` of processes that no
/// longer run (a SIGKILL during a dataset or release write leaves its directory behind).
pub(crate) fn fresh_tmp(parent: &Path, base: &str) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    let me = std::process::id();
    for entry in std::fs::read_dir(parent).map_err(io_err(parent))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let pid = [".tmp-", ".old-"]
            .iter()
            .find_map(|mark| name.strip_prefix(&format!(".{base}{mark}")).and_then(|pid| pid.parse::<u32>().ok()));
        if let Some(pid) = pid
            && (pid == me || !Path::new(&format!("/proc/{pid}")).exists())
        {
            let stale = entry.path();
            std::fs::remove_dir_all(&stale).map_err(io_err(&stale))?;
        }
    }
    let tmp = parent.join(format!(".{base}.tmp-{me}"));
    std::fs::create_dir(&tmp).map_err(io_err(&tmp))?;
    Ok(tmp)
}

/// Replaces `dest` by `tmp` with renames (the old one is removed afterwards).
pub(crate) fn replace_dir(tmp: &Path, dest: &Path) -> Result<()> {
    surgforge_contract::pause_before_commit();
    if dest.exists() {
        let base = dest.file_name().and_then(|s| s.to_str()).unwrap_or("dir");
        let old = dest.with_file_name(format!(".{base}.old-{}", std::process::id()));
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
        }
        std::fs::rename(dest, &old).map_err(io_err(dest))?;
        std::fs::rename(tmp, dest).map_err(io_err(dest))?;
        std::fs::remove_dir_all(&old).map_err(io_err(&old))
    } else {
        std::fs::rename(tmp, dest).map_err(io_err(dest))
    }
}

/// The text of a SHA256SUMS file over `entries` (path, sha256), sorted by path.
pub(crate) fn sha256sums(mut entries: Vec<(String, String)>) -> String {
    entries.sort();
    entries.iter().map(|(p, h)| format!("{h}  {p}\n")).collect()
}

/// The raw bytes and the parsed manifest of `dir/dataset.json`.
pub(crate) fn read_manifest(dir: &Path) -> Result<(Vec<u8>, DatasetManifest)> {
    let p = dir.join("dataset.json");
    let bytes = std::fs::read(&p).map_err(io_err(&p))?;
    let m = serde_json::from_slice(&bytes).map_err(|e| ShardError::Json { path: p.clone(), reason: e.to_string() })?;
    Ok((bytes, m))
}

/// Every file under `dir`, as `/`-separated paths relative to `root` (unreadable folders are skipped).
pub(crate) fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(root, &p, out);
        } else if let Ok(rel) = p.strip_prefix(root) {
            out.push(rel.to_string_lossy().replace('\\', "/"));
        }
    }
}
