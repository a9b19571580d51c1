//! The environment on a phantom scene, driven by scripted actions: one success and each failure
//! reason, the clamps, the rendering of the incision and of the lifted tumour, determinism.

use std::path::Path;
use std::sync::OnceLock;

use surgforge_contract::{Pose, ToolState};
use surgforge_scene::geometry::{V3, add, dist, dot, norm, scale, sub};
use surgforge_sim::fixture::phantom_scene;
use surgforge_sim::{Env, Failure, SimParams, SimScene};

fn scene_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().expect("tempdir");
        phantom_scene(3, d.path()).expect("phantom scene");
        d
    })
    .path()
}

fn params() -> SimParams {
    SimParams { width: 64, height: 64, ..SimParams::default() }
}

fn env() -> Env {
    Env::load(scene_dir(), params()).unwrap()
}

/// The state with the cauter at `c`, the grasper at `g` (start orientations), the flag and the jaw.
fn state(env: &Env, c: V3, g: V3, cutting: bool, jaw: f64) -> ToolState {
    let s = env.scene();
    let pose = |p: V3, q: [f64; 4]| Pose { translation: p, rotation: q };
    ToolState::from_parts(&pose(c, s.cauter_start.quaternion()), &pose(g, s.grasper_start.quaternion()), cutting, jaw)
}

/// Steps from the current positions to (c, g) in straight lines at `speed` mm/s.
fn go(env: &mut Env, c: V3, g: V3, cutting: bool, jaw: f64, speed: f64) {
    let st = env.state();
    let (c0, g0) = (st.cauter().translation, st.grasper().translation);
    let dt = 1.0 / env.params().control_hz;
    let n = ((dist(c0, c).max(dist(g0, g)) / (speed * dt)).ceil() as usize).max(1);
    for k in 1..=n {
        let f = k as f64 / n as f64;
        let a = state(env, add(c0, scale(sub(c, c0), f)), add(g0, scale(sub(g, g0), f)), cutting, jaw);
        env.step_for(&a, dt);
    }
}

fn hold(env: &mut Env, seconds: f64, cutting: bool, jaw: f64) {
    let st = env.state();
    let (c, g) = (st.cauter().translation, st.grasper().translation);
    let dt = 1.0 / env.params().control_hz;
    for _ in 0..(seconds / dt).ceil() as usize {
        env.step_for(&state(env, c, g, cutting, jaw), dt);
    }
}

/// The tumour's top (furthest along the outward normal) and a point `h` above it.
fn above_top(scene: &SimScene, h: f64) -> V3 {
    let n = scene.surface_normal;
    let tc = scene.tumour_centroid;
    let top = scene
        .tumour
        .vertices
        .iter()
        .copied()
        .max_by(|a, b| dot(sub(*a, tc), n).total_cmp(&dot(sub(*b, tc), n)))
        .unwrap();
    add(top, scale(n, h))
}

/// The protocol with straight moves: cut once round the path (offset by `offset`), grasp the top,
/// lift the tumour's height + 30 mm.
fn demonstrate(env: &mut Env, offset: V3) {
    let scene = env.scene().clone();
    let g0 = scene.grasper_start.translation;
    let path: Vec<V3> = scene.cutting_path.iter().map(|p| add(*p, offset)).collect();
    go(env, path[0], g0, false, 0.7, 30.0);
    for p in path.iter().skip(1).chain(std::iter::once(&path[0])) {
        go(env, *p, g0, true, 0.7, 20.0);
    }
    let c_end = scene.cauter_start.translation;
    let grip = above_top(&scene, 0.5);
    go(env, c_end, grip, false, 0.7, 30.0);
    go(env, c_end, grip, false, 0.1, 30.0);
    hold(env, 0.3, false, 0.1);
    let lift = add(grip, scale(scene.surface_normal, 60.0));
    go(env, c_end, lift, false, 0.1, 30.0);
    hold(env, 0.3, false, 0.1);
}

#[test]
fn the_protocol_succeeds_and_reports_its_metrics() {
    let mut env = env();
    env.reset(1);
    demonstrate(&mut env, [0.0; 3]);
    let m = env.metrics();
    assert!(m.success, "{m:#?}");
    assert_eq!(m.failure, None);
    assert!(m.path_coverage >= 0.95, "{}", m.path_coverage);
    assert!(m.healthy_cut_mm < 1.0, "{}", m.healthy_cut_mm);
    assert!(m.max_path_deviation_mm < 1.0, "{}", m.max_path_deviation_mm);
    assert!(m.tumour_clearance_mm >= 20.0);
    assert!(m.max_penetration_mm < env.params().penetration_limit_mm);
    assert!(m.duration_s > 1.0 && m.steps > 30);
    assert_eq!(m.clamps.speed + m.clamps.workspace + m.clamps.invalid, 0, "{:?}", m.clamps);
}

#[test]
fn doing_nothing_times_out() {
    let mut env = Env::load(scene_dir(), SimParams { time_limit_s: 2.0, ..params() }).unwrap();
    env.reset(1);
    hold(&mut env, 3.0, false, 0.7);
    let m = env.metrics();
    assert_eq!(m.failure, Some(Failure::Timeout));
    assert!((m.duration_s - 2.0).abs() < 0.05, "{}", m.duration_s);
    assert!(!m.success && m.path_coverage == 0.0);
}

#[test]
fn pushing_into_the_kidney_is_penetration() {
    let mut env = env();
    env.reset(1);
    let g = env.scene().grasper_start.translation;
    // The kidney's centre is the scene origin, tens of millimetres inside its surface.
    go(&mut env, [0.0; 3], g, false, 0.7, 30.0);
    let m = env.metrics();
    assert_eq!(m.failure, Some(Failure::Penetration), "{m:#?}");
    assert!(m.max_penetration_mm > env.params().penetration_limit_mm);
}

#[test]
fn cutting_the_kidney_away_from_the_path_is_healthy_tissue_cut() {
    let mut env = env();
    env.reset(1);
    let scene = env.scene().clone();
    // Two neighbouring kidney surface points far from the tumour, then back and forth, cutting.
    let far = scene
        .kidney
        .vertices
        .iter()
        .copied()
        .max_by(|a, b| dist(*a, scene.tumour_centroid).total_cmp(&dist(*b, scene.tumour_centroid)))
        .unwrap();
    let next = scene
        .kidney
        .vertices
        .iter()
        .copied()
        .filter(|v| dist(*v, far) > 1.5)
        .min_by(|a, b| dist(*a, far).total_cmp(&dist(*b, far)))
        .unwrap();
    let g = scene.grasper_start.translation;
    let mut env2 = Env::load(scene_dir(), SimParams { workspace_margin_mm: 200.0, ..params() }).unwrap();
    env2.reset(1);
    for e in [&mut env, &mut env2] {
        // Round the outside: out from the centre first, then down onto the surface.
        go(e, scale(far, 1.6), g, false, 0.7, 100.0);
        go(e, far, g, false, 0.7, 100.0);
        for _ in 0..20 {
            go(e, next, g, true, 0.7, 20.0);
            go(e, far, g, true, 0.7, 20.0);
        }
    }
    for e in [&env, &env2] {
        let m = e.metrics();
        assert_eq!(m.failure, Some(Failure::HealthyTissueCut), "{m:#?}");
        assert!(m.healthy_cut_mm > e.params().healthy_cut_limit_mm);
        assert_eq!(m.path_coverage, 0.0);
    }
}

#[test]
fn opening_the_jaws_on_a_lifted_tumour_drops_it() {
    let mut env = env();
    env.reset(1);
    let scene = env.scene().clone();
    let g0 = scene.grasper_start.translation;
    let path = scene.cutting_path.clone();
    go(&mut env, path[0], g0, false, 0.7, 30.0);
    for p in path.iter().skip(1).chain(std::iter::once(&path[0])) {
        go(&mut env, *p, g0, true, 0.7, 20.0);
    }
    assert!(env.metrics().tumour_free);
    let c_end = scene.cauter_start.translation;
    let grip = above_top(&scene, 0.5);
    go(&mut env, c_end, grip, false, 0.7, 30.0);
    go(&mut env, c_end, grip, false, 0.1, 30.0);
    hold(&mut env, 0.3, false, 0.1);
    assert!(env.metrics().tumour_grasped);
    // Half-way up: moved, not yet clear.
    go(&mut env, c_end, add(grip, scale(scene.surface_normal, 5.0)), false, 0.1, 30.0);
    assert!(!env.done());
    go(&mut env, c_end, add(grip, scale(scene.surface_normal, 5.0)), false, 0.7, 30.0);
    let m = env.metrics();
    assert_eq!(m.failure, Some(Failure::TumourDropped), "{m:#?}");
}

#[test]
fn leaving_the_workspace_is_clamped_then_fails() {
    let mut env = env();
    env.reset(1);
    let g = env.scene().grasper_start.translation;
    // Straight up, away from the kidney.
    let away = add(env.scene().cauter_start.translation, scale(env.scene().surface_normal, 1000.0));
    let dt = 1.0 / env.params().control_hz;
    let a = state(&env, away, g, false, 0.7);
    let info = env.step_for(&a, dt);
    assert_eq!(info.clamps.workspace, 1);
    assert_eq!(info.clamps.speed, 1);
    let (lo, hi) = env.workspace();
    for _ in 0..((env.params().workspace_patience_s + 0.5) / dt) as usize {
        env.step_for(&a, dt);
        let p = env.state().cauter().translation;
        assert!((0..3).all(|k| p[k] >= lo[k] - 1e-4 && p[k] <= hi[k] + 1e-4), "{p:?}");
    }
    let m = env.metrics();
    assert_eq!(m.failure, Some(Failure::LeftWorkspace), "{m:#?}");
    assert!(m.clamps.workspace > 30);
}

#[test]
fn actions_are_clamped_to_the_speed_limits_and_bad_values_are_held() {
    let mut env = env();
    let start = env.reset(1);
    let dt = 1.0 / env.params().control_hz;
    let c0 = start.cauter().translation;
    let g = start.grasper().translation;
    let far = add(c0, [0.0, 0.0, 40.0]);
    let info = env.step_for(&state(&env, far, g, false, 0.7), dt);
    assert_eq!(info.clamps.speed, 1);
    let moved = dist(env.state().cauter().translation, c0);
    let max = env.params().max_speed_mm_s * dt;
    assert!((moved - max).abs() < 1e-3, "{moved} vs {max}");
    // The jaw is rate-limited and kept in range.
    let info = env.step_for(&state(&env, c0, g, false, 5.0), dt);
    assert_eq!(info.clamps.jaw, 1);
    assert!(f64::from(env.state().jaw_rad()) <= 0.7 + env.params().max_jaw_rad_s * dt + 1e-6);
    // NaN holds the state; a zero quaternion holds the orientation.
    let before = env.state();
    let mut bad = before;
    bad[0] = f32::NAN;
    for k in 10..14 {
        bad[k] = 0.0;
    }
    let info = env.step_for(&bad, dt);
    assert_eq!(info.clamps.invalid, 2);
    let after = env.state();
    assert!(dist(after.cauter().translation, before.cauter().translation) < 1e-4);
    assert!(after.iter().all(|v| v.is_finite()));
    // A turn faster than allowed is limited.
    let mut spun = env.state();
    let q = [1.0f32, 0.0, 0.0, 0.0];
    spun[3..7].copy_from_slice(&q);
    let info = env.step_for(&spun, dt);
    assert_eq!(info.clamps.rotation, 1);
}

/// Mean RGB over the pixels within 1 px of the projected path points.
fn path_brightness(env: &Env, rgb: &[u8]) -> f64 {
    let cam = env.camera();
    let w = cam.width as i64;
    let (mut sum, mut n) = (0.0, 0);
    for p in &env.scene().cutting_path {
        if let Some([u, v]) = cam.project(*p) {
            let (x, y) = (u as i64, v as i64);
            if x >= 0 && y >= 0 && x < w && y < cam.height as i64 {
                let i = ((y * w + x) * 3) as usize;
                sum += rgb[i..i + 3].iter().map(|&c| f64::from(c)).sum::<f64>();
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

#[test]
fn the_incision_and_the_lifted_tumour_are_rendered() {
    let mut env = Env::load(scene_dir(), SimParams { width: 160, height: 160, ..SimParams::default() }).unwrap();
    env.reset(1);
    let before = env.render().clone();
    let scene = env.scene().clone();
    let g0 = scene.grasper_start.translation;
    let path = scene.cutting_path.clone();
    go(&mut env, path[0], g0, false, 0.7, 30.0);
    for p in path.iter().skip(1).chain(std::iter::once(&path[0])) {
        go(&mut env, *p, g0, true, 0.7, 20.0);
    }
    // Move the cauter away so it does not hide the line.
    go(&mut env, scene.cauter_start.translation, g0, false, 0.7, 60.0);
    let cut = env.render().clone();
    let (b0, b1) = (path_brightness(&env, &before.rgb), path_brightness(&env, &cut.rgb));
    assert!(b1 < 0.75 * b0, "the burnt line: {b1} vs {b0} before");
    // Grasp and lift: the tumour's pixels move and its bed shows.
    demonstrate_lift(&mut env);
    assert!(env.metrics().success);
    let lifted = env.render().clone();
    let cam = env.camera().clone();
    let [u, v] = cam.project(scene.tumour_centroid).unwrap();
    let i = v as usize * cam.width as usize + u as usize;
    assert!(lifted.depth_mm[i] < cut.depth_mm[i], "the tumour is nearer the camera once lifted");
    let changed = lifted.rgb.iter().zip(&cut.rgb).filter(|(a, b)| a != b).count();
    assert!(changed > 300, "{changed} bytes changed");
    // Same seed and actions, same frame.
    let mut again = Env::load(scene_dir(), SimParams { width: 160, height: 160, ..SimParams::default() }).unwrap();
    again.reset(1);
    assert_eq!(again.render(), &before);
}

fn demonstrate_lift(env: &mut Env) {
    let scene = env.scene().clone();
    let c_end = scene.cauter_start.translation;
    let grip = above_top(&scene, 0.5);
    go(env, c_end, grip, false, 0.7, 30.0);
    go(env, c_end, grip, false, 0.1, 30.0);
    hold(env, 0.3, false, 0.1);
    go(env, c_end, add(grip, scale(scene.surface_normal, 60.0)), false, 0.1, 30.0);
}

#[test]
fn randomisation_changes_the_picture_by_seed_and_only_then() {
    let p = SimParams {
        width: 64,
        height: 64,
        randomise: surgforge_sim::Randomisation {
            light_angle_deg: 30.0,
            light_colour: 0.15,
            tissue_tint: 0.1,
            camera_mm: 3.0,
            camera_deg: 2.0,
        },
        ..SimParams::default()
    };
    let mut e = Env::load(scene_dir(), p).unwrap();
    let frame = |e: &mut Env, seed| {
        e.reset(seed);
        e.render().clone()
    };
    let (a, b, a2) = (frame(&mut e, 1), frame(&mut e, 2), frame(&mut e, 1));
    assert_eq!(a, a2);
    assert_ne!(a.rgb, b.rgb);
    let mut plain = env();
    let (p1, p2) = (frame(&mut plain, 1), frame(&mut plain, 2));
    assert_eq!(p1, p2, "no randomisation: the seed changes nothing");
    assert!(norm(sub(e.camera().position, plain.camera().position)) > 0.0);
}
