//! End to end on a phantom scene: the protocol (path closed and clockwise in the image, grasper
//! after half the path, the tumour lifted with the grasper), byte-identical reruns, and the bags
//! read back through `surgforge_demos::ingest_path`.

use std::path::Path;
use std::sync::OnceLock;

use surgforge_demos::{DemoParams, ingest_path};
use surgforge_expert::fixture::phantom_scene;
use surgforge_expert::script::minimum_jerk;
use surgforge_expert::{ExpertParams, ExpertScene, Script, T0_NS, episode_seed, frame_time_ns, synth_demos};
use surgforge_scene::camera::screen_clockwise_area2;
use surgforge_scene::geometry::{dist, norm, sub};

/// One phantom scene for all tests (its directory lives for the whole run).
fn scene_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().expect("tempdir");
        phantom_scene(3, d.path()).expect("phantom scene");
        d
    })
    .path()
}

fn quiet() -> ExpertParams {
    ExpertParams { noise_mm: 0.0, noise_deg: 0.0, speed_jitter: 0.0, deviations: 0, ..ExpertParams::sample() }
}

#[test]
fn cauter_path_is_closed_clockwise_and_starts_leftmost() {
    let scene = ExpertScene::load(scene_dir()).unwrap();
    let params = quiet();
    let script = Script::plan(&scene, &params, 1).unwrap();
    let tl = *script.timeline();
    let cam = scene.recording_camera(params.width, params.height, params.fov_y_deg);
    let n = 400;
    let pts: Vec<_> =
        (0..=n).map(|k| script.sample(tl.cut_start + (tl.cut_end - tl.cut_start) * k as f64 / n as f64)).collect();
    assert!(pts.iter().all(|s| s.cutting));
    // Closed: it ends where it started.
    let (a, b) = (pts[0].cauter.translation, pts[n].cauter.translation);
    assert!(dist(a, b) < 1e-9, "{a:?} vs {b:?}");
    assert!((pts[n].path_fraction - 1.0).abs() < 1e-12);
    // Clockwise in the image, starting at its leftmost point (to within the spline's overshoot).
    let px: Vec<[f64; 2]> = pts[..n].iter().map(|s| cam.project(s.cauter.translation).unwrap()).collect();
    assert!(screen_clockwise_area2(&px) > 0.0);
    let min_u = px.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
    assert!(px[0][0] - min_u < 0.5, "start u {} vs leftmost {min_u}", px[0][0]);
    // On the scene's path: every sample within 0.5 mm of a path point.
    for s in &pts {
        let d = scene.cutting_path.iter().map(|&p| dist(p, s.cauter.translation)).fold(f64::INFINITY, f64::min);
        assert!(d < 0.6, "{d} mm off the path");
    }
    // Cutting only over the cut.
    assert!(!script.sample(tl.cut_start - 1e-3).cutting && !script.sample(tl.cut_end + 1e-3).cutting);
    // The cauter starts left of the tumour.
    let c0 = cam.project(script.sample(0.0).cauter.translation).unwrap();
    let tc = cam.project(scene.tumour_centroid).unwrap();
    assert!(c0[0] < tc[0]);
}

#[test]
fn grasper_moves_and_closes_only_after_half_the_path_then_lifts_the_tumour() {
    let scene = ExpertScene::load(scene_dir()).unwrap();
    let params = ExpertParams::sample();
    let script = Script::plan(&scene, &params, 9).unwrap();
    let tl = *script.timeline();
    assert!(tl.grasp_start_fraction > 0.5);
    let start = script.sample(0.0);
    let dt = 1.0 / params.tool_hz;
    let mut closed_seen = false;
    for k in 0..=(tl.end / dt) as usize {
        let s = script.sample(k as f64 * dt);
        if s.jaw_rad < params.jaw_open_rad - 1e-9 {
            assert!(s.path_fraction > 0.5, "jaw {} at path fraction {}", s.jaw_rad, s.path_fraction);
            closed_seen = true;
        }
        if s.t_s < tl.grasp_start {
            // Only the tremor moves it before its start.
            assert!(dist(s.grasper.translation, scene.grasper_start.translation) < 5.0 * params.noise_mm + 1e-9);
        }
        let q = s.cauter.quaternion();
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12);
    }
    assert!(closed_seen);
    assert!(tl.grasp_arrive > tl.grasp_start && tl.close_end > tl.grasp_arrive);
    assert!(tl.lift_start >= tl.cut_end && tl.lift_start >= tl.close_end);
    // Closed at the end; the tumour went up with the grasper, by its own height along the normal
    // and the lift height.
    let end = script.sample(tl.end);
    assert!((end.jaw_rad - params.jaw_closed_rad).abs() < 1e-12);
    let heights: Vec<f64> = scene
        .tumour
        .vertices
        .iter()
        .map(|v| surgforge_scene::geometry::dot(sub(*v, scene.tumour_centroid), scene.surface_normal))
        .collect();
    let extent = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - heights.iter().copied().fold(f64::INFINITY, f64::min);
    let lift = sub(end.tumour.apply(scene.tumour_centroid), scene.tumour_centroid);
    let up = surgforge_scene::geometry::dot(lift, scene.surface_normal);
    assert!((up - params.lift_height_mm - extent).abs() < 6.0 * params.noise_mm, "{lift:?}");
    assert!(norm(lift) > up + 1.0, "and aside: {lift:?}");
    let g_lift = sub(end.grasper.translation, script.sample(tl.lift_start).grasper.translation);
    assert!(dist(lift, g_lift) < 4.0 * params.noise_mm, "{lift:?} vs {g_lift:?}");
    // Unmoved before the lift.
    assert_eq!(script.sample(tl.lift_start).tumour, surgforge_expert::pose::Rigid::IDENTITY);
    assert_eq!(start.tumour, surgforge_expert::pose::Rigid::IDENTITY);
    assert_eq!(minimum_jerk(0.5), 0.5);
}

#[test]
fn bags_are_byte_identical_across_runs_and_differ_across_seeds() {
    let params = ExpertParams { width: 48, height: 40, ..ExpertParams::sample() };
    let runs: Vec<_> = [(5u64, "a"), (5, "b"), (6, "c")]
        .map(|(seed, name)| {
            let d = tempfile::tempdir().unwrap();
            let s = synth_demos(scene_dir(), 2, seed, &params, &d.path().join(name)).unwrap();
            let bytes: Vec<(Vec<u8>, Vec<u8>)> = s
                .iter()
                .map(|e| (std::fs::read(&e.mcap).unwrap(), std::fs::read(e.dir.join("metadata.yaml")).unwrap()))
                .collect();
            (d, s, bytes)
        })
        .into();
    assert_eq!(runs[0].2, runs[1].2);
    assert_ne!(runs[0].2[0].0, runs[0].2[1].0, "two episodes of one run differ");
    assert_ne!(runs[0].2[0].0, runs[2].2[0].0, "another seed differs");
}

#[test]
fn round_trip_through_demos_ingestion() {
    let params = ExpertParams::sample();
    let d = tempfile::tempdir().unwrap();
    let summaries = synth_demos(scene_dir(), 1, 11, &params, d.path()).unwrap();
    let s = &summaries[0];
    assert_eq!(s.messages["/camera/color/image_raw"], s.frames);
    assert_eq!(s.messages["/tools/cauter/cutting"], s.tool_samples);
    let eps = ingest_path(&s.dir, &DemoParams::default()).unwrap();
    assert_eq!(eps.len(), 1);
    let ep = &eps[0];
    assert_eq!(ep.frames.len(), s.frames);
    let scene = ExpertScene::load(scene_dir()).unwrap();
    let script = Script::plan(&scene, &params, episode_seed(11, 0)).unwrap();
    let info = ep.camera_info.as_ref().unwrap();
    assert_eq!((info.width, info.height), (params.width, params.height));
    let mut cutting_frames = 0;
    for (i, (f, st)) in ep.frames.iter().zip(&ep.states).enumerate() {
        let t = frame_time_ns(params.camera_hz, i);
        assert_eq!(f.timestamp_ns, t);
        assert_eq!((f.color.width, f.color.height), (params.width, params.height));
        let depth = f.depth.as_ref().unwrap();
        assert!(depth.data.iter().any(|&z| z > 0));
        // Tool samples fall on frame times only where the clocks meet, so compare with the
        // linear interpolation bound: poses are smooth, 8 ms apart.
        let x = script.sample((t - T0_NS) as f64 * 1e-9);
        let want = [x.cauter.translation, x.grasper.translation];
        for (k, w) in want.iter().enumerate() {
            let got = [st[7 * k] as f64, st[7 * k + 1] as f64, st[7 * k + 2] as f64];
            assert!(dist(got, *w) < 0.05, "frame {i} tool {k}: {got:?} vs {w:?}");
        }
        assert!((f64::from(st[15]) - x.jaw_rad).abs() < 0.02, "jaw {} vs {}", st[15], x.jaw_rad);
        cutting_frames += usize::from(st[14] > 0.5);
    }
    let tl = script.timeline();
    let expected_cut = (tl.cut_end - tl.cut_start) * params.camera_hz;
    assert!((cutting_frames as f64 - expected_cut).abs() <= 2.0, "{cutting_frames} vs {expected_cut}");
}

#[test]
fn sample_preset_bag_size() {
    let d = tempfile::tempdir().unwrap();
    let s = synth_demos(scene_dir(), 1, 0, &ExpertParams::sample(), d.path()).unwrap();
    let e = &s[0];
    eprintln!(
        "sample preset: {} frames {}x{}, {:.2} s, {} bytes",
        e.frames,
        ExpertParams::sample().width,
        ExpertParams::sample().height,
        (e.end_ns - e.start_ns) as f64 * 1e-9,
        e.bytes
    );
    assert!(e.bytes < 2_000_000, "{} bytes", e.bytes);
}

#[test]
fn every_expert_episode_succeeds_in_the_environment() {
    // Several phantoms (tumour sizes and sites differ), several seeded styles each.
    for phantom in [3u64, 4, 5, 6] {
        let d = tempfile::tempdir().unwrap();
        let scene_dir = d.path().join("scene");
        phantom_scene(phantom, &scene_dir).unwrap();
        let params = ExpertParams { width: 32, height: 32, ..ExpertParams::sample() };
        for e in synth_demos(&scene_dir, 3, 40 + phantom, &params, &d.path().join("bags")).unwrap() {
            let m = &e.sim;
            assert!(m.success, "phantom {phantom} {}: {m:#?}", e.id);
            assert!(m.path_coverage >= 0.95 && m.healthy_cut_mm == 0.0, "{m:#?}");
            assert_eq!(m.clamps.speed + m.clamps.rotation + m.clamps.workspace + m.clamps.invalid, 0, "{m:#?}");
        }
    }
}

#[test]
fn deviations_drift_off_the_path_and_come_back() {
    let scene = ExpertScene::load(scene_dir()).unwrap();
    let params = ExpertParams { deviations: 3, deviation_mm: 1.5, ..quiet() };
    // Some seed gives at least one deviation; find it.
    let (seed, script) = (0..20u64)
        .map(|s| (s, Script::plan(&scene, &params, s).unwrap()))
        .find(|(_, sc)| !sc.deviations().is_empty())
        .expect("a seed with deviations");
    let quiet_script = Script::plan(&scene, &quiet(), seed).unwrap();
    let devs = script.deviations().to_vec();
    for (k, &(start, duration, peak)) in devs.iter().enumerate() {
        let mid = script.sample(start + duration / 2.0).cauter.translation;
        let on = quiet_script.sample(start + duration / 2.0).cauter.translation;
        let off = dist(mid, on);
        assert!((0.75..=1.5).contains(&peak));
        let alone = devs.iter().enumerate().all(|(j, &(s, d, _))| j == k || s + d < start || s > start + duration);
        if alone {
            assert!((off - peak).abs() < 1e-6, "{off} vs {peak}");
        } else {
            assert!(off <= devs.iter().map(|d| d.2).sum::<f64>() + 1e-6);
        }
        // Back on the path after it.
        let after = start + duration + 1e-3;
        if alone && after < script.timeline().cut_end && devs.iter().all(|&(s, d, _)| after > s + d || after < s) {
            assert!(
                dist(script.sample(after).cauter.translation, quiet_script.sample(after).cauter.translation) < 1e-3
            );
        }
    }
}
