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
    // 24 patient stages and the dataset stage.
    assert_eq!(text(&st).matches("fresh").count(), 25, "{}", text(&st));
    assert!(text(&st).contains("(dataset)"), "{}", text(&st));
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

    // The dataset is built from the patients that succeeded and lists the others with why.
    let dataset: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sb.dir.path().join("out/dataset/0.1.0/dataset.json")).unwrap()).unwrap();
    let left: Vec<(String, String)> = dataset["left_out"]
        .as_array()
        .expect("left_out listed")
        .iter()
        .map(|l| (l["patient"].as_str().unwrap().to_string(), l["reason"].as_str().unwrap().to_string()))
        .collect();
    // In manifest order: the explicit patient, then the set's.
    assert_eq!(left.iter().map(|l| l.0.as_str()).collect::<Vec<_>>(), ["gone", "case_00002"], "{left:?}");
    assert!(left[0].1.contains("cannot be read"), "{left:?}");
    assert!(left[1].1.contains("stage ct failed") && left[1].1.contains("truncated"), "{left:?}");
    assert_eq!(dataset["totals"]["patients"], 0, "the sandbox has no demonstrations: no episodes, no patients");
    // A release of it needs --allow-missing, and its card lists them.
    let refused = pipeline(&["release", "--manifest", &sb.m()]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(
        text(&refused).contains("leaves out 2 patient(s)") && text(&refused).contains("--allow-missing"),
        "{}",
        text(&refused)
    );
    let released = pipeline(&["release", "--manifest", &sb.m(), "--allow-missing"]);
    assert!(released.status.success(), "{}", text(&released));
    let card = std::fs::read_to_string(sb.dir.path().join("out/releases/t-0.1.0/README.md")).unwrap();
    assert!(card.contains("## Patients left out") && card.contains("| gone |"), "{card}");
}

#[test]
fn per_patient_runs_never_touch_the_dataset() {
    let sb = Sandbox::new("");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00000", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(!sb.dir.path().join("out/dataset").exists(), "a --patient run wrote the dataset");
    let d = pipeline(&["dataset", "--manifest", &sb.m(), "--json"]);
    assert!(d.status.success(), "{}", text(&d));
    let dataset: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sb.dir.path().join("out/dataset/0.1.0/dataset.json")).unwrap()).unwrap();
    let left: Vec<&str> =
        dataset["left_out"].as_array().unwrap().iter().map(|l| l["patient"].as_str().unwrap()).collect();
    assert_eq!(left, ["case_00001", "case_00002", "case_00003"]);
    let again = pipeline(&["dataset", "--manifest", &sb.m(), "--json"]);
    let cached = events(&again).iter().any(|e| e["event"] == "cached" && e["stage"] == "shard");
    assert!(cached, "the unchanged dataset was rebuilt: {}", text(&again));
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

#[test]
fn renamed_organs_keep_their_meshes_in_the_dataset() {
    let sb = Sandbox::new("");
    let m = "[dataset]\nname = \"t\"\nversion = \"0.1.0\"\nout = \"out\"\n\n[labels]\nrenal = 1\nmass = 2\ncyst = 3\n\n\
             [stages.scene]\nkidney_organ = \"renal\"\ntumour_organ = \"mass\"\n\n[[patients]]\nid = \"case_00000\"\n\
             ct = \"data/case_00000/imaging.nii.gz\"\nlabels = \"data/case_00000/segmentation.nii.gz\"\n\
             demos = { synthetic = { episodes = 1, seed = 1 } }\n";
    std::fs::write(sb.manifest(), m).unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m()]);
    assert!(o.status.success(), "{}", text(&o));
    let scenes = sb.dir.path().join("out/dataset/0.1.0/scenes/case_00000");
    for f in ["renal_target.obj", "renal_target.stl", "mass_target.obj", "mass_target.stl", "scene.json", "scene.scn"] {
        assert!(scenes.join(f).is_file(), "{f} is not in the dataset");
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sb.dir.path().join("out/dataset/0.1.0/dataset.json")).unwrap()).unwrap();
    let listed = manifest.to_string();
    assert!(
        listed.contains("scenes/case_00000/renal_target.obj") && listed.contains("scenes/case_00000/mass_target.stl")
    );
    assert_eq!(manifest["episodes"].as_array().map(Vec::len), Some(1), "{listed}");
    // The episode's MCAP shows both bodies under their organ names (the /scene SceneUpdate).
    let mcap =
        std::fs::read_dir(sb.dir.path().join("out/dataset/0.1.0/mcap/case_00000")).unwrap().next().unwrap().unwrap();
    let bytes = std::fs::read(mcap.path()).unwrap();
    let scene: Vec<u8> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/scene")
        .flat_map(|m| m.data.into_owned())
        .collect();
    let has = |s: &str| scene.windows(s.len()).any(|w| w == s.as_bytes());
    assert!(!scene.is_empty() && has("renal") && has("mass"), "the MCAP scene does not name both organs");
}

#[test]
fn status_shows_the_dataset_stage() {
    let sb = Sandbox::new("");
    let before = pipeline(&["status", "--manifest", &sb.m(), "--json"]);
    let rows: serde_json::Value = serde_json::from_slice(&before.stdout).unwrap();
    let dataset = |rows: &serde_json::Value| {
        rows.as_array().unwrap().iter().find(|r| r["patient"] == "(dataset)").cloned().expect("a dataset row")
    };
    assert_eq!(dataset(&rows)["stage"], "shard");
    assert_eq!(dataset(&rows)["state"], "missing");
    assert!(pipeline(&["run", "--manifest", &sb.m()]).status.success());
    let after: serde_json::Value =
        serde_json::from_slice(&pipeline(&["status", "--manifest", &sb.m(), "--json"]).stdout).unwrap();
    assert_eq!(dataset(&after)["state"], "fresh", "{after}");
    let m = std::fs::read_to_string(sb.manifest())
        .unwrap()
        .replace("version = \"0.1.0\"", "version = \"0.1.0\"\ndescription = \"changed\"");
    std::fs::write(sb.manifest(), m).unwrap();
    let changed: serde_json::Value =
        serde_json::from_slice(&pipeline(&["status", "--manifest", &sb.m(), "--json"]).stdout).unwrap();
    assert_eq!(dataset(&changed)["state"], "stale", "{changed}");
}
