//! Model files (round trip, clear errors), the inference path on phantoms, training with resume.

use std::collections::BTreeMap;
use surgforge_ct::phantom::{PhantomParams, make_phantom};
use surgforge_ct::volume::IDENTITY;
use surgforge_ct::{LabelMap, Volume};
use surgforge_segment::augment::Augmentation;
use surgforge_segment::model::{MODEL_FORMAT, MODEL_FORMAT_VERSION};
use surgforge_segment::train::kits_labels;
use surgforge_segment::*;

fn small_description() -> ModelDescription {
    let mut arch = UNetConfig::plain_3d(1, 4, &[4, 8]);
    arch.strides = vec![[1, 1, 1], [1, 2, 2]];
    arch.kernel_sizes = vec![[1, 3, 3], [3, 3, 3]];
    ModelDescription {
        format: MODEL_FORMAT.into(),
        format_version: MODEL_FORMAT_VERSION,
        name: "test".into(),
        architecture: arch,
        patch_size: [8, 16, 16],
        spacing_mm: [8.0, 5.6, 5.6],
        normalization: Normalization { clip_hu: [-200.0, 300.0], percentiles: [0.5, 99.5], mean: 60.0, std: 80.0 },
        labels: kits_labels(),
        mirror_axes: vec![0, 1, 2],
        weights: "weights.safetensors".into(),
        ensemble: Vec::new(),
        regions: Vec::new(),
        preparation: Preparation::Surgforge,
        provenance: serde_json::Value::Null,
    }
}

fn small_phantom(seed: u64) -> (Volume<i16>, LabelMap) {
    let p = make_phantom(&PhantomParams {
        shape: [48, 36, 16],
        spacing: [5.6, 5.6, 8.0],
        seed,
        cyst: true,
        noise_hu: 20.0,
    });
    (p.ct, p.labels)
}

#[test]
fn model_round_trips_through_its_directory() {
    let dir = tempfile::tempdir().unwrap();
    let device = cpu_device();
    let model = Model::new(small_description(), device.clone()).unwrap();
    model.save(dir.path()).unwrap();
    let back = Model::load(dir.path(), &device).unwrap();
    assert_eq!(back.description, model.description);
    // Same weights: same logits.
    let (ct, _) = small_phantom(3);
    let opts = InferenceOptions { require_kidney: false, ..InferenceOptions::default() };
    assert_eq!(segment(&ct, &model, &opts).unwrap(), segment(&ct, &back, &opts).unwrap());
    // model.json itself is accepted as the path too.
    Model::load(&dir.path().join("model.json"), &device).unwrap();
}

#[test]
fn missing_and_corrupt_model_files_are_clear_errors() {
    let device = cpu_device();
    let dir = tempfile::tempdir().unwrap();
    let err = Model::load(&dir.path().join("nope"), &device).unwrap_err().to_string();
    assert!(err.contains("does not exist"), "{err}");

    let model = Model::new(small_description(), device.clone()).unwrap();
    model.save(dir.path()).unwrap();
    let weights = dir.path().join("weights.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let err = Model::load(dir.path(), &device).unwrap_err().to_string();
    assert!(err.contains("weights.safetensors"), "{err}");

    std::fs::remove_file(&weights).unwrap();
    let err = Model::load(dir.path(), &device).unwrap_err().to_string();
    assert!(err.contains("weights.safetensors") && err.contains("does not exist"), "{err}");

    // Weights of another architecture.
    let mut other = small_description();
    other.architecture.features_per_stage = vec![4, 16];
    Model::new(other, device.clone()).unwrap().save(dir.path()).unwrap();
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("model.json")).unwrap()).unwrap();
    json["architecture"]["features_per_stage"] = serde_json::json!([4, 8]);
    std::fs::write(dir.path().join("model.json"), json.to_string()).unwrap();
    let err = Model::load(dir.path(), &device).unwrap_err().to_string();
    assert!(err.contains("weights.safetensors"), "{err}");

    std::fs::write(dir.path().join("model.json"), "{\"format\": 3").unwrap();
    let err = Model::load(dir.path(), &device).unwrap_err().to_string();
    assert!(err.contains("model.json") && err.contains("not a model description"), "{err}");

    json["labels"] = serde_json::json!([{"name": "background", "value": 0}]);
    std::fs::write(dir.path().join("model.json"), json.to_string()).unwrap();
    let err = Model::load(dir.path(), &device).unwrap_err().to_string();
    assert!(err.contains("labels"), "{err}");
}

#[test]
fn labels_must_match_the_manifest() {
    let model = Model::new(small_description(), cpu_device()).unwrap();
    let mut expected: BTreeMap<String, u8> =
        [("kidney", 1), ("tumor", 2), ("cyst", 3)].map(|(k, v)| (k.to_string(), v)).into();
    model.check_labels(&expected).unwrap();
    expected.insert("tumor".into(), 4);
    let err = model.check_labels(&expected).unwrap_err().to_string();
    assert!(err.contains("tumor = 2") && err.contains("tumor = 4"), "{err}");
}

#[test]
fn all_air_and_empty_volumes_are_errors() {
    let model = Model::new(small_description(), cpu_device()).unwrap();
    let air = Volume::filled([20, 20, 10], IDENTITY, -1000i16);
    let opts = InferenceOptions::default();
    assert!(matches!(segment(&air, &model, &opts), Err(SegmentError::EmptyVolume { .. })));
    let empty = Volume { dims: [0, 0, 0], affine: IDENTITY, data: vec![] };
    assert!(matches!(segment(&empty, &model, &opts), Err(SegmentError::EmptyVolume { .. })));
}

#[test]
fn labels_come_back_on_the_ct_grid_with_and_without_mirroring() {
    let model = Model::new(small_description(), cpu_device()).unwrap();
    let (ct, _) = small_phantom(5);
    for mirroring in [false, true] {
        let opts = InferenceOptions { mirroring, require_kidney: false, ..InferenceOptions::default() };
        let labels = segment(&ct, &model, &opts).unwrap();
        assert!(labels.same_grid(&ct, 0.0));
        assert!(labels.data.iter().all(|&v| v <= 3));
    }
    let params = SegmentParams { overlap: 1.5, ..SegmentParams::default() };
    assert!(params.inference_options().is_err());
}

#[test]
fn training_learns_resumes_and_writes_a_loadable_model() {
    let cases: Vec<_> = (10..14).map(small_phantom).collect();
    let mut arch = UNetConfig::plain_3d(1, 4, &[4, 8]);
    arch.strides = vec![[1, 1, 1], [1, 2, 2]];
    arch.kernel_sizes = vec![[1, 3, 3], [3, 3, 3]];
    let cfg = TrainConfig {
        name: "tiny".into(),
        architecture: arch,
        patch_size: [8, 16, 16],
        spacing_mm: Some([8.0, 5.6, 5.6]),
        epochs: 1,
        iterations_per_epoch: 3,
        batch_size: 2,
        validation_cases: 1,
        validation_overlap: 0.0,
        augmentation: Augmentation::default(),
        ..TrainConfig::default()
    };
    let out = tempfile::tempdir().unwrap();
    let mut events = Vec::new();
    let s = train(&cases, &cfg, out.path(), |e| events.push(e)).unwrap();
    assert_eq!(s.epochs, 1);
    assert!(events.iter().any(|e| matches!(e, TrainEvent::Epoch(r) if r.validation_dice.len() == 3)));
    // Resume for a second epoch.
    let cfg2 = TrainConfig { epochs: 2, ..cfg.clone() };
    let mut resumed = false;
    let s2 = train(&cases, &cfg2, out.path(), |e| resumed |= matches!(e, TrainEvent::Resumed { epoch: 1 })).unwrap();
    assert!(resumed);
    assert_eq!(s2.epochs, 2);
    assert_eq!(s2.history.len(), 2);
    let model = Model::load(&s2.model_dir, &cpu_device()).unwrap();
    assert_eq!(model.description.name, "tiny");
    // Another configuration cannot resume this checkpoint.
    let cfg3 = TrainConfig { batch_size: 1, ..cfg2 };
    assert!(train(&cases, &cfg3, out.path(), |_| {}).is_err());
}
