//! [`diff`]: what changed between two dataset versions (or releases), from their dataset.json:
//! episodes and files added, removed and changed.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use serde::Serialize;

use crate::error::Result;
use crate::files::read_manifest;

#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct DatasetDiff {
    pub a_version: String,
    pub b_version: String,
    /// Episode keys (`<patient>/<episode>`).
    pub episodes_added: Vec<String>,
    pub episodes_removed: Vec<String>,
    /// Same key, different content.
    pub episodes_changed: Vec<String>,
    pub episodes_unchanged: usize,
    pub files_added: Vec<String>,
    pub files_removed: Vec<String>,
    /// Same path, different sha256.
    pub files_changed: Vec<String>,
    pub files_unchanged: usize,
}

impl DatasetDiff {
    pub fn is_empty(&self) -> bool {
        self.episodes_added.is_empty()
            && self.episodes_removed.is_empty()
            && self.episodes_changed.is_empty()
            && self.files_added.is_empty()
            && self.files_removed.is_empty()
            && self.files_changed.is_empty()
    }
}

impl fmt::Display for DatasetDiff {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{} → {}", self.a_version, self.b_version)?;
        for (label, v) in [
            ("episode added", &self.episodes_added),
            ("episode removed", &self.episodes_removed),
            ("episode changed", &self.episodes_changed),
            ("file added", &self.files_added),
            ("file removed", &self.files_removed),
            ("file changed", &self.files_changed),
        ] {
            for x in v {
                writeln!(f, "  {label}: {x}")?;
            }
        }
        write!(f, "  unchanged: {} episodes, {} files", self.episodes_unchanged, self.files_unchanged)
    }
}

fn compare(a: BTreeMap<String, String>, b: BTreeMap<String, String>) -> (Vec<String>, Vec<String>, Vec<String>, usize) {
    let added = b.keys().filter(|k| !a.contains_key(*k)).cloned().collect();
    let removed = a.keys().filter(|k| !b.contains_key(*k)).cloned().collect();
    let changed = a.iter().filter(|(k, v)| b.get(*k).is_some_and(|w| w != *v)).map(|(k, _)| k.clone()).collect();
    let same = a.iter().filter(|(k, v)| b.get(*k) == Some(*v)).count();
    (added, removed, changed, same)
}

/// The differences from the dataset in `a` to the one in `b`.
pub fn diff(a: &Path, b: &Path) -> Result<DatasetDiff> {
    let (_, ma) = read_manifest(a)?;
    let (_, mb) = read_manifest(b)?;
    let eps = |m: &crate::manifest::DatasetManifest| -> BTreeMap<String, String> {
        m.episodes.iter().map(|e| (e.key.clone(), format!("{}:{}", e.split, e.content_hash))).collect()
    };
    let files = |m: &crate::manifest::DatasetManifest| -> BTreeMap<String, String> {
        m.files.iter().map(|f| (f.path.clone(), f.sha256.clone())).collect()
    };
    let (ea, er, ec, eu) = compare(eps(&ma), eps(&mb));
    let (fa, fr, fc, fu) = compare(files(&ma), files(&mb));
    Ok(DatasetDiff {
        a_version: ma.version,
        b_version: mb.version,
        episodes_added: ea,
        episodes_removed: er,
        episodes_changed: ec,
        episodes_unchanged: eu,
        files_added: fa,
        files_removed: fr,
        files_changed: fc,
        files_unchanged: fu,
    })
}
