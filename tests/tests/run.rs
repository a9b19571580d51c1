//! `pipeline run` on the sample patients: incremental rebuilds, selection, errors and exit codes.

use surgforge_tests::*;

#[test]
fn second_run_does_nothing_and_says_so() {
    let sb = Sandbox::new("");
    let first = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    assert!(first.status.success(), "{}", text(&first));
    let done = of_kind(&events(&first), "done");
    assert_eq!(done.len(), 24, "{done:?}");
    let second = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    assert!(second.status.success());
    let ev = events(&second);
    assert!(of_kind(&ev, "done").is_empty());
    assert_eq!(of_kind(&ev, "cached").len(), 24);
    let plain = pipeline(&["run", "--manifest", &sb.m()]);
    assert!(text(&plain).contains("nothing to do"), "{}", text(&plain));
}

#[test]
fn changing_one_ct_reruns_only_that_patient() {
    let sb = Sandbox::new("");
    assert!(pipeline(&["run", "--manifest", &sb.m()]).status.success());
    // Another phantom on the same grid: new content, labels still match.
    std::fs::copy(sb.case("case_00001").join("imaging.nii.gz"), sb.case("case_00000").join("imaging.nii.gz")).unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        of_kind(&events(&o), "done"),
        vec![
            ("case_00000".into(), "ct".into()),
            ("case_00000".into(), "demos".into()),
            ("case_00000".into(), "expert".into()),
            ("case_00000".into(), "mesh".into()),
            ("case_00000".into(), "scene".into()),
            ("case_00000".into(), "segment".into())
        ]
    );
    // Touching a file without changing it rehashes it but reruns nothing.
    let f = std::fs::File::options().append(true).open(sb.case("case_00002").join("imaging.nii.gz")).unwrap();
    f.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5)).unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    assert!(of_kind(&events(&o), "done").is_empty());
}

#[test]
fn changing_stage_parameters_reruns_every_patient_and_status_says_why() {
    let sb = Sandbox::new("");
    assert!(pipeline(&["run", "--manifest", &sb.m()]).status.success());
    sb.write_manifest("spacing = [5.6, 5.6, 5.0]");
    let st = pipeline(&["status", "--manifest", &sb.m(), "--json"]);
    let rows: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    for r in rows.as_array().unwrap() {
        assert_eq!(r["state"], "stale");
        let why = if r["stage"] == "ct" { "parameter spacing" } else { "upstream" };
        assert!(r["reasons"][0].as_str().unwrap().contains(why), "{r}");
    }
    let o = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    assert_eq!(of_kind(&events(&o), "done").len(), 24);
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sb.work("case_00000", "ct").join("record.json")).unwrap()).unwrap();
    assert_eq!(rec["metrics"]["shape"], serde_json::json!([64, 48, 40]));
    assert_eq!(rec["metrics"]["orientation"], "RAS");
    let st = pipeline(&["status", "--manifest", &sb.m()]);
    assert_eq!(text(&st).matches("fresh").count(), 24, "{}", text(&st));
}

#[test]
fn patient_flag_runs_only_those_patients() {
    let sb = Sandbox::new("");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00002", "--patient", "case_00003", "--json"]);
    assert!(o.status.success());
    let done: Vec<_> = of_kind(&events(&o), "done").into_iter().map(|(p, _)| p).collect();
    assert_eq!(done.len(), 12);
    assert!(done.iter().all(|p| p == "case_00002" || p == "case_00003"));
    assert!(!sb.work("case_00000", "ct").exists());
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "nobody"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("nobody"));
}

#[test]
fn unknown_key_is_a_usage_error_naming_key_and_line() {
    let sb = Sandbox::new("resolution = 2");
    let o = pipeline(&["run", "--manifest", &sb.m()]);
    assert_eq!(o.status.code(), Some(2));
    let t = text(&o);
    assert!(t.contains("manifest.toml") && t.contains("resolution") && t.contains("line 12"), "{t}");
    let o = pipeline(&["validate", "--manifest", &sb.m()]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn missing_and_corrupt_cts_fail_their_patients_only_with_keep_going() {
    let sb = Sandbox::new("");
    std::fs::remove_file(sb.case("case_00001").join("imaging.nii.gz")).unwrap();
    let bytes = std::fs::read(sb.case("case_00002").join("imaging.nii.gz")).unwrap();
    std::fs::write(sb.case("case_00002").join("imaging.nii.gz"), &bytes[..bytes.len() / 3]).unwrap();
    // The glob no longer finds case_00001: list it explicitly so its CT is missing, not absent.
    let m = std::fs::read_to_string(sb.manifest()).unwrap()
        + "\n[[patients]]\nid = \"gone\"\nct = \"data/case_00001/imaging.nii.gz\"\n";
    std::fs::write(sb.manifest(), m).unwrap();
    let v = pipeline(&["validate", "--manifest", &sb.m()]);
    assert_eq!(v.status.code(), Some(2));
    assert!(text(&v).contains("patient gone") && text(&v).contains("case_00001/imaging.nii.gz"), "{}", text(&v));

    let o = pipeline(&["run", "--manifest", &sb.m(), "--keep-going"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("patient gone, stage ct") && t.contains("cannot be read"), "{t}");
    assert!(t.contains("patient case_00002, stage ct") && t.contains("truncated"), "{t}");
    assert!(sb.work("case_00000", "ct").join("ct.nii.gz").exists());
    assert!(sb.work("case_00003", "ct").join("ct.nii.gz").exists());
    assert!(!sb.work("case_00002", "ct").exists(), "nothing half-written where a result belongs");
    let st = pipeline(&["status", "--manifest", &sb.m(), "--patient", "case_00002"]);
    assert!(text(&st).contains("failed"), "{}", text(&st));
}

#[test]
fn without_keep_going_a_failure_stops_new_patients() {
    let sb = Sandbox::new("");
    std::fs::write(sb.case("case_00000").join("imaging.nii.gz"), b"not a CT").unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--jobs", "1"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("not gzip"), "{}", text(&o));
    assert!(text(&o).contains("3 patients were not started"), "{}", text(&o));
}

#[test]
fn labels_on_another_grid_are_an_error_with_both_shapes() {
    let sb = Sandbox::new("");
    let tiny = pipeline(&[
        "synth-ct",
        "--out",
        &sb.dir.path().join("tiny").to_string_lossy(),
        "--cases",
        "1",
        "--shape",
        "8,8,4",
    ]);
    assert!(tiny.status.success());
    std::fs::copy(
        sb.dir.path().join("tiny/case_00000/segmentation.nii.gz"),
        sb.case("case_00003").join("segmentation.nii.gz"),
    )
    .unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--keep-going"]);
    assert_eq!(o.status.code(), Some(1));
    let t = text(&o);
    assert!(t.contains("[8, 8, 4]") && t.contains("[128, 96, 40]") && t.contains("case_00003"), "{t}");
}

#[test]
fn stage_flag_stops_there_and_mesh_parameters_rerun_only_mesh() {
    let sb = Sandbox::new("");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "ct", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(of_kind(&events(&o), "done").iter().all(|(_, s)| s == "ct"));
    assert!(!sb.work("case_00000", "mesh").exists());
    let o = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    let ev = events(&o);
    assert!(of_kind(&ev, "done").iter().all(|(_, s)| s != "ct") && of_kind(&ev, "done").len() == 20);
    sb.write_manifest_with("", "decimate_ratio = 0.5");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--json"]);
    let ev = events(&o);
    assert_eq!(of_kind(&ev, "cached").len(), 8, "ct and segment are reused");
    assert!(of_kind(&ev, "done").iter().all(|(_, s)| s != "ct" && s != "segment"));
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sb.work("case_00001", "mesh").join("record.json")).unwrap()).unwrap();
    assert_eq!(rec["metrics"]["meshes"]["kidney"]["qa"]["watertight"], true);
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "nope"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn single_file_mesh_prints_qa_and_refuses_absent_labels() {
    let sb = Sandbox::new("");
    let seg = sb.case("case_00000").join("segmentation.nii.gz");
    let out = sb.dir.path().join("kidney.stl");
    let o = pipeline(&[
        "mesh",
        "--labels",
        &seg.to_string_lossy(),
        "--label",
        "1",
        "--out",
        &out.to_string_lossy(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["qa"]["watertight"], true);
    assert!(report["seconds"]["marching_cubes"].as_f64().unwrap() >= 0.0);
    assert!(std::fs::metadata(&out).unwrap().len() > 84);
    let absent = sb.dir.path().join("absent.ply");
    let o = pipeline(&["mesh", "--labels", &seg.to_string_lossy(), "--label", "9", "--out", &absent.to_string_lossy()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("label 9") && text(&o).contains("segmentation.nii.gz"), "{}", text(&o));
    assert!(!absent.exists(), "no empty file");
}

#[test]
fn inspect_reports_nifti_like_nibabel_and_fails_in_one_line() {
    let sb = Sandbox::new("");
    let ct = sb.case("case_00000").join("imaging.nii.gz");
    let o = pipeline(&["inspect", &ct.to_string_lossy(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["kind"], "nifti");
    assert_eq!(v["axcodes"], "LPS");
    assert_eq!(v["header"]["dim"], serde_json::json!([3, 128, 96, 40, 1, 1, 1, 1]));
    let bad = sb.dir.path().join("bad.nii.gz");
    std::fs::write(&bad, b"plain text").unwrap();
    let o = pipeline(&["inspect", &bad.to_string_lossy()]);
    assert_eq!(o.status.code(), Some(1));
    let t = text(&o);
    assert_eq!(t.trim().lines().count(), 1, "{t}");
    assert!(t.contains("bad.nii.gz"), "{t}");
}
