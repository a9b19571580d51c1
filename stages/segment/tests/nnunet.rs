//! nnU-Net v2 result folders (fixtures/make_nnunet.py: nnU-Net's own network builder, random weights,
//! checkpoints as its trainer saves them, labels from the real `nnUNetPredictor`): imported, they
//! segment the fixture CT with exactly nnU-Net's labels; broken folders give errors naming the file.

use std::path::{Path, PathBuf};
use surgforge_ct::nifti;
use surgforge_segment::inference::Kernels;
use surgforge_segment::nnunet::{ImportOptions, import_nnunet};
use surgforge_segment::*;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/nnunet")
}

const KITS: &str = "Dataset901_TinyKits/nnUNetTrainer__nnUNetPlans__3d_fullres";
const RESENC: &str = "Dataset902_TinyResEnc/nnUNetTrainer__nnUNetResEncUNetMPlans__3d_fullres";

fn nnunet_options() -> InferenceOptions {
    InferenceOptions { overlap: 0.5, mirroring: true, require_kidney: false, ..InferenceOptions::default() }
}

/// Imports `folder`, segments the fixture CT, and counts the voxels whose label differs from
/// nnU-Net's.
fn segment_like_nnunet(folder: &str, seg: &str, folds: usize, class: &str) -> Model {
    let out = tempfile::tempdir().unwrap();
    let imported = import_nnunet(&fixtures().join(folder), &ImportOptions::default(), &out.path().join("model"))
        .expect("the folder imports");
    assert_eq!(imported.folds.len(), folds);
    assert!(imported.network_class_name.ends_with(class), "{}", imported.network_class_name);
    assert_eq!(imported.trainer, "nnUNetTrainer");
    let model = Model::load(&out.path().join("model"), &cpu_device()).expect("the imported model loads");
    assert_eq!(model.description.preparation, Preparation::Nnunet);
    assert_eq!(model.description.mirror_axes, vec![0, 1, 2]);
    assert_eq!(model.ensemble.len(), folds - 1);
    let ct = nifti::read_hu(&fixtures().join("ct.nii.gz")).unwrap();
    let want = surgforge_ct::stage::read_label_map(&fixtures().join(seg)).unwrap();
    // Through our CPU kernels and through burn's operators.
    for kernels in [Kernels::Auto, Kernels::Burn] {
        let labels = segment(&ct, &model, &InferenceOptions { kernels, ..nnunet_options() }).expect("segments");
        assert_eq!(labels.dims, want.dims);
        let differ = labels.data.iter().zip(&want.data).filter(|(a, b)| a != b).count();
        let mut counts = [0usize; 4];
        labels.data.iter().for_each(|&v| counts[v.min(3) as usize] += 1);
        eprintln!(
            "{folder}, {kernels:?}: {differ} of {} voxels differ from nnU-Net's; ours per label {counts:?}",
            want.data.len()
        );
        assert_eq!(differ, 0, "{kernels:?}: labels differ from nnU-Net's at {differ} voxels");
    }
    model
}

#[test]
fn a_plain_unet_with_regions_and_two_folds_segments_as_nnunet_does() {
    let model = segment_like_nnunet(KITS, "Dataset901_TinyKits.seg.nii.gz", 2, "PlainConvUNet");
    let regions: Vec<(&str, u8)> = model.description.regions.iter().map(|r| (r.name.as_str(), r.value)).collect();
    assert_eq!(regions, vec![("kidney", 1), ("masses", 3), ("tumor", 2)]);
    let n = &model.description.normalization;
    assert_eq!((n.clip_hu, n.mean, n.std), ([-72.0, 305.0], 103.5, 71.25));
}

#[test]
fn a_residual_encoder_unet_segments_as_nnunet_does() {
    let model = segment_like_nnunet(RESENC, "Dataset902_TinyResEnc.seg.nii.gz", 1, "ResidualEncoderUNet");
    assert!(model.description.architecture.is_residual());
    assert!(model.description.regions.is_empty());
    let names: Vec<&str> = model.description.labels.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, vec!["background", "kidney", "tumor", "cyst"]);
}

#[test]
fn importing_twice_gives_the_same_bytes() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    for d in [&a, &b] {
        import_nnunet(&fixtures().join(KITS), &ImportOptions::default(), &d.path().join("m")).unwrap();
    }
    for f in ["model.json", "fold_0.safetensors", "fold_1.safetensors"] {
        let x = std::fs::read(a.path().join("m").join(f)).unwrap();
        let y = std::fs::read(b.path().join("m").join(f)).unwrap();
        assert!(x == y, "{f} differs between two imports");
    }
}

/// A copy of the KiTS fixture folder to break.
fn copy_of_kits() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dst = tmp.path().join("results");
    let src = fixtures().join(KITS);
    for rel in ["plans.json", "dataset.json", "fold_0/checkpoint_final.pth", "fold_1/checkpoint_final.pth"] {
        let to = dst.join(rel);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(src.join(rel), to).unwrap();
    }
    (tmp, dst)
}

fn import_error(dir: &Path, opts: &ImportOptions) -> String {
    let out = dir.parent().unwrap().join("out");
    let e = import_nnunet(dir, opts, &out).expect_err("a broken folder").to_string();
    assert!(!out.exists(), "nothing is left where the model would be");
    e
}

#[test]
fn broken_folders_name_the_file() {
    let (_tmp, dir) = copy_of_kits();
    // A fold that is not there.
    let opts = ImportOptions { folds: Some(vec!["0".into(), "3".into()]), ..ImportOptions::default() };
    let e = import_error(&dir, &opts);
    assert!(e.contains("fold_3/checkpoint_final.pth") && e.contains("does not exist"), "{e}");
    // A configuration the plans do not have, and a cascade stage.
    let e = import_error(&dir, &ImportOptions { configuration: "2d".into(), ..ImportOptions::default() });
    assert!(e.contains("plans.json") && e.contains("no configuration \"2d\""), "{e}");
    let e =
        import_error(&dir, &ImportOptions { configuration: "3d_cascade_fullres".into(), ..ImportOptions::default() });
    assert!(e.contains("plans.json") && e.contains("cascade"), "{e}");
    // A truncated checkpoint.
    let ckpt = dir.join("fold_1/checkpoint_final.pth");
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 2]).unwrap();
    let e = import_error(&dir, &ImportOptions::default());
    assert!(e.contains("fold_1/checkpoint_final.pth"), "{e}");
    std::fs::write(&ckpt, &bytes).unwrap();
    // A checkpoint of another network (fold 0 of the ResEnc folder).
    std::fs::copy(fixtures().join(RESENC).join("fold_0/checkpoint_final.pth"), &ckpt).unwrap();
    let e = import_error(&dir, &ImportOptions::default());
    assert!(e.contains("fold_1/checkpoint_final.pth") && e.contains("PlainConvUNet"), "{e}");
    std::fs::write(&ckpt, &bytes).unwrap();
    // An architecture class the importer does not build.
    let plans_path = dir.join("plans.json");
    let plans = std::fs::read_to_string(&plans_path).unwrap();
    std::fs::write(&plans_path, plans.replace("architectures.unet.PlainConvUNet", "architectures.swin.SwinUNETR"))
        .unwrap();
    let e = import_error(&dir, &ImportOptions::default());
    assert!(e.contains("plans.json") && e.contains("SwinUNETR"), "{e}");
    std::fs::remove_file(&plans_path).unwrap();
    let e = import_error(&dir, &ImportOptions::default());
    assert!(e.contains("plans.json") && e.contains("does not exist"), "{e}");
}
