//! End-to-end over real MCAP files: write with the mcap crate, ingest, check; and the errors.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_demos::bag::ChunkCompression;
use surgforge_demos::geometry::quat_angle;
use surgforge_demos::synthetic::{self, SyntheticSpec};
use surgforge_demos::{DemoError, DemoParams, ingest_path, inspect_bag};

fn small(compression: ChunkCompression) -> SyntheticSpec {
    SyntheticSpec { frames: 12, width: 16, height: 8, compression, ..Default::default() }
}

#[test]
fn every_chunk_compression_ingests_with_exact_values() {
    let dir = tempfile::tempdir().unwrap();
    for c in [ChunkCompression::None, ChunkCompression::Zstd, ChunkCompression::Lz4] {
        let spec = small(c);
        let path = dir.path().join(format!("demo-{c:?}.mcap"));
        synthetic::write_synthetic_bag(&path, &spec).unwrap();
        let eps = ingest_path(&path, &DemoParams::default()).unwrap();
        assert_eq!(eps.len(), 1);
        let ep = &eps[0];
        assert_eq!(ep.id, format!("demo-{c:?}"));
        assert_eq!(ep.frames.len(), 12, "{c:?}");
        assert!(ep.report.findings.is_empty(), "{:?}", ep.report.findings);
        for (i, f) in ep.frames.iter().enumerate() {
            assert_eq!(f.timestamp_ns, synthetic::frame_time(&spec, i));
            assert_eq!(f.color.data, synthetic::color_pixels(i, 16, 8));
            assert_eq!(f.depth.as_ref().unwrap().data, synthetic::depth_pixels(i, 16, 8));
            let s = (f.timestamp_ns - synthetic::T0_NS) as f64 / 1e9;
            let st = &ep.states[i];
            let c = synthetic::cauter_at(s);
            let g = synthetic::grasper_at(s);
            for k in 0..3 {
                assert!((f64::from(st[k]) - c.position[k] * 1000.0).abs() < 1e-4);
                assert!((f64::from(st[7 + k]) - g.position[k] * 1000.0).abs() < 1e-4);
            }
            let q = |a: usize| [st[a], st[a + 1], st[a + 2], st[a + 3]].map(f64::from);
            assert!(quat_angle(&q(3), &c.orientation) < 1e-6);
            assert!(quat_angle(&q(10), &g.orientation) < 1e-6);
            assert!((f64::from(st[15]) - synthetic::jaw_at(s)).abs() < 1e-6);
            if i + 1 < ep.frames.len() {
                assert_eq!(ep.actions[i], ep.states[i + 1]);
            }
        }
        assert_eq!(ep.actions.last(), ep.states.last());
        assert_eq!(ep.camera_info.as_ref().unwrap().width, 16);
        let summary = inspect_bag(&path).unwrap();
        let color = summary.topics.iter().find(|t| t.topic == "/camera/color/image_raw").unwrap();
        assert_eq!((color.message_count, color.msg_type.as_str()), (12, "sensor_msgs/msg/Image"));
        assert_eq!(color.first_log_time_ns, synthetic::T0_NS);
    }
}

#[test]
fn truncated_bags_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    synthetic::write_synthetic_bag(&path, &small(ChunkCompression::Zstd)).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for frac in [0.1, 0.5, 0.9, 0.999] {
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
        let e = ingest_path(&cut, &DemoParams::default()).unwrap_err();
        assert!(matches!(e, DemoError::Container { .. }), "{e}");
        assert!(e.to_string().contains("cut.mcap"), "{e}");
        assert!(inspect_bag(&cut).is_err());
    }
}

fn write_raw(path: &Path, encoding: &str) {
    let mut w =
        mcap::WriteOptions::new().create(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let s = w.add_schema("sensor_msgs/msg/Image", "jsonschema", b"{}").unwrap();
    let c = w.add_channel(s, "/camera/color/image_raw", encoding, &BTreeMap::new()).unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader { channel_id: c, sequence: 0, log_time: 1, publish_time: 1 },
        b"{}",
    )
    .unwrap();
    w.finish().unwrap();
}

#[test]
fn a_wrong_encoding_names_file_topic_and_encoding() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("json.mcap");
    write_raw(&path, "json");
    let e = ingest_path(&path, &DemoParams::default()).unwrap_err().to_string();
    assert!(e.contains("json.mcap") && e.contains("/camera/color/image_raw") && e.contains("\"json\""), "{e}");
    // inspect still describes it.
    let s = inspect_bag(&path).unwrap();
    assert_eq!(s.topics[0].message_encoding, "json");
}

#[test]
fn a_missing_topic_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    synthetic::write_synthetic_bag(&path, &small(ChunkCompression::Lz4)).unwrap();
    let mut params = DemoParams::default();
    let mut m = params.resolved_mapping().unwrap();
    m.grasper_pose.topic = "/tools/needle_driver/pose".into();
    params.mapping = Some(m);
    let e = ingest_path(&path, &params).unwrap_err();
    assert!(matches!(e, DemoError::MissingTopic { role: "grasper_pose", .. }), "{e}");
    assert!(e.to_string().contains("/tools/needle_driver/pose"));
}

#[test]
fn a_transform_to_the_scene_is_applied() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    synthetic::write_synthetic_bag(&path, &small(ChunkCompression::None)).unwrap();
    let mut params = DemoParams::default();
    let mut m = params.resolved_mapping().unwrap();
    m.to_scene.translation = [100.0, 0.0, -5.0];
    params.mapping = Some(m);
    let moved = ingest_path(&path, &params).unwrap();
    let plain = ingest_path(&path, &DemoParams::default()).unwrap();
    let (a, b) = (&moved[0].states[3], &plain[0].states[3]);
    assert!((a[0] - b[0] - 100.0).abs() < 1e-3 && (a[2] - b[2] + 5.0).abs() < 1e-3);
}

#[test]
fn damaged_bytes_anywhere_are_errors_or_episodes_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    for c in [ChunkCompression::Zstd, ChunkCompression::Lz4, ChunkCompression::None] {
        let path = dir.path().join("full.mcap");
        synthetic::write_synthetic_bag(&path, &small(c)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for k in 0..40 {
            let mut bad = bytes.clone();
            let at = (k * 7919 + 13) % bad.len();
            bad[at..(at + 8).min(bytes.len())].iter_mut().for_each(|b| *b = !*b);
            let p = dir.path().join("bad.mcap");
            std::fs::write(&p, &bad).unwrap();
            if let Err(e) = ingest_path(&p, &DemoParams::default()) {
                assert!(e.to_string().contains("bad.mcap"), "{e}");
            }
        }
    }
}

#[test]
fn textured_frames_ingest_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("textured.mcap");
    let spec = SyntheticSpec { texture: true, ..small(ChunkCompression::Zstd) };
    synthetic::write_synthetic_bag(&path, &spec).unwrap();
    let eps = ingest_path(&path, &DemoParams::default()).unwrap();
    for (i, f) in eps[0].frames.iter().enumerate() {
        assert_eq!(f.color.data, synthetic::textured_color_pixels(i, 16, 8));
        assert_eq!(f.depth.as_ref().unwrap().data, synthetic::textured_depth_pixels(i, 16, 8));
    }
    assert_ne!(synthetic::textured_color_pixels(3, 16, 8), synthetic::color_pixels(3, 16, 8));
}
