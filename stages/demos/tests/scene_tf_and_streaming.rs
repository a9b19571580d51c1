//! `ingest_to_dir` (PNG encoding overlapping the reading) against `ingest_path` +
//! `write_episode_dir`; failures among frames decoded in parallel; recorded scene transforms.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_demos::bag::{ChunkCompression, Ros2BagWriter};
use surgforge_demos::geometry::{quat_angle, quat_mul, rotate};
use surgforge_demos::messages::{
    Header, Image, JointState, Pose, PoseStamped, RosMessage, TfMessage, TransformStamped,
};
use surgforge_demos::scene_tf::SceneTfSource;
use surgforge_demos::synthetic::{self, SyntheticSpec};
use surgforge_demos::{DemoError, DemoParams, ingest_path, ingest_to_dir, ingest_to_dir_as, write_episode_dir};

/// Every file under `dir`, by relative path.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn ingest_to_dir_writes_what_ingest_path_and_write_episode_dir_write() {
    let dir = tempfile::tempdir().unwrap();
    for (c, depth_mm_per_unit) in
        [(ChunkCompression::Zstd, 1.0), (ChunkCompression::Lz4, 1.0), (ChunkCompression::None, 2.0)]
    {
        let spec = SyntheticSpec { frames: 20, width: 64, height: 48, compression: c, ..Default::default() };
        let bag = dir.path().join(format!("demo-{c:?}.mcap"));
        synthetic::write_synthetic_bag(&bag, &spec).unwrap();
        // 2 mm per unit: no direct PNG path for depth, the converted pixels are encoded.
        let mapping = surgforge_demos::DemoMapping { depth_mm_per_unit, ..Default::default() };
        let params = DemoParams { mapping: Some(mapping), ..Default::default() };
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        let eps = ingest_path(&bag, &params).unwrap();
        let pa = write_episode_dir(&eps[0], &a).unwrap();
        let written = ingest_to_dir(&bag, &params, &b).unwrap();
        assert_eq!(written.len(), 1);
        assert_eq!(written[0].timestamps_ns, eps[0].frames.iter().map(|f| f.timestamp_ns).collect::<Vec<_>>());
        assert_eq!(written[0].states, eps[0].states);
        let (fa, fb) = (files(&pa), files(&written[0].dir));
        assert_eq!(fa.len(), 2 * 20 + 4, "{:?}", fa.keys());
        assert_eq!(fa, fb, "{c:?}");
        // Twice: same bytes.
        ingest_to_dir(&bag, &params, &b).unwrap();
        assert_eq!(files(&written[0].dir), fa);
    }
}

const T0: i64 = synthetic::T0_NS;
const DT: i64 = 33_333_333;

fn header(t: i64, frame: &str) -> Header {
    Header { seq: 0, stamp_ns: t, frame_id: frame.into() }
}

fn image(t: i64, encoding: &str, w: u32, h: u32, bpp: u32) -> RosMessage {
    RosMessage::Image(Image {
        header: header(t, "camera"),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: false,
        step: w * bpp,
        data: vec![7; (w * h * bpp) as usize],
    })
}

/// A small bag: tools and camera at the same 30 Hz times; `extra(writer, i, t)` adds more.
fn write_bag(
    path: &Path,
    frames: i64,
    color_encoding: &dyn Fn(i64) -> &'static str,
    extra: &mut dyn FnMut(&mut Ros2BagWriter, i64, i64),
) {
    write_bag_at(path, 0..frames, color_encoding, extra)
}

/// [`write_bag`] at the 30 Hz frame indices `indices` only (a gap where some are left out).
fn write_bag_at(
    path: &Path,
    indices: impl Iterator<Item = i64>,
    color_encoding: &dyn Fn(i64) -> &'static str,
    extra: &mut dyn FnMut(&mut Ros2BagWriter, i64, i64),
) {
    let mut w = Ros2BagWriter::create(path, ChunkCompression::Zstd).unwrap();
    let ci = RosMessage::CameraInfo(Box::new(synthetic::camera_info(4, 3)));
    w.write("/camera/color/camera_info", &ci, T0).unwrap();
    for i in indices {
        let t = T0 + i * DT;
        extra(&mut w, i, t);
        let s = (t - T0) as f64 / 1e9;
        let ps = |pose| RosMessage::PoseStamped(PoseStamped { header: header(t, "base"), pose });
        w.write("/tools/cauter/pose", &ps(synthetic::cauter_at(s)), t).unwrap();
        w.write("/tools/grasper/pose", &ps(synthetic::grasper_at(s)), t).unwrap();
        let js = JointState { header: header(t, ""), position: vec![0.5], ..Default::default() };
        w.write("/tools/grasper/jaw", &RosMessage::JointState(js), t).unwrap();
        w.write("/tools/cauter/cutting", &RosMessage::Bool(false), t).unwrap();
        let enc = color_encoding(i);
        w.write("/camera/color/image_raw", &image(t, enc, 4, 3, 3), t).unwrap();
        w.write("/camera/depth/image_raw", &image(t, "16UC1", 4, 3, 2), t).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn of_several_bad_frames_the_first_in_the_bag_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bad.mcap");
    write_bag(&bag, 12, &|i| if i == 4 || i == 9 { "yuv422" } else { "rgb8" }, &mut |_, _, _| {});
    for _ in 0..3 {
        for e in [ingest_path(&bag, &DemoParams::default()).unwrap_err(), {
            ingest_to_dir(&bag, &DemoParams::default(), &dir.path().join("out")).unwrap_err()
        }] {
            match &e {
                DemoError::Decode { topic, time_ns, .. } => {
                    assert_eq!((topic.as_str(), *time_ns), ("/camera/color/image_raw", T0 + 4 * DT), "{e}");
                }
                other => panic!("{other}"),
            }
            assert!(e.to_string().contains("yuv422") && e.to_string().contains("bad.mcap"), "{e}");
        }
    }
    assert!(!dir.path().join("out").join("bad").exists());
}

#[test]
fn a_recording_whose_second_episode_cannot_be_written_leaves_no_episode() {
    let dir = tempfile::tempdir().unwrap();
    // 24 frame times with the camera and the tools silent for 10 of them (367 ms > the 250 ms default)
    // after frame 8: the recording splits into two episodes, `p7_gap-1` and `p7_gap-2`.
    let filtered = dir.path().join("split.mcap");
    write_bag_at(&filtered, (0..24i64).filter(|i| !(9..19).contains(i)), &|_| "rgb8", &mut |_, _, _| {});
    let out = dir.path().join("episodes");
    let written = ingest_to_dir_as(&filtered, &DemoParams::default(), &out, "p7_gap").unwrap();
    let ids: Vec<&str> = written.iter().map(|w| w.id.as_str()).collect();
    assert_eq!(ids, ["p7_gap-1", "p7_gap-2"]);
    assert_eq!(written.iter().map(|w| w.timestamps_ns.len()).collect::<Vec<_>>(), [9, 5]);
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    // Block the second episode's temporary directory with a file: writing it fails.
    std::fs::write(out.join(format!(".p7_gap-2.tmp-{}", std::process::id())), b"in the way").unwrap();
    let e = ingest_to_dir_as(&filtered, &DemoParams::default(), &out, "p7_gap").unwrap_err();
    assert!(matches!(&e, DemoError::Io { path, .. } if path.starts_with(&out)), "{e}");
    assert!(!out.join("p7_gap-1").exists(), "the first episode was left behind");
    assert!(!out.join("p7_gap-2").exists());
}

fn about_z(a: f64) -> [f64; 4] {
    [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()]
}

fn tf(t: i64, parent: &str, child: &str, translation: [f64; 3], rotation: [f64; 4]) -> TransformStamped {
    TransformStamped {
        header: header(t, parent),
        child_frame_id: child.into(),
        transform: Pose { position: translation, orientation: rotation },
    }
}

fn params_with(scene_tf: SceneTfSource) -> DemoParams {
    let mapping = surgforge_demos::DemoMapping { scene_tf: Some(scene_tf), ..Default::default() };
    DemoParams { mapping: Some(mapping), ..Default::default() }
}

fn scene_base() -> SceneTfSource {
    serde_json::from_value(serde_json::json!({"parent_frame_id": "scene", "child_frame_id": "base"})).unwrap()
}

#[test]
fn a_static_scene_transform_from_tf_static_is_applied() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("static.mcap");
    let (tr, rot) = ([0.1, -0.2, 0.05], about_z(0.5));
    write_bag(&bag, 6, &|_| "rgb8", &mut |w, i, t| {
        if i == 2 {
            // Late, and beside a pair that is not ours: the whole recording still uses it.
            let msg = TfMessage {
                transforms: vec![tf(t, "world", "camera", [9.0; 3], about_z(1.0)), tf(t, "scene", "base", tr, rot)],
            };
            w.write("/tf_static", &RosMessage::TfMessage(msg), t).unwrap();
        }
    });
    let plain = ingest_path(&bag, &DemoParams::default()).unwrap();
    let moved = ingest_path(&bag, &params_with(scene_base())).unwrap();
    assert_eq!(moved[0].frames.len(), 6);
    for (a, b) in moved[0].states.iter().zip(&plain[0].states) {
        for (pa, pb, qa, qb) in [(0, 0, 3, 3), (7, 7, 10, 10)] {
            let p: [f64; 3] = [0, 1, 2].map(|k| f64::from(b[pb + k]));
            let expect = rotate(&rot, &p);
            for k in 0..3 {
                assert!((f64::from(a[pa + k]) - (expect[k] + tr[k] * 1000.0)).abs() < 1e-3);
            }
            let q = |s: &[f32; 16], o: usize| [0, 1, 2, 3].map(|k| f64::from(s[o + k]));
            assert!(quat_angle(&q(a, qa), &quat_mul(&rot, &q(b, qb))) < 1e-6);
        }
    }
    assert!(moved[0].report.findings.is_empty(), "{:?}", moved[0].report.findings);
}

#[test]
fn a_moving_scene_transform_is_interpolated_and_samples_outside_it_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("moving.mcap");
    // The base moves 30 mm/s along x from frame 1 on, sampled every other frame (so frames
    // between are interpolated); frame 0 and the last frame's tools lie outside.
    write_bag(&bag, 10, &|_| "rgb8", &mut |w, i, t| {
        if ((1..=8).contains(&i) && i % 2 == 1) || i == 8 {
            let x = 0.03 * (t - T0) as f64 / 1e9;
            let msg = TfMessage { transforms: vec![tf(t, "/scene", "/base", [x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])] };
            w.write("/tf", &RosMessage::TfMessage(msg), t).unwrap();
        }
    });
    let plain = ingest_path(&bag, &DemoParams::default()).unwrap();
    let moved = ingest_path(&bag, &params_with(scene_base())).unwrap();
    let ts: Vec<i64> = moved[0].frames.iter().map(|f| f.timestamp_ns).collect();
    assert_eq!(ts, (1..=8).map(|i| T0 + i * DT).collect::<Vec<_>>());
    assert_eq!(moved[0].report.drops.outside_tools, 2);
    let f = &moved[0].report.findings;
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!((f[0].count, f[0].time_ns), (2, T0));
    for (k, st) in moved[0].states.iter().enumerate() {
        let i = k + 1;
        let shift = 30.0 * (i as i64 * DT) as f64 / 1e9;
        assert!((f64::from(st[0]) - f64::from(plain[0].states[i][0]) - shift).abs() < 1e-3, "frame {i}");
        assert!((f64::from(st[8]) - f64::from(plain[0].states[i][8])).abs() < 1e-4);
    }
}

#[test]
fn a_scene_transform_that_never_appears_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("wrong_pair.mcap");
    write_bag(&bag, 4, &|_| "rgb8", &mut |w, _, t| {
        let msg = TfMessage { transforms: vec![tf(t, "world", "base", [0.0; 3], [0.0, 0.0, 0.0, 1.0])] };
        w.write("/tf", &RosMessage::TfMessage(msg), t).unwrap();
    });
    let e = ingest_path(&bag, &params_with(scene_base())).unwrap_err();
    assert!(matches!(e, DemoError::MissingTransform { .. }), "{e}");
    let s = e.to_string();
    assert!(s.contains("scene ← base") && s.contains("/tf, /tf_static") && s.contains("world → base"), "{s}");
    // No tf topic at all.
    let plain = dir.path().join("plain.mcap");
    write_bag(&plain, 4, &|_| "rgb8", &mut |_, _, _| {});
    let s = ingest_path(&plain, &params_with(scene_base())).unwrap_err().to_string();
    assert!(s.contains("no transforms on those topics") && s.contains("/tools/cauter/pose"), "{s}");
}

/// A camera pose and a button on a kinematic-only mapping (the bag's images unmapped): the
/// frames are the camera pose's stamps; the camera pose goes through `to_scene` like the tools;
/// `ingest_to_dir` writes what `ingest_path` + `write_episode_dir` write, and no `color/`.
#[test]
fn kinematic_only_with_camera_pose_and_buttons_streams_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("kin.mcap");
    // The camera pose half a frame after each tool sample but the last: 9 frames.
    write_bag(&bag, 10, &|_| "rgb8", &mut |w, i, t| {
        if i < 9 {
            let tc = t + DT / 2;
            let pose = Pose { position: [0.1, 0.002 * i as f64, 0.3], orientation: about_z(0.1 * i as f64) };
            w.write("/camera/pose", &RosMessage::PoseStamped(PoseStamped { header: header(tc, "base"), pose }), tc)
                .unwrap();
        }
        w.write("/tools/button", &RosMessage::Bool(i >= 4), t).unwrap();
    });
    let mut mapping = surgforge_demos::DemoMapping {
        color_topic: None,
        depth_topic: None,
        camera_info_topic: None,
        camera_pose: Some(surgforge_demos::mapping::PoseSource::topic("/camera/pose")),
        to_scene: surgforge_demos::geometry::RigidTransform {
            translation: [10.0, 0.0, 0.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        },
        ..Default::default()
    };
    mapping
        .buttons
        .insert("clutch".into(), surgforge_demos::mapping::CuttingSource::Bool { topic: "/tools/button".into() });
    let params = DemoParams { mapping: Some(mapping), ..Default::default() };
    let eps = ingest_path(&bag, &params).unwrap();
    assert_eq!(eps.len(), 1);
    let ep = &eps[0];
    assert_eq!(ep.frame_clock.as_deref(), Some("/camera/pose"));
    let times: Vec<i64> = ep.frames.iter().map(|f| f.timestamp_ns).collect();
    assert_eq!(times, (0..9).map(|i| T0 + i * DT + DT / 2).collect::<Vec<_>>());
    let cam = ep.camera_poses.as_ref().unwrap();
    assert_eq!(cam.len(), 9);
    assert_eq!(cam[3].position, [110.0, 6.0, 300.0]);
    assert_eq!(ep.buttons[0].pressed, [false, false, false, false, true, true, true, true, true]);
    let pa = write_episode_dir(ep, &dir.path().join("a")).unwrap();
    let written = ingest_to_dir(&bag, &params, &dir.path().join("b")).unwrap();
    let (fa, fb) = (files(&pa), files(&written[0].dir));
    assert_eq!(
        fa.keys().map(String::as_str).collect::<Vec<_>>(),
        ["buttons.csv", "camera_pose.csv", "episode.json", "report.json", "states.csv"]
    );
    assert_eq!(fa, fb);
}
