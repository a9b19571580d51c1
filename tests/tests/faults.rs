//! Faults while results are written: a full disk (a small tmpfs as the output folder) during a stage
//! commit, the dataset write and a release; an output folder that turns read-only; SIGKILL during the
//! dataset write and during a release. Each gives a clear error, leaves the previous result intact,
//! and the next run finishes with the bytes of an uninterrupted run.
//!
//! Mounting a tmpfs needs root (CI runs as root): where `mount` is refused, the two disk tests say
//! so on stderr and return; set `SURGFORGE_REQUIRE_MOUNTS=1` to make that a failure instead.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use surgforge_tests::*;

/// Two sample patients with one synthetic demonstration each: every stage, a dataset and a release
/// in seconds. `version` and `smooth` (a mesh parameter) tell the first and the changed manifest apart.
fn write_manifest(sb: &Sandbox, version: &str, smooth: u32) {
    let mut m = format!(
        "[dataset]\nname = \"t\"\nversion = \"{version}\"\nout = \"out\"\n\n[labels]\nkidney = 1\ntumor = 2\ncyst = 3\n\n\
         [stages.mesh]\nsmoothing_iterations = {smooth}\n"
    );
    for case in ["case_00000", "case_00001"] {
        m += &format!(
            "\n[[patients]]\nid = \"{case}\"\nct = \"data/{case}/imaging.nii.gz\"\nlabels = \"data/{case}/segmentation.nii.gz\"\n\
             demos = {{ synthetic = {{ episodes = 1, seed = 1 }} }}\n"
        );
    }
    std::fs::write(sb.manifest(), m).expect("manifest");
}

fn out(sb: &Sandbox) -> PathBuf {
    sb.dir.path().join("out")
}

fn run(sb: &Sandbox, args: &[&str]) -> Output {
    let m = sb.m();
    let mut a = args.to_vec();
    a.extend(["--manifest", m.as_str()]);
    pipeline(&a)
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}", text(&o));
    o
}

/// Every file under `dir` (relative path → bytes), leaving out locks and the filler.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            let rel = p.strip_prefix(root).expect("under root").to_string_lossy().into_owned();
            if rel.ends_with(".lock") || rel == "filler" {
                continue;
            }
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// What a finished run made: the stages' results, the dataset versions and the releases (failure
/// records, leftovers and the input fingerprint cache excluded). Records keep their keys,
/// parameters and metrics but not when and how long they ran, nor the folder they ran in.
fn results(sb: &Sandbox) -> BTreeMap<String, Vec<u8>> {
    fn timeless(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                for k in ["seconds", "finished_at", "started_at", "dir"] {
                    m.remove(k);
                }
                m.values_mut().for_each(timeless);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(timeless),
            _ => {}
        }
    }
    tree(&out(sb))
        .into_iter()
        .filter(|(k, _)| !k.contains(".failed.json") && !k.contains(".tmp-") && !k.ends_with("fingerprints.json"))
        .map(|(k, v)| {
            if k.ends_with("record.json") {
                let mut j: serde_json::Value = serde_json::from_slice(&v).expect("a JSON record");
                timeless(&mut j);
                (k, j.to_string().into_bytes())
            } else {
                (k, v)
            }
        })
        .collect()
}

/// Asserts that every file of `before` is still there with the same bytes.
fn intact(before: &BTreeMap<String, Vec<u8>>, sb: &Sandbox, what: &str) {
    let now = results(sb);
    for (k, v) in before {
        assert!(now.get(k) == Some(v), "{what}: the previous result's {k} changed or went away");
    }
}

/// Leftover temporary or old directories anywhere under the output folder.
fn garbage(sb: &Sandbox) -> Vec<String> {
    tree(&out(sb)).into_keys().filter(|k| k.contains(".tmp-") || k.contains(".old-")).collect()
}

/// The same history without faults, for comparison: the first manifest run and released, then the
/// changed one (the dataset record says which files the new version took from the previous one).
fn reference() -> BTreeMap<String, Vec<u8>> {
    let r = Sandbox::new("");
    write_manifest(&r, "0.1.0", 20);
    ok(run(&r, &["run"]));
    ok(run(&r, &["release"]));
    write_manifest(&r, "0.2.0", 10);
    ok(run(&r, &["run"]));
    ok(run(&r, &["release"]));
    results(&r)
}

/// A tmpfs mounted at a path while it lives.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, mib: u32) -> Option<Tmpfs> {
        std::fs::create_dir_all(at).expect("mount point");
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
            .arg(at)
            .output()
            .expect("run mount");
        if o.status.success() {
            return Some(Tmpfs(at.to_path_buf()));
        }
        let why =
            format!("cannot mount a tmpfs at {} ({}): the disk fault tests need root", at.display(), text(&o).trim());
        assert!(std::env::var_os("SURGFORGE_REQUIRE_MOUNTS").is_none(), "{why}");
        eprintln!("skipped: {why}");
        None
    }

    fn remount(&self, options: &str) {
        let o = Command::new("mount").args(["-o", &format!("remount,{options}")]).arg(&self.0).output().expect("mount");
        assert!(o.status.success(), "remount {options}: {}", text(&o));
    }

    /// Fills the file system but for about `leave` bytes (a file `filler` at its root).
    fn fill(&self, leave: u64) {
        let path = self.0.join("filler");
        let mut f = std::fs::File::create(&path).expect("filler");
        let block = vec![0u8; 1 << 20];
        let mut written = 0u64;
        loop {
            match f.write(&block) {
                Ok(0) | Err(_) => break,
                Ok(n) => written += n as u64,
            }
        }
        f.set_len(written.saturating_sub(leave)).expect("shrink the filler");
    }

    fn unfill(&self) {
        std::fs::remove_file(self.0.join("filler")).expect("remove the filler");
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn says_no_space(o: &Output, when: &str) {
    assert!(!o.status.success(), "{when}: succeeded on a full disk");
    let t = text(o);
    assert!(t.contains("No space left on device") && t.contains("out/"), "{when}: no clear error naming the file: {t}");
    assert!(!t.contains("panicked"), "{when}: {t}");
}

#[test]
fn a_full_disk_in_a_stage_commit_the_dataset_write_and_a_release_keeps_the_previous_results() {
    let sb = Sandbox::new("");
    let Some(disk) = Tmpfs::mount(&out(&sb), 256) else { return };
    write_manifest(&sb, "0.1.0", 20);
    ok(run(&sb, &["run"]));
    ok(run(&sb, &["release"]));
    let first = results(&sb);
    assert!(first.keys().any(|k| k.starts_with("releases/")), "no release: {:?}", first.keys());

    write_manifest(&sb, "0.2.0", 10);
    // The stages: mesh and what follows must rerun, and the disk is full.
    disk.fill(16 << 10);
    let o = run(&sb, &["run"]);
    says_no_space(&o, "stage commit");
    intact(&first, &sb, "stage commit");
    disk.unfill();
    // The dataset write: the patients' stages done, then the disk full again.
    ok(run(&sb, &["run", "--patient", "case_00000", "--patient", "case_00001"]));
    let staged = results(&sb);
    disk.fill(16 << 10);
    let o = run(&sb, &["dataset"]);
    says_no_space(&o, "dataset write");
    intact(&staged, &sb, "dataset write");
    assert!(!out(&sb).join("dataset/0.2.0").exists(), "a half-written dataset version where a result belongs");
    disk.unfill();
    // The release.
    ok(run(&sb, &["dataset"]));
    let built = results(&sb);
    disk.fill(16 << 10);
    let o = run(&sb, &["release"]);
    says_no_space(&o, "release");
    intact(&built, &sb, "release");
    assert!(!out(&sb).join("releases/t-0.2.0").exists(), "a half-written release where a result belongs");
    disk.unfill();
    ok(run(&sb, &["release"]));

    let want = reference();
    let got = results(&sb);
    for (k, v) in &want {
        assert!(got.get(k) == Some(v), "{k} differs from an uninterrupted run's");
    }
    assert!(garbage(&sb).is_empty(), "left behind: {:?}", garbage(&sb));
}

#[test]
fn an_output_folder_turned_read_only_is_a_clear_error_and_the_next_run_matches() {
    let sb = Sandbox::new("");
    let Some(disk) = Tmpfs::mount(&out(&sb), 256) else { return };
    write_manifest(&sb, "0.1.0", 20);
    ok(run(&sb, &["run"]));
    ok(run(&sb, &["release"]));
    let first = results(&sb);
    write_manifest(&sb, "0.2.0", 10);
    let read_only = |args: &[&str]| {
        disk.remount("ro");
        let o = run(&sb, args);
        disk.remount("rw");
        assert!(!o.status.success(), "{args:?} succeeded on a read-only folder");
        let t = text(&o);
        assert!(t.contains("Read-only file system") && t.contains("out/"), "{args:?}: no clear error: {t}");
        assert!(!t.contains("panicked"), "{t}");
    };
    read_only(&["run"]);
    intact(&first, &sb, "read-only run");
    ok(run(&sb, &["run"]));
    let built = results(&sb);
    read_only(&["release"]);
    intact(&built, &sb, "read-only release");
    assert!(!out(&sb).join("releases/t-0.2.0").exists(), "a release on a read-only folder");
    ok(run(&sb, &["release"]));
    let want = reference();
    let got = results(&sb);
    for (k, v) in &want {
        assert!(got.get(k) == Some(v), "{k} differs from an uninterrupted run's");
    }
    assert!(garbage(&sb).is_empty(), "left behind: {:?}", garbage(&sb));
}

/// Waits until a temporary directory in `dir` whose name starts with `prefix` holds `file`.
fn wait_for_tmp(dir: &Path, prefix: &str, file: &str) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(prefix) && e.path().join(file).exists() {
                    return;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("no {prefix}* with {file} appeared in {}", dir.display());
}

/// Starts `pipeline ARGS --manifest M`, holding its finished result before the commit.
fn paused(sb: &Sandbox, args: &[&str]) -> std::process::Child {
    Command::new(pipeline_bin())
        .args(args)
        .args(["--manifest", sb.manifest().to_str().expect("utf-8")])
        .env("SURGFORGE_PAUSE_BEFORE_COMMIT_MS", "120000")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn pipeline")
}

#[test]
fn sigkill_during_the_dataset_write_and_a_release_then_rerun_is_byte_identical() {
    let sb = Sandbox::new("");
    write_manifest(&sb, "0.1.0", 20);
    ok(run(&sb, &["run"]));
    ok(run(&sb, &["release"]));
    write_manifest(&sb, "0.2.0", 10);
    ok(run(&sb, &["run", "--patient", "case_00000", "--patient", "case_00001"]));
    let before = results(&sb);

    let mut child = paused(&sb, &["dataset"]);
    wait_for_tmp(&out(&sb).join("dataset"), ".0.2.0.tmp-", "dataset.json");
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    intact(&before, &sb, "dataset write");
    assert!(!out(&sb).join("dataset/0.2.0").exists(), "a killed dataset write looks committed");
    ok(run(&sb, &["dataset"]));

    let before = results(&sb);
    let mut child = paused(&sb, &["release"]);
    wait_for_tmp(&out(&sb).join("releases"), ".t-0.2.0.tmp-", "SHA256SUMS");
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    intact(&before, &sb, "release");
    assert!(!out(&sb).join("releases/t-0.2.0").exists(), "a killed release looks committed");
    ok(run(&sb, &["release"]));

    let want = reference();
    let got = results(&sb);
    for (k, v) in &want {
        assert!(got.get(k) == Some(v), "{k} differs from an uninterrupted run's");
    }
    assert!(garbage(&sb).is_empty(), "left behind: {:?}", garbage(&sb));
}
