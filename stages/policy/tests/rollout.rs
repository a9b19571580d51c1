//! Closed loop in the environment on a phantom scene: the expert's own trajectory replayed through
//! the mean-trajectory controller and as a recorded demonstration succeeds, the same trajectory 8 mm too high fails with its reason,
//! and the policy (untrained) runs until the environment ends the episode, the same way twice.

use surgforge_expert::{ExpertParams, ExpertScene, Script};
use surgforge_policy::data::EpisodeData;
use surgforge_policy::{MeanTrajectory, PolicyConfig, PolicyController, Replay, SavedPolicy, rollout};
use surgforge_sim::Env;

fn expert_episode(scene: &ExpertScene, params: &ExpertParams, seed: u64) -> EpisodeData {
    let script = Script::plan(scene, params, seed).unwrap();
    let frames = (script.duration_s() * params.camera_hz).floor() as usize + 1;
    let state = |i: usize| script.sample(i as f64 / params.camera_hz).state().0;
    EpisodeData {
        key: "phantom/e".into(),
        patient_id: "phantom".into(),
        scene_id: "phantom".into(),
        split: "train".into(),
        states: (0..frames).map(state).collect(),
        actions: (0..frames).map(|i| state(i + 1)).collect(),
        frames: vec![Vec::new(); frames],
        frame_size: (params.width, params.height),
    }
}

#[test]
fn controllers_run_closed_loop_until_the_environment_is_done() {
    let dir = tempfile::tempdir().unwrap();
    surgforge_sim::fixture::phantom_scene(3, dir.path()).unwrap();
    let scene = ExpertScene::load(dir.path()).unwrap();
    let params = ExpertParams { width: 32, height: 32, ..ExpertParams::sample() };
    let ep = expert_episode(&scene, &params, 7);
    let mut env = Env::load(dir.path(), surgforge_expert::sim_params(&params)).unwrap();

    let mut mean = MeanTrajectory::fit(std::slice::from_ref(&ep));
    assert_eq!(mean.actions.len(), ep.len());
    let r = rollout(&mut env, &mut mean, "phantom", &ep.states[0], 0).unwrap();
    assert!(r.success && r.failure.is_none(), "{r:#?}");
    assert!(r.metrics.path_coverage >= 0.95, "{r:#?}");
    // The recorded demonstration replayed: the same actions (but for the mean's renormalised
    // quaternions), the same outcome.
    let mut replay = Replay { actions: ep.actions.clone() };
    let again = rollout(&mut env, &mut replay, "phantom", &ep.states[0], 0).unwrap();
    assert_eq!(again.controller, "recorded demonstration");
    assert!(again.success && again.metrics.steps == r.metrics.steps, "{again:#?}");
    assert_eq!(again.metrics.path_coverage, r.metrics.path_coverage);
    assert!((again.metrics.tumour_clearance_mm - r.metrics.tumour_clearance_mm).abs() < 1e-6);

    let mut high = mean.clone();
    for a in &mut high.actions {
        a[2] += 8.0;
        a[9] += 8.0;
    }
    let r = rollout(&mut env, &mut high, "phantom", &ep.states[0], 0).unwrap();
    assert!(!r.success && r.failure.is_some(), "{r:#?}");
    assert!(r.metrics.path_coverage < 0.95, "{r:#?}");

    let cfg = PolicyConfig::from_toml(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 16\nvit_depth = 1\nvit_heads = 2\n\
         action_hidden = 16\naction_dim = 8\nlstm_hidden = 16\nattention_heads = 2\nwindow = 3\n",
    )
    .unwrap();
    let device = surgforge_segment::cpu_device();
    let normalizer = surgforge_policy::data::Normalizer { mean: [0.0; 16], std: [1.0; 16], step_std: [1.0; 16] };
    let policy = SavedPolicy {
        description: surgforge_policy::PolicyDescription {
            format: surgforge_policy::saved::FORMAT.into(),
            format_version: surgforge_policy::saved::FORMAT_VERSION,
            config: cfg.clone(),
            normalizer,
            provenance: serde_json::Value::Null,
        },
        net: surgforge_policy::Policy::new(&cfg, &device),
        device,
    };
    let a = rollout(&mut env, &mut PolicyController::new(&policy), "phantom", &ep.states[0], 0).unwrap();
    let b = rollout(&mut env, &mut PolicyController::new(&policy), "phantom", &ep.states[0], 0).unwrap();
    assert!(a.metrics.done && !a.success && a.failure.is_some(), "{a:#?}");
    assert_eq!(serde_json::to_value(&a.metrics).unwrap(), serde_json::to_value(&b.metrics).unwrap());
    assert!(a.metrics.steps > 1, "{a:#?}");
}
