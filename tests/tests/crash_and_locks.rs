//! A run killed in the middle of a stage leaves nothing half-written, and the next run ends with the same
//! bytes as an uninterrupted one; runs on the same patient exclude each other, on different patients not.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use surgforge_tests::*;

/// Starts a run that pauses (for `ms`) between finishing a stage and committing it.
fn paused_run(sb: &Sandbox, extra: &[&str], ms: u64) -> Child {
    Command::new(pipeline_bin())
        .args(["run", "--manifest", &sb.m(), "--jobs", "1"])
        .args(extra)
        .env("SURGFORGE_PAUSE_BEFORE_COMMIT_MS", ms.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn pipeline")
}

/// Waits until a finished, uncommitted stage directory of `patient` exists.
fn wait_for_pending(work: &Path) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        if let Ok(entries) = std::fs::read_dir(work) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(".ct.tmp-") && e.path().join("record.json").exists() {
                    return;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("no pending stage appeared in {}", work.display());
}

#[test]
fn sigkill_mid_stage_then_rerun_is_byte_identical_to_a_clean_run() {
    let clean = Sandbox::new("");
    assert!(pipeline(&["run", "--manifest", &clean.m()]).status.success());

    let sb = Sandbox::new("");
    let mut child = paused_run(&sb, &[], 60_000);
    let work = sb.dir.path().join("out/work/case_00000");
    wait_for_pending(&work);
    child.kill().expect("SIGKILL"); // std's kill is SIGKILL on Unix
    child.wait().unwrap();
    assert!(!sb.work("case_00000", "ct").exists(), "a killed stage must not look committed");

    let o = pipeline(&["run", "--manifest", &sb.m()]);
    assert!(o.status.success(), "{}", text(&o));
    for case in ["case_00000", "case_00001", "case_00002", "case_00003"] {
        for (stage, f) in [
            ("ct", "ct.nii.gz"),
            ("ct", "labels.nii.gz"),
            ("mesh", "kidney.ply"),
            ("mesh", "tumor.ply"),
            ("scene", "scene.json"),
            ("scene", "scene.scn"),
        ] {
            let a = std::fs::read(clean.work(case, stage).join(f)).unwrap();
            let b = std::fs::read(sb.work(case, stage).join(f)).unwrap();
            assert!(a == b, "{case}/{f} differs from the uninterrupted run");
        }
    }
    let garbage = leftovers(&work);
    assert!(garbage.is_empty(), "garbage left: {garbage:?}");
}

#[test]
fn same_patient_is_locked_other_patients_proceed() {
    let sb = Sandbox::new("");
    let mut holder = paused_run(&sb, &["--patient", "case_00000"], 60_000);
    wait_for_pending(&sb.dir.path().join("out/work/case_00000"));

    let busy = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00000"]);
    assert_eq!(busy.status.code(), Some(1), "{}", text(&busy));
    let t = text(&busy);
    assert!(t.contains("locked by pid") && t.contains("--wait"), "{t}");

    let other = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00001"]);
    assert!(other.status.success(), "{}", text(&other));
    assert!(sb.work("case_00001", "ct").join("record.json").exists());

    holder.kill().unwrap();
    holder.wait().unwrap();
    // The lock dies with its holder: the next run takes it and finishes the patient.
    let after = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00000", "--wait"]);
    assert!(after.status.success(), "{}", text(&after));
}

#[test]
fn wait_blocks_until_the_holder_is_done() {
    let sb = Sandbox::new("");
    let mut holder = paused_run(&sb, &["--patient", "case_00000"], 1_500);
    wait_for_pending(&sb.dir.path().join("out/work/case_00000"));
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00000", "--wait", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let ev = events(&o);
    assert!(ev.iter().any(|e| e["event"] == "waiting"), "{ev:?}");
    // The holder committed while we waited, so we found the result up to date.
    assert_eq!(of_kind(&ev, "cached").len(), 6, "{ev:?}");
    assert!(holder.wait().unwrap().success());
}
