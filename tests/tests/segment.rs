//! The segment stage and the U-Net commands, on the sample patients with the shipped phantom model.

use surgforge_tests::*;

fn model() -> String {
    repo().join("sample-data/models/phantom-v2").to_string_lossy().into_owned()
}

/// Phantoms made by `synth-ct --out dir/data <synth_args>`, and `dir/m.toml` naming them as labelled
/// patients, with `labels` as its `[labels]` and `stages` (whole tables) before the patient set.
fn phantom_manifest(dir: &std::path::Path, synth_args: &[&str], labels: &str, stages: &str) -> std::path::PathBuf {
    let data = dir.join("data");
    let o = pipeline(&[&["synth-ct", "--out", data.to_str().unwrap()], synth_args].concat());
    assert!(o.status.success(), "{}", text(&o));
    let manifest = dir.join("m.toml");
    std::fs::write(
        &manifest,
        format!(
            "[dataset]\nname = \"e\"\nversion = \"0.1.0\"\nout = \"out\"\n\n[labels]\n{labels}\n\n{stages}\
             [[patient_sets]]\nglob = \"data/case_*/imaging.nii.gz\"\nid_from = \"{{parent}}\"\nlabels = \"{{dir}}/segmentation.nii.gz\"\n"
        ),
    )
    .unwrap();
    manifest
}

/// Appends `[stages.segment]` with `body` to the sandbox's manifest.
fn with_segment(sb: &Sandbox, body: &str) {
    let mut m = std::fs::read_to_string(sb.manifest()).unwrap();
    m.push_str(&format!("\n[stages.segment]\n{body}\n"));
    std::fs::write(sb.manifest(), m).unwrap();
}

fn record(sb: &Sandbox, patient: &str, stage: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(sb.work(patient, stage).join("record.json")).unwrap()).unwrap()
}

#[test]
fn unet_labels_feed_the_meshes_and_the_record_holds_dice_against_the_provided_labels() {
    let sb = Sandbox::new("");
    let copy = sb.dir.path().join("model");
    std::fs::create_dir(&copy).unwrap();
    for f in ["model.json", "weights.safetensors"] {
        std::fs::copy(std::path::Path::new(&model()).join(f), copy.join(f)).unwrap();
    }
    with_segment(&sb, "method = \"unet\"\nmodel = \"model\"");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00001", "--stage", "mesh", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let rec = record(&sb, "case_00001", "segment");
    assert_eq!(rec["metrics"]["method"], "unet");
    let eval = &rec["metrics"]["evaluation"];
    assert!(eval["kidney"]["dice"].as_f64().unwrap() > 0.9, "{eval}");
    assert!(eval["kidney"]["hd95_mm"].as_f64().unwrap() < 10.0, "{eval}");
    assert!(eval["tumor"]["dice"].as_f64().is_some(), "{eval}");
    let labels = sb.work("case_00001", "segment").join("labels.nii.gz");
    let provided = sb.work("case_00001", "ct").join("labels.nii.gz");
    assert_ne!(std::fs::read(&labels).unwrap(), std::fs::read(&provided).unwrap(), "the U-Net's own labels");
    assert_eq!(record(&sb, "case_00001", "mesh")["metrics"]["meshes"]["kidney"]["qa"]["watertight"], true);

    // The model is an input by content, not by path: a moved copy reruns nothing ...
    let moved = sb.dir.path().join("moved-model");
    std::fs::rename(&copy, &moved).unwrap();
    let m = std::fs::read_to_string(sb.manifest()).unwrap().replace("model = \"model\"", "model = \"moved-model\"");
    std::fs::write(sb.manifest(), m).unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00001", "--stage", "mesh", "--json"]);
    assert!(o.status.success() && of_kind(&events(&o), "done").is_empty(), "{}", text(&o));
    let copy = moved;
    // ... and changing its weights reruns segment and what follows, nothing upstream.
    let mut w = std::fs::read(copy.join("weights.safetensors")).unwrap();
    let last = w.len() - 1;
    w[last] ^= 0x01;
    std::fs::write(copy.join("weights.safetensors"), w).unwrap();
    let st = pipeline(&["status", "--manifest", &sb.m(), "--patient", "case_00001", "--json"]);
    let rows: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    let seg = rows.as_array().unwrap().iter().find(|r| r["stage"] == "segment").unwrap();
    assert_eq!(seg["state"], "stale", "{seg}");
    assert!(seg["reasons"][0].as_str().unwrap().contains("model"), "{seg}");
    let ct = rows.as_array().unwrap().iter().find(|r| r["stage"] == "ct").unwrap();
    assert_eq!(ct["state"], "fresh", "{ct}");
}

#[test]
fn provided_labels_pass_through_unchanged_and_are_required() {
    let sb = Sandbox::new("");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00002", "--stage", "segment", "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(sb.work("case_00002", "segment").join("labels.nii.gz")).unwrap(),
        std::fs::read(sb.work("case_00002", "ct").join("labels.nii.gz")).unwrap()
    );
    assert_eq!(record(&sb, "case_00002", "segment")["metrics"]["method"], "provided");
    assert!(record(&sb, "case_00002", "segment")["metrics"]["evaluation"].is_null());

    // With a model named, "provided" still passes the labels on, and the model is evaluated beside them.
    let evaluated = Sandbox::new("");
    with_segment(&evaluated, &format!("model = {:?}", model()));
    let o = pipeline(&["run", "--manifest", &evaluated.m(), "--patient", "case_00002", "--stage", "segment"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        std::fs::read(evaluated.work("case_00002", "segment").join("labels.nii.gz")).unwrap(),
        std::fs::read(evaluated.work("case_00002", "ct").join("labels.nii.gz")).unwrap()
    );
    let rec = record(&evaluated, "case_00002", "segment");
    assert!(rec["metrics"]["evaluation"]["kidney"]["dice"].as_f64().unwrap() > 0.9, "{rec}");
    assert_eq!(rec["metrics"]["unet"]["model"], "phantom-v2");

    // A patient without labels cannot use "provided": its error names the patient, the stage and why.
    let m = std::fs::read_to_string(sb.manifest()).unwrap();
    let m = m.replace("labels = \"{dir}/segmentation.nii.gz\"\n", "");
    std::fs::write(sb.manifest(), m).unwrap();
    let o = pipeline(&["run", "--manifest", &sb.m(), "--patient", "case_00002", "--stage", "segment"]);
    assert_eq!(o.status.code(), Some(1));
    let t = text(&o);
    assert!(t.contains("case_00002") && t.contains("segment") && t.contains("no `labels`"), "{t}");
}

#[test]
fn bad_models_fail_their_patients_with_clear_errors() {
    let sb = Sandbox::new("");
    // No model named.
    with_segment(&sb, "method = \"unet\"");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "segment"]);
    assert_ne!(o.status.code(), Some(0));
    assert!(text(&o).contains("needs `model"), "{}", text(&o));

    // A model directory that does not exist: the error names its model.json.
    let sb = Sandbox::new("");
    with_segment(&sb, "method = \"unet\"\nmodel = \"nowhere\"");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "segment", "--keep-going"]);
    assert_eq!(o.status.code(), Some(1));
    let t = text(&o);
    assert!(t.contains("nowhere/model.json") && t.contains("cannot be read"), "{t}");

    // A corrupt weights file.
    let sb = Sandbox::new("");
    let dir = sb.dir.path().join("broken");
    std::fs::create_dir(&dir).unwrap();
    std::fs::copy(std::path::Path::new(&model()).join("model.json"), dir.join("model.json")).unwrap();
    std::fs::write(dir.join("weights.safetensors"), b"not safetensors").unwrap();
    with_segment(&sb, "method = \"unet\"\nmodel = \"broken\"");
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "segment", "--patient", "case_00000"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("weights.safetensors"), "{}", text(&o));

    // Labels that differ from the manifest's.
    let sb = Sandbox::new("");
    let m = std::fs::read_to_string(sb.manifest()).unwrap().replace("cyst = 3", "cyst = 4");
    std::fs::write(sb.manifest(), m).unwrap();
    with_segment(&sb, &format!("method = \"unet\"\nmodel = {:?}", model()));
    let o = pipeline(&["run", "--manifest", &sb.m(), "--stage", "segment", "--patient", "case_00000"]);
    assert_eq!(o.status.code(), Some(1));
    let t = text(&o);
    assert!(t.contains("do not match") && t.contains("cyst = 4"), "{t}");
}

#[test]
fn single_file_segment_writes_labels_on_the_ct_grid() {
    let sb = Sandbox::new("");
    let ct = sb.case("case_00003").join("imaging.nii.gz");
    let out = sb.dir.path().join("seg.nii.gz");
    let o = pipeline(&[
        "segment",
        "--ct",
        ct.to_str().unwrap(),
        "--model",
        &model(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["shape"], serde_json::json!([128, 96, 40]));
    assert!(report["labels"]["1"]["voxels"].as_u64().unwrap() > 1000, "{report}");
    assert!(out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(sb.dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // An all-air CT is refused with a message, not a crash or an empty file.
    let air = sb.dir.path().join("air.nii.gz");
    let vol = surgforge_ct::Volume::filled([32, 32, 8], surgforge_ct::volume::IDENTITY, -1000i16);
    surgforge_ct::nifti::write(&air, &vol).unwrap();
    let out2 = sb.dir.path().join("air-seg.nii.gz");
    let o = pipeline(&["segment", "--ct", air.to_str().unwrap(), "--model", &model(), "--out", out2.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("only air"), "{}", text(&o));
    assert!(!out2.exists());
}

/// The CI bar: the shipped model's mean Dice ≥ 0.90 (kidney) and ≥ 0.75 (tumour) on three
/// phantoms it never saw (the full table on ten is in stages/segment/README.md).
#[test]
fn segmenter_eval_on_three_unseen_phantoms_meets_the_ci_bar() {
    let dir = tempfile::tempdir().unwrap();
    // Seeds 2000.. were never used in training (100–119) or in the model's own evaluation (1000–1009).
    let manifest = phantom_manifest(
        dir.path(),
        &["--cases", "3", "--seed", "2000", "--shape", "128,96,40", "--spacing", "2.8,2.8,5.0", "--cyst"],
        "kidney = 1\ntumor = 2\ncyst = 3",
        &format!("[stages.segment]\nmethod = \"unet\"\nmodel = {:?}\n\n", model()),
    );
    let o = pipeline(&["segmenter", "eval", "--manifest", manifest.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let table: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(table["rows"].as_array().unwrap().len(), 3);
    let kidney = table["mean_dice"]["kidney"].as_f64().unwrap();
    assert!(kidney >= 0.90, "mean kidney Dice {kidney}: {table}");
    let tumour = table["mean_dice"]["tumor"].as_f64().unwrap();
    assert!(tumour >= 0.75, "mean tumour Dice {tumour}: {table}");
    for row in table["rows"].as_array().unwrap() {
        let k = &row["labels"]["kidney"];
        assert!(k["hd95_mm"].as_f64().unwrap() < 10.0, "{row}");
        let t = &row["labels"]["tumor"];
        assert!((0.0..=1.0).contains(&t["dice"].as_f64().unwrap()), "{row}");
        assert!(t["provided_voxels"].as_u64().unwrap() > 0, "every phantom has a tumour: {row}");
    }
    let plain = pipeline(&["segmenter", "eval", "--manifest", manifest.to_str().unwrap()]);
    let t = text(&plain);
    assert!(t.contains("case_00002") && t.contains("mean") && t.contains("kidney Dice"), "{t}");
}

#[test]
fn segmenter_train_writes_a_loadable_model_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = phantom_manifest(
        dir.path(),
        &["--cases", "3", "--seed", "7", "--shape", "48,40,16", "--spacing", "7,7,12"],
        "kidney = 1\ntumor = 2",
        "",
    );
    let config = dir.path().join("train.toml");
    std::fs::write(
        &config,
        "patch_size = [8, 16, 16]\niterations_per_epoch = 2\nbatch_size = 1\nvalidation_cases = 1\n\
         [architecture]\ninput_channels = 1\nnum_classes = 3\nfeatures_per_stage = [4, 8]\n\
         kernel_sizes = [[1, 3, 3], [3, 3, 3]]\nstrides = [[1, 1, 1], [2, 2, 2]]\nn_conv_per_stage = [1, 1]\n\
         n_conv_per_stage_decoder = [1]\n",
    )
    .unwrap();
    let out = dir.path().join("trained");
    let train = |epochs: &str| {
        pipeline(&[
            "segmenter",
            "train",
            "--manifest",
            manifest.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--epochs",
            epochs,
            "--name",
            "tiny",
            "--out",
            out.to_str().unwrap(),
            "--json",
        ])
    };
    let o = train("1");
    assert!(o.status.success(), "{}", text(&o));
    assert!(events(&o).iter().any(|e| e["event"] == "epoch"), "{}", text(&o));
    let o = train("2");
    assert!(o.status.success(), "{}", text(&o));
    assert!(events(&o).iter().any(|e| e["event"] == "resumed" && e["epoch"] == 1), "{}", text(&o));
    let desc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("model/model.json")).unwrap()).unwrap();
    assert_eq!(desc["name"], "tiny");
    let names: Vec<&str> = desc["labels"].as_array().unwrap().iter().map(|l| l["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["background", "kidney", "tumor"]);
    // The trained model segments a CT through the single-file command.
    let seg = dir.path().join("seg.nii.gz");
    let o = pipeline(&[
        "segment",
        "--ct",
        dir.path().join("data/case_00000/imaging.nii.gz").to_str().unwrap(),
        "--model",
        out.join("model").to_str().unwrap(),
        "--out",
        seg.to_str().unwrap(),
    ]);
    // Two tiny epochs may find no kidney yet; either way the answer is a labels file or a clear error.
    assert!(o.status.success() || text(&o).contains("holds no kidney"), "{}", text(&o));
}

/// `pipeline segmenter import-nnunet` on the nnU-Net fixture folder (stages/segment/fixtures/
/// make_nnunet.py), then `pipeline segment` with it: nnUNetPredictor's labels, voxel for voxel; a
/// folder without plans is refused naming the file.
#[test]
fn an_imported_nnunet_folder_segments_through_the_commands_as_nnunet_does() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = repo().join("stages/segment/fixtures/nnunet");
    let folder = fixtures.join("Dataset902_TinyResEnc/nnUNetTrainer__nnUNetResEncUNetMPlans__3d_fullres");
    let model = dir.path().join("resenc");
    let o =
        pipeline(&["segmenter", "import-nnunet", folder.to_str().unwrap(), "--out", model.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let imported: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(imported["folds"], serde_json::json!(["0"]));
    assert!(imported["network_class_name"].as_str().unwrap().ends_with("ResidualEncoderUNet"), "{imported}");
    let out = dir.path().join("pred.nii.gz");
    let o = pipeline(&[
        "segment",
        "--ct",
        fixtures.join("ct.nii.gz").to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--mirroring",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let ours = surgforge_ct::stage::read_label_map(&out).unwrap();
    let theirs = surgforge_ct::stage::read_label_map(&fixtures.join("Dataset902_TinyResEnc.seg.nii.gz")).unwrap();
    assert_eq!(ours.dims, theirs.dims);
    let differ = ours.data.iter().zip(&theirs.data).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "{differ} voxels differ from nnUNetPredictor's labels");
    let o = pipeline(&["segmenter", "import-nnunet", dir.path().to_str().unwrap(), "--out", model.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("plans.json") && t.contains("does not exist"), "{t}");
    assert!(model.join("model.json").is_file(), "a failed import leaves the model that was there");
}
