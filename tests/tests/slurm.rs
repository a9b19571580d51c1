//! `pipeline submit` against a real Slurm (`scripts/slurm-local up` starts one on this machine; CI
//! does, and sets `SURGFORGE_REQUIRE_SLURM=1` so that a missing cluster fails these tests instead of
//! skipping them): the sample manifest through a job array gives the same dataset and release bytes
//! as `pipeline run` on one machine; a task cancelled mid-stage leaves its patient out of the
//! dataset, and re-submitting reruns only that patient.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use surgforge_tests::*;

/// Whether a Slurm controller answers; panics when one is required but absent.
fn slurm_available() -> bool {
    let up = Command::new("sinfo").arg("-h").output().is_ok_and(|o| o.status.success());
    if !up {
        assert!(
            std::env::var_os("SURGFORGE_REQUIRE_SLURM").is_none_or(|v| v != "1"),
            "SURGFORGE_REQUIRE_SLURM=1 but no Slurm controller answers `sinfo` (start one: scripts/slurm-local up)"
        );
        eprintln!("no Slurm controller answers `sinfo`: skipped (scripts/slurm-local up starts one)");
    }
    up
}

/// A copy of manifests/sample.toml in a fresh temporary directory, inputs by absolute path, out in
/// the directory.
fn sample_manifest() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("manifests/sample.toml")).unwrap();
    let repo = repo().to_string_lossy().into_owned();
    let text = text.replace("out = \"../build/sample\"", "out = \"out\"").replace("\"../", &format!("\"{repo}/"));
    let path = dir.path().join("sample.toml");
    std::fs::write(&path, text).unwrap();
    (dir, path)
}

fn submit(manifest: &Path, extra_env: &[(&str, &str)]) -> serde_json::Value {
    let mut cmd = Command::new(pipeline_bin());
    cmd.args(["submit", "--manifest", &manifest.to_string_lossy(), "--json"]);
    for (k, v) in extra_env {
        cmd.env(k, v);
    }
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "pipeline submit: {}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("submit --json: {e}: {}", text(&o)))
}

fn status(manifest: &Path) -> Vec<serde_json::Value> {
    let o = pipeline(&["status", "--manifest", &manifest.to_string_lossy(), "--json"]);
    serde_json::from_slice::<Vec<serde_json::Value>>(&o.stdout)
        .unwrap_or_else(|e| panic!("status --json: {e}: {}", text(&o)))
}

/// Waits until every job of the latest submission has ended (per `pipeline status`).
fn wait_for_jobs(manifest: &Path) -> Vec<serde_json::Value> {
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let rows = status(manifest);
        let live = rows
            .iter()
            .any(|r| matches!(r["job"]["state"].as_str(), Some("PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING")));
        if !live {
            return rows;
        }
        assert!(Instant::now() < deadline, "jobs still queued after 600 s: {rows:?}");
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Every file under `dir` (relative path → bytes), skipping the store's dot files.
fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn assert_same_tree(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    let names = |f: &[(PathBuf, Vec<u8>)]| f.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&fa), names(&fb), "{} and {} hold different files", a.display(), b.display());
    for ((p, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{} differs between {} and {}", p.display(), a.display(), b.display());
    }
    assert!(!fa.is_empty(), "{} is empty", a.display());
}

#[test]
fn submitted_array_gives_the_bytes_of_a_local_run() {
    if !slurm_available() {
        return;
    }
    let (local_dir, local) = sample_manifest();
    let o = pipeline(&["run", "--manifest", &local.to_string_lossy()]);
    assert!(o.status.success(), "{}", text(&o));
    let o = pipeline(&["release", "--manifest", &local.to_string_lossy()]);
    assert!(o.status.success(), "{}", text(&o));

    let (cluster_dir, cluster) = sample_manifest();
    let dry = Command::new(pipeline_bin())
        .args(["submit", "--manifest", &cluster.to_string_lossy(), "--dry-run", "--json"])
        .output()
        .unwrap();
    assert!(dry.status.success(), "{}", text(&dry));
    assert!(!cluster_dir.path().join("out/slurm/submission.json").exists(), "a dry run submits nothing");

    let sub = submit(&cluster, &[]);
    let s = &sub["submission"];
    assert_eq!(s["patients"], serde_json::json!(["case_00000", "case_00001", "case_00002", "case_00003"]), "{sub}");
    let array = s["array_job"].as_str().unwrap().to_string();
    let rows = wait_for_jobs(&cluster);
    for r in &rows {
        assert_eq!(r["state"], "fresh", "{r}");
        assert_eq!(r["job"]["state"], "COMPLETED", "{r}");
        if r["patient"] != "(dataset)" {
            assert!(r["job"]["id"].as_str().unwrap().starts_with(&format!("{array}_")), "{r}");
        }
    }
    for i in 0..4 {
        let log = cluster_dir.path().join(format!("out/logs/patients-{array}_{i}.log"));
        assert!(log.exists(), "{} missing", log.display());
    }
    let o = pipeline(&["release", "--manifest", &cluster.to_string_lossy()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_same_tree(&local_dir.path().join("out/dataset/0.1.0"), &cluster_dir.path().join("out/dataset/0.1.0"));
    assert_same_tree(
        &local_dir.path().join("out/releases/sample-0.1.0"),
        &cluster_dir.path().join("out/releases/sample-0.1.0"),
    );

    // Everything up to date: nothing is submitted.
    let again = submit(&cluster, &[]);
    assert!(again["submission"].is_null(), "{again}");
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cluster_dir.path().join("out/slurm/submission.json")).unwrap()).unwrap();
    assert_eq!(record["array_job"], serde_json::json!(array), "the record still names the last real submission");
}

/// A stage of `patient` finished but not yet committed (the pause before commit).
fn pending_stage(work: &Path) -> bool {
    std::fs::read_dir(work).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.file_name().to_string_lossy().contains(".tmp-") && e.path().join("record.json").exists())
    })
}

#[test]
fn cancelled_task_leaves_its_patient_out_and_reruns_alone() {
    if !slurm_available() {
        return;
    }
    let (dir, manifest) = sample_manifest();
    // Each stage pauses before its commit, so a task can be caught mid-stage.
    let sub = submit(&manifest, &[("SURGFORGE_PAUSE_BEFORE_COMMIT_MS", "1500")]);
    let array = sub["submission"]["array_job"].as_str().unwrap().to_string();
    let victim = 1; // case_00001
    let work = dir.path().join("out/work/case_00001");
    let deadline = Instant::now() + Duration::from_secs(300);
    while !pending_stage(&work) {
        assert!(Instant::now() < deadline, "case_00001 never reached a stage commit");
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = Command::new("scancel").arg(format!("{array}_{victim}")).output().unwrap();
    assert!(o.status.success(), "scancel: {}", text(&o));
    let rows = wait_for_jobs(&manifest);
    let row = |p: &str, stage: &str| rows.iter().find(|r| r["patient"] == p && r["stage"] == stage).unwrap().clone();
    assert_eq!(row("case_00001", "ct")["job"]["state"], "CANCELLED", "{rows:?}");
    assert_ne!(row("case_00001", "demos")["state"], "fresh", "{rows:?}");
    assert_eq!(row("case_00000", "demos")["state"], "fresh", "{rows:?}");
    assert_eq!(row("(dataset)", "shard")["job"]["state"], "COMPLETED", "the dataset job runs after any end: {rows:?}");
    let dataset: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("out/dataset/0.1.0/dataset.json")).unwrap()).unwrap();
    let left: Vec<&str> =
        dataset["left_out"].as_array().unwrap().iter().map(|l| l["patient"].as_str().unwrap()).collect();
    assert_eq!(left, ["case_00001"], "{}", dataset["left_out"]);

    // The others' records stay as they are: only the cancelled patient reruns.
    let records = |p: &str| files(&dir.path().join("out/work").join(p));
    let before: Vec<_> = ["case_00000", "case_00002", "case_00003"].iter().map(|p| records(p)).collect();
    let again = submit(&manifest, &[]);
    assert_eq!(again["submission"]["patients"], serde_json::json!(["case_00001"]), "{again}");
    let rows = wait_for_jobs(&manifest);
    assert!(rows.iter().all(|r| r["state"] == "fresh"), "{rows:?}");
    let after: Vec<_> = ["case_00000", "case_00002", "case_00003"].iter().map(|p| records(p)).collect();
    assert!(before == after, "a patient that was up to date was rebuilt");
    let dataset: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("out/dataset/0.1.0/dataset.json")).unwrap()).unwrap();
    assert!(dataset.get("left_out").is_none(), "{}", dataset["left_out"]);
    let garbage = leftovers(&work);
    assert!(garbage.is_empty(), "garbage left in {}: {garbage:?}", work.display());
}
