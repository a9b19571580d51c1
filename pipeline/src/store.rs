//! The artifact store under `<out>/work/<patient>/`: stage results committed by rename, their records,
//! failure notes, the per-patient lock and the input fingerprint cache.
//!
//! Layout of one patient:
//!
//! ```text
//! work/<patient>/.lock                    flock'd by the run that works on the patient; holds its pid
//! work/<patient>/fingerprints.json        (path, size, mtime, inode) → blake3 of each input file
//! work/<patient>/<stage>/                 a committed result: its files and record.json
//! work/<patient>/<stage>.failed.json      the last failure of the stage (removed by a success)
//! work/<patient>/.<stage>.tmp-<pid>-<n>   a stage being written; garbage if its writer died
//! work/<patient>/.<stage>.old-<pid>-<n>   a replaced result being removed; garbage if its remover died
//! ```
//!
//! A result directory only ever appears by one `rename` of a complete temporary directory that already
//! holds its `record.json`, so a run killed at any moment leaves whole results and garbage; the next
//! run that takes the patient's lock removes the garbage.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// What a committed stage result says about itself (`record.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Record {
    pub stage: String,
    pub key: String,
    pub version: u32,
    pub params: serde_json::Value,
    /// Input name → content hash (files) or key (upstream stages).
    pub inputs: BTreeMap<String, String>,
    pub metrics: serde_json::Value,
    pub seconds: f64,
    pub tool_version: String,
    /// Unix seconds at commit. Only here, never inside data files.
    pub finished_at: u64,
}

/// What a failed stage left behind (`<stage>.failed.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Failure {
    pub stage: String,
    pub key: String,
    pub error: String,
}

/// The key of a stage run: blake3 of the canonical JSON of its name, version, parameters and inputs.
pub fn stage_key(stage: &str, version: u32, params: &serde_json::Value, inputs: &BTreeMap<String, String>) -> String {
    // serde_json's maps are sorted (no preserve_order feature), so this text is canonical.
    let doc = serde_json::json!({ "stage": stage, "version": version, "params": params, "inputs": inputs });
    blake3::hash(doc.to_string().as_bytes()).to_hex().to_string()
}

/// One patient's corner of the store.
#[derive(Debug, Clone)]
pub struct PatientStore {
    pub dir: PathBuf,
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl PatientStore {
    pub fn new(out: &Path, patient: &str) -> Self {
        PatientStore { dir: out.join("work").join(patient) }
    }

    pub fn stage_dir(&self, stage: &str) -> PathBuf {
        self.dir.join(stage)
    }

    fn failure_path(&self, stage: &str) -> PathBuf {
        self.dir.join(format!("{stage}.failed.json"))
    }

    /// The committed record of `stage`, if there is one and it can be read.
    /// Where a committed stage's record is.
    pub fn record_path(&self, stage: &str) -> PathBuf {
        self.stage_dir(stage).join("record.json")
    }

    pub fn record(&self, stage: &str) -> Option<Record> {
        let text = std::fs::read(self.record_path(stage)).ok()?;
        serde_json::from_slice(&text).ok()
    }

    pub fn failure(&self, stage: &str) -> Option<Failure> {
        serde_json::from_slice(&std::fs::read(self.failure_path(stage)).ok()?).ok()
    }

    /// A fresh, empty temporary directory for `stage`.
    pub fn begin(&self, stage: &str) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(&self.dir)?;
        let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = self.dir.join(format!(".{stage}.tmp-{}-{n}", std::process::id()));
        std::fs::create_dir(&tmp)?;
        Ok(tmp)
    }

    /// Writes `record` into `tmp` and makes `tmp` the stage's result with one rename.
    pub fn commit(&self, stage: &str, tmp: &Path, record: &Record) -> std::io::Result<()> {
        write_atomic(&tmp.join("record.json"), &serde_json::to_vec_pretty(record)?)?;
        surgforge_contract::pause_before_commit();
        sync_dir(tmp);
        let fin = self.stage_dir(stage);
        if fin.exists() {
            let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
            let old = self.dir.join(format!(".{stage}.old-{}-{n}", std::process::id()));
            std::fs::rename(&fin, &old)?;
            std::fs::rename(tmp, &fin)?;
            let _ = std::fs::remove_dir_all(&old);
        } else {
            std::fs::rename(tmp, &fin)?;
        }
        sync_dir(&self.dir);
        let _ = std::fs::remove_file(self.failure_path(stage));
        Ok(())
    }

    /// Notes that `stage` failed with `key`, so that `status` can say so.
    pub fn fail(&self, stage: &str, key: &str, error: &str) {
        let f = Failure { stage: stage.into(), key: key.into(), error: error.into() };
        if let Ok(bytes) = serde_json::to_vec_pretty(&f) {
            let _ = std::fs::create_dir_all(&self.dir);
            let _ = write_atomic(&self.failure_path(stage), &bytes);
        }
    }

    /// Removes what dead writers left: temporary and half-replaced stage directories, partial files.
    /// Call with the patient's lock held.
    pub fn collect_garbage(&self) {
        let Ok(entries) = std::fs::read_dir(&self.dir) else { return };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && (name.contains(".tmp-") || name.contains(".old-")) {
                let p = e.path();
                let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
            }
        }
    }
}

fn sync_dir(dir: &Path) {
    if let Ok(f) = File::open(dir) {
        let _ = f.sync_all();
    }
}

/// Writes `bytes` to `path` through a temporary sibling and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()));
    let mut f = File::create(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// An exclusive lock on one patient (or on the dataset stages), held until dropped.
pub struct Lock {
    _file: File,
}

/// Who holds a lock, as written into the lock file by its holder.
pub fn lock_holder(path: &Path) -> String {
    let mut s = String::new();
    if let Ok(mut f) = File::open(path) {
        let _ = f.read_to_string(&mut s);
    }
    let s = s.trim();
    if s.is_empty() { "another pipeline process".to_string() } else { s.to_string() }
}

pub enum LockOutcome {
    Acquired(Lock),
    /// Held by someone else: who.
    Busy(String),
}

impl Lock {
    /// Takes the lock at `path` if it is free; with `wait`, blocks until it is (after `on_wait` is told
    /// who holds it).
    pub fn acquire(path: &Path, wait: bool, on_wait: impl FnOnce(&str)) -> std::io::Result<LockOutcome> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let mut file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = lock_holder(path);
                if !wait {
                    return Ok(LockOutcome::Busy(holder));
                }
                on_wait(&holder);
                file.lock()?;
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(e),
        }
        file.set_len(0)?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        write!(file, "pid {} on host {} since unix time {now}", std::process::id(), host.trim())?;
        file.flush()?;
        Ok(LockOutcome::Acquired(Lock { _file: file }))
    }
}

/// What is known of an input file without reading it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Fingerprint {
    size: u64,
    mtime_ns: i128,
    inode: u64,
    hash: String,
}

/// Content hashes of input files, recomputed only when a file's (size, mtime, inode) changes, the way
/// git's index and ninja avoid rehashing.
#[derive(Debug, Default)]
pub struct FingerprintCache {
    path: PathBuf,
    entries: BTreeMap<String, Fingerprint>,
    dirty: bool,
}

impl FingerprintCache {
    pub fn load(path: PathBuf) -> Self {
        let entries = std::fs::read(&path).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default();
        FingerprintCache { path, entries, dirty: false }
    }

    /// The blake3 of `file`'s content; for a directory (a DICOM series, a rosbag2 folder, a recording
    /// folder) of the names and contents of everything in it, recursively, in sorted order.
    pub fn hash(&mut self, file: &Path) -> std::io::Result<String> {
        use std::os::unix::fs::MetadataExt;
        let meta = std::fs::metadata(file)?;
        if meta.is_dir() {
            let mut names: Vec<PathBuf> = std::fs::read_dir(file)?.flatten().map(|e| e.path()).collect();
            names.sort();
            let mut h = blake3::Hasher::new();
            for n in names.iter().filter(|n| n.is_file() || n.is_dir()) {
                h.update(n.file_name().map(|s| s.as_encoded_bytes()).unwrap_or_default());
                h.update(self.hash(n)?.as_bytes());
            }
            return Ok(h.finalize().to_hex().to_string());
        }
        let key = file.to_string_lossy().into_owned();
        let mtime_ns = meta.mtime() as i128 * 1_000_000_000 + meta.mtime_nsec() as i128;
        if let Some(fp) = self.entries.get(&key)
            && fp.size == meta.len()
            && fp.mtime_ns == mtime_ns
            && fp.inode == meta.ino()
        {
            return Ok(fp.hash.clone());
        }
        let mut h = blake3::Hasher::new();
        h.update_reader(File::open(file)?)?;
        let hash = h.finalize().to_hex().to_string();
        self.entries.insert(key, Fingerprint { size: meta.len(), mtime_ns, inode: meta.ino(), hash: hash.clone() });
        self.dirty = true;
        Ok(hash)
    }

    /// Saves the cache if anything changed.
    pub fn save(&self) -> std::io::Result<()> {
        if !self.dirty {
            return Ok(());
        }
        if let Some(parent) = self.path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        write_atomic(&self.path, &serde_json::to_vec(&self.entries)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_depend_on_every_part() {
        let p = serde_json::json!({"a": 1});
        let i: BTreeMap<_, _> = [("ct".to_string(), "h".to_string())].into_iter().collect();
        let k = stage_key("ct", 1, &p, &i);
        assert_eq!(k, stage_key("ct", 1, &p, &i));
        assert_ne!(k, stage_key("ct", 2, &p, &i));
        assert_ne!(k, stage_key("mesh", 1, &p, &i));
        assert_ne!(k, stage_key("ct", 1, &serde_json::json!({"a": 2}), &i));
        assert_ne!(k, stage_key("ct", 1, &p, &BTreeMap::new()));
    }

    #[test]
    fn fingerprints_rehash_only_changed_files() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("x");
        std::fs::write(&f, b"one").unwrap();
        let mut cache = FingerprintCache::load(dir.path().join("fp.json"));
        let h1 = cache.hash(&f).unwrap();
        cache.save().unwrap();
        let mut cache = FingerprintCache::load(dir.path().join("fp.json"));
        assert_eq!(cache.hash(&f).unwrap(), h1);
        assert!(!cache.dirty, "an unchanged file is not rehashed");
        std::fs::write(&f, b"two!").unwrap();
        assert_ne!(cache.hash(&f).unwrap(), h1);
    }

    #[test]
    fn commit_replaces_whole_results_and_garbage_goes() {
        let dir = tempfile::tempdir().unwrap();
        let store = PatientStore::new(dir.path(), "p");
        let rec = |key: &str| Record {
            stage: "ct".into(),
            key: key.into(),
            version: 1,
            params: serde_json::json!({}),
            inputs: BTreeMap::new(),
            metrics: serde_json::json!({}),
            seconds: 0.0,
            tool_version: "t".into(),
            finished_at: 0,
        };
        for key in ["k1", "k2"] {
            let tmp = store.begin("ct").unwrap();
            std::fs::write(tmp.join("out.bin"), key).unwrap();
            store.commit("ct", &tmp, &rec(key)).unwrap();
        }
        assert_eq!(store.record("ct").unwrap().key, "k2");
        assert_eq!(std::fs::read(store.stage_dir("ct").join("out.bin")).unwrap(), b"k2");
        let dead = store.begin("ct").unwrap();
        store.collect_garbage();
        assert!(!dead.exists());
        let names: Vec<_> = std::fs::read_dir(&store.dir).unwrap().flatten().map(|e| e.file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("ct")]);
    }

    #[test]
    fn a_held_lock_names_its_holder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(".lock");
        let LockOutcome::Acquired(_held) = Lock::acquire(&path, false, |_| {}).unwrap() else { panic!("free lock") };
        match Lock::acquire(&path, false, |_| {}).unwrap() {
            LockOutcome::Busy(who) => assert!(who.contains(&format!("pid {}", std::process::id())), "{who}"),
            LockOutcome::Acquired(_) => panic!("lock taken twice"),
        }
    }
}
