//! `pipeline init --kits` on a generated 60-case folder in the KiTS23 layout: the manifest it writes
//! gives every case synthetic demonstrations, and one corrupt CT among them leaves a dataset of the
//! other 59 patients that lists it, with exit code 1.

use std::path::Path;
use surgforge_tests::*;

fn json_file(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

#[test]
fn sixty_kits_cases_with_one_corrupt_ct_give_fifty_nine_patients() {
    let dir = tempfile::tempdir().unwrap();
    let cases = dir.path().join("kits23/dataset");
    let o = pipeline(&[
        "synth-ct",
        "--out",
        &cases.to_string_lossy(),
        "--cases",
        "60",
        "--shape",
        "48,40,16",
        "--spacing",
        "4,4,6",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    std::fs::write(cases.join("case_00007/imaging.nii.gz"), b"not a CT").unwrap();

    let manifest = dir.path().join("kits23.toml");
    let m = manifest.to_string_lossy().into_owned();
    let o = pipeline(&["init", "--kits", &dir.path().join("kits23").to_string_lossy(), "--out", &m, "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (report["layout"].as_str(), report["cases"].as_u64(), report["labelled"].as_u64(), report["patients"].as_u64()),
        (Some("KiTS23"), Some(60), Some(60), Some(60)),
        "{report}"
    );
    let again = pipeline(&["init", "--kits", &dir.path().join("kits23").to_string_lossy(), "--out", &m]);
    assert_eq!(again.status.code(), Some(2), "an existing manifest is kept without --force: {}", text(&again));

    // Small, quick demonstrations (the defaults render 640 × 480).
    let mut text_m = std::fs::read_to_string(&manifest).unwrap();
    text_m +=
        "\n[stages.expert]\nwidth = 32\nheight = 32\ncut_speed_mm_s = 40.0\nmove_speed_mm_s = 80.0\nhold_s = 0.2\n";
    std::fs::write(&manifest, text_m).unwrap();

    let o = pipeline(&["run", "--manifest", &m, "--keep-going"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("case_00007"), "{}", text(&o));
    let dataset = json_file(&dir.path().join("build/kits23/dataset/0.1.0/dataset.json"));
    let left = dataset["left_out"].as_array().unwrap();
    assert_eq!(left.len(), 1, "{left:?}");
    assert_eq!(left[0]["patient"], "case_00007");
    assert!(left[0]["reason"].as_str().unwrap().contains("imaging.nii.gz"), "{left:?}");
    let mut patients: Vec<&str> =
        dataset["episodes"].as_array().unwrap().iter().map(|e| e["patient_id"].as_str().unwrap()).collect();
    patients.dedup();
    assert_eq!(patients.len(), 59, "one synthetic episode for each good case: {patients:?}");
    assert!(!patients.contains(&"case_00007"));

    let refused = pipeline(&["release", "--manifest", &m]);
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused));
    let o = pipeline(&["release", "--manifest", &m, "--allow-missing"]);
    assert!(o.status.success(), "{}", text(&o));
    let card = std::fs::read_to_string(dir.path().join("build/kits23/releases/kits23-0.1.0/README.md")).unwrap();
    assert!(card.contains("## Patients left out") && card.contains("case_00007"), "{card}");
}

#[test]
fn kits19_layout_routes_unlabelled_cases_to_the_unet_or_skips_them() {
    let dir = tempfile::tempdir().unwrap();
    let cases = dir.path().join("kits19/data");
    let o = pipeline(&["synth-ct", "--out", &cases.to_string_lossy(), "--cases", "3", "--shape", "16,16,8"]);
    assert!(o.status.success(), "{}", text(&o));
    std::fs::remove_file(cases.join("case_00002/segmentation.nii.gz")).unwrap();
    let kits = dir.path().join("kits19").to_string_lossy().into_owned();
    let skip = dir.path().join("skip.toml").to_string_lossy().into_owned();
    let o = pipeline(&["init", "--kits", &kits, "--out", &skip, "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((report["layout"].as_str(), report["patients"].as_u64()), (Some("KiTS19"), Some(2)), "{report}");

    let unet = dir.path().join("unet.toml").to_string_lossy().into_owned();
    let no_model = pipeline(&["init", "--kits", &kits, "--out", &unet, "--without-labels", "unet"]);
    assert_eq!(no_model.status.code(), Some(2), "{}", text(&no_model));
    let model = repo().join("sample-data/models/phantom-v2").to_string_lossy().into_owned();
    let o = pipeline(&["init", "--kits", &kits, "--out", &unet, "--without-labels", "unet", "--model", &model]);
    assert!(o.status.success(), "{}", text(&o));
    let o = pipeline(&["validate", "--manifest", &unet, "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("\"patients\": 3") || text(&o).contains("\"patients\":3"), "{}", text(&o));
}
