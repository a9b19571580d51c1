//! A per-process scratch folder (in /dev/shm where there is one) for readers that take paths.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
        let dir = base.join(format!("surgforge-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a scratch folder");
        dir
    })
}

/// Writes `data` as `name` in the scratch folder (alone there); returns the folder.
pub fn file(name: &str, data: &[u8]) -> PathBuf {
    let dir = root().join("in");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("the input folder");
    std::fs::write(dir.join(name), data).expect("the input file");
    dir
}
