//! The policy on a small synthetic dataset version (5 patients, 2 episodes each, 32 × 32 RGB-D):
//! training lowers the loss and beats the untrained network offline, resuming gives the same
//! model as training straight through, a saved model loads back to the same predictions, and bad
//! inputs fail naming what is wrong.

use std::path::Path;

use surgforge_policy::{PolicyConfig, SavedPolicy};
use surgforge_shard::synthetic::{synthetic_episode, synthetic_scene};
use surgforge_shard::{
    DatasetInfo, DatasetInputs, EpisodeInput, PatientEpisodes, Provenance, ShardParams, write_dataset,
};

/// 5 patients × 2 episodes of 24 frames; the synthetic trajectories' phase (`variant`) spread over
/// 0…9 s, so held-out patients move as the training ones do.
fn inputs() -> Vec<EpisodeInput> {
    let scene = std::sync::Arc::new(synthetic_scene());
    let mut out = vec![];
    for p in 0..5u32 {
        for e in 0..2u32 {
            let pid = format!("case_{p:05}");
            let ep = synthetic_episode(&format!("demo_{e:03}"), 24, 32, p * 2 + e);
            let mut input = EpisodeInput::from_episode(&pid, &pid, &ep).unwrap();
            input.scene = Some(scene.clone());
            out.push(input);
        }
    }
    out
}

fn dataset(dir: &Path) {
    let inputs = DatasetInputs {
        info: DatasetInfo {
            name: "policy-test".into(),
            version: "1.0.0".into(),
            description: "synthetic".into(),
            license: "CC0-1.0".into(),
            creators: vec![],
            url: None,
        },
        provenance: Provenance { manifest_hash: "m".into(), code_version: "c".into(), ..Default::default() },
        patients: PatientEpisodes::group(inputs()),
        extra_files: vec![],
        left_out: vec![],
    };
    let params =
        ShardParams { train_fraction: 0.6, validation_fraction: 0.2, test_fraction: 0.2, ..ShardParams::default() };
    write_dataset(&inputs, &params, None, dir).unwrap();
}

const EPOCHS: usize = 12;

fn config(epochs: usize) -> PolicyConfig {
    PolicyConfig::from_toml(&format!(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 32\nvit_depth = 1\nvit_heads = 2\n\
         action_hidden = 32\naction_dim = 16\nlstm_hidden = 32\nattention_heads = 2\nwindow = 4\n\
         residual = false\n[train]\nepochs = {epochs}\nbatch_size = 8\nlearning_rate = 3e-3\nseed = 5\nstride = 2\n"
    ))
    .unwrap()
}

#[test]
fn trains_evaluates_resumes_and_reloads() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let cfg = config(EPOCHS);
    let train = surgforge_policy::load(&ds, &["train"], &cfg).unwrap();
    let val = surgforge_policy::load(&ds, &["validation"], &cfg).unwrap();
    assert_eq!(train.episodes.len(), 6);
    assert_eq!(val.episodes.len(), 2);
    assert!(
        train.episodes.iter().all(|e| e.split == "train" && e.frames.len() == 24 && e.frames[0].len() == 4 * 32 * 32)
    );

    // Validated on its own training episodes, so that the kept (best) model is the one that fits
    // them best: this test is about the mechanics, not about generalising from six episodes.
    let out = tmp.path().join("run");
    let summary = surgforge_policy::train(&train, &train, &cfg, &out, false, |_| {}).unwrap();
    assert_eq!(summary.epochs, EPOCHS);
    let h = &summary.history;
    assert!(h[EPOCHS - 1].train_loss < h[0].train_loss * 0.5, "training did not lower the loss: {h:?}");
    assert!(h.iter().all(|r| r.validation.is_some() && r.samples_per_s > 0.0));
    assert!(out.join("history.json").is_file() && out.join("checkpoint/state.json").is_file());

    // The trained network predicts the training episodes better than an untrained one.
    let device = surgforge_segment::cpu_device();
    let trained = SavedPolicy::load(&out.join("model"), &device).unwrap();
    let fitted = surgforge_policy::evaluate(&trained, &train, 16);
    let untrained = SavedPolicy {
        description: trained.description.clone(),
        net: surgforge_policy::Policy::new(&cfg, &device),
        device: device.clone(),
    };
    let before = surgforge_policy::evaluate(&untrained, &train, 16);
    assert_eq!(fitted.frames, 6 * 24);
    assert!(
        fitted.position_mae_cm() < 0.7 * before.position_mae_cm(),
        "trained {:.3} cm against untrained {:.3} cm",
        fitted.position_mae_cm(),
        before.position_mae_cm()
    );

    // Saved and loaded again: the same predictions, the same weight bytes.
    let again = tmp.path().join("again");
    trained.save(&again).unwrap();
    assert_eq!(
        std::fs::read(out.join("model/weights.safetensors")).unwrap(),
        std::fs::read(again.join("weights.safetensors")).unwrap()
    );
    let reloaded = SavedPolicy::load(&again, &device).unwrap();
    assert_eq!(surgforge_policy::evaluate(&reloaded, &train, 16), fitted);

    // Two epochs, then resumed to four: the same history and model as four straight.
    let split = tmp.path().join("split");
    surgforge_policy::train(&train, &train, &config(EPOCHS / 2), &split, false, |_| {}).unwrap();
    let mut resumed_events = Vec::new();
    let resumed = surgforge_policy::train(&train, &train, &cfg, &split, true, |e| resumed_events.push(e)).unwrap();
    assert!(
        resumed_events
            .iter()
            .any(|e| matches!(e, surgforge_policy::TrainEvent::Resumed { epoch } if *epoch == EPOCHS / 2))
    );
    let losses = |s: &surgforge_policy::TrainSummary| s.history.iter().map(|r| r.train_loss).collect::<Vec<_>>();
    assert_eq!(losses(&resumed), losses(&summary));
    assert_eq!(
        std::fs::read(split.join("model/weights.safetensors")).unwrap(),
        std::fs::read(out.join("model/weights.safetensors")).unwrap()
    );

    // Resuming under another network is refused, naming the checkpoint.
    let mut other = cfg.clone();
    other.network.lstm_hidden = 64;
    let e = surgforge_policy::train(&train, &val, &other, &split, true, |_| {}).err().unwrap().to_string();
    assert!(e.contains("state.json") && e.contains("another config"), "{e}");

    // With the held-out validation patients, and the default residual head (which starts by holding
    // still): the loss still falls, and every epoch has validation figures for the two episodes.
    let mut residual = config(6);
    residual.network.residual = true;
    let r = surgforge_policy::train(&train, &val, &residual, &tmp.path().join("residual"), false, |_| {}).unwrap();
    assert!(r.history[5].train_loss < 0.9 * r.history[0].train_loss, "{:?}", r.history);
    assert!(r.history.iter().all(|e| e.validation.as_ref().is_some_and(|m| m.episodes == 2 && m.frames == 48)));
}

#[test]
fn bad_inputs_name_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = config(1);
    let e = surgforge_policy::load(tmp.path(), &["train"], &cfg).err().unwrap().to_string();
    assert!(e.contains("dataset.json"), "{e}");
    let ds = tmp.path().join("ds");
    dataset(&ds);
    let e = surgforge_policy::load(&ds, &["nonsense"], &cfg).err().unwrap().to_string();
    assert!(e.contains("no episode in split(s) nonsense"), "{e}");
    // A shard that does not match dataset.json's sha256 is refused.
    let shard = std::fs::read_dir(ds.join("data/train")).unwrap().next().unwrap().unwrap().path();
    let mut bytes = std::fs::read(&shard).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0xff;
    std::fs::write(&shard, bytes).unwrap();
    let e = surgforge_policy::load(&ds, &["train"], &cfg).err().unwrap().to_string();
    assert!(e.contains("sha256"), "{e}");
    // A model directory without weights names the file.
    let m = tmp.path().join("model");
    std::fs::create_dir_all(&m).unwrap();
    let e = SavedPolicy::load(&m, &surgforge_segment::cpu_device()).err().unwrap().to_string();
    assert!(e.contains("policy.json"), "{e}");
}
