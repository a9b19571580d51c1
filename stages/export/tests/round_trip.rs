//! Export → import: a dataset version exported to LeRobot v3.0 and read back by the demos stage (a
//! LeRobot folder as a recording source) gives the same episodes: frame times, tool states,
//! actions, colour and depth pixels (exactly from parquet images; within the codecs' error from
//! video). Also: the export's bytes do not depend on where the data sit.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_demos::{DemoParams, Episode, ingest_path};
use surgforge_export::{ImageStorage, LeRobotParams, export_lerobot};
use surgforge_shard::synthetic::synthetic_episode;
use surgforge_shard::{
    DatasetInfo, DatasetInputs, EpisodeInput, PatientEpisodes, Provenance, ShardParams, write_dataset,
};

fn originals() -> Vec<(String, Episode)> {
    let mut v = vec![];
    for p in 0..3 {
        for e in 0..2 {
            let id = format!("p{p}_ep{e}");
            v.push((format!("case_{p}"), synthetic_episode(&id, 12 + 3 * e, 64, (p * 2 + e) as u32)));
        }
    }
    v
}

fn dataset(dir: &Path) {
    let inputs: Vec<EpisodeInput> =
        originals().iter().map(|(p, e)| EpisodeInput::from_episode(p, &format!("{p}_scene"), e).unwrap()).collect();
    let inputs = DatasetInputs {
        info: DatasetInfo {
            name: "rt".into(),
            version: "1.0.0".into(),
            description: "round trip".into(),
            license: "CC0-1.0".into(),
            creators: vec![],
            url: None,
        },
        provenance: Provenance { manifest_hash: "m".into(), code_version: "c".into(), ..Default::default() },
        patients: PatientEpisodes::group(inputs),
        extra_files: vec![],
        left_out: vec![],
    };
    let params =
        ShardParams { validation_fraction: 0.0, test_fraction: 0.34, train_fraction: 0.66, ..ShardParams::default() };
    write_dataset(&inputs, &params, None, dir).unwrap();
}

fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out)
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_string_lossy().into(), std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// Imports `export` and compares every episode with its original; returns the largest colour
/// error (mean absolute, 0–255) and the largest depth error relative to depth + 3.5 m.
fn compare(export: &Path) -> (f64, f64) {
    let back = ingest_path(export, &DemoParams::default()).unwrap();
    let orig = originals();
    assert_eq!(back.len(), orig.len());
    let (mut color_err, mut depth_err) = (0f64, 0f64);
    for (_, o) in &orig {
        let b = back
            .iter()
            .find(|b| b.id == format!("lerobot_{}", o.id))
            .unwrap_or_else(|| panic!("{} not imported", o.id));
        assert_eq!(b.frames.len(), o.frames.len(), "{}", o.id);
        // The demos stage turns the state into poses and syncs them onto the frames (a slerp
        // evaluated exactly at each sample): values come back equal to within one f32 ulp.
        for (what, x, y) in [("states", &b.states, &o.states), ("actions", &b.actions, &o.actions)] {
            for (sx, sy) in x.iter().zip(y.iter()) {
                for (a, c) in sx.iter().zip(sy.iter()) {
                    assert!((a - c).abs() <= c.abs().max(1.0) * f32::EPSILON, "{}: {what}: {a} vs {c}", o.id);
                }
            }
        }
        for (fb, fo) in b.frames.iter().zip(&o.frames) {
            assert_eq!(fb.timestamp_ns, fo.timestamp_ns);
            assert_eq!((fb.color.width, fb.color.height), (fo.color.width, fo.color.height));
            let e: f64 =
                fb.color.data.iter().zip(&fo.color.data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
                    / fo.color.data.len() as f64;
            color_err = color_err.max(e);
            let (db, dq) = (fb.depth.as_ref().unwrap(), fo.depth.as_ref().unwrap());
            for (a, b) in db.data.iter().zip(&dq.data) {
                depth_err = depth_err.max((*a as f64 - *b as f64).abs() / (*b as f64 + 3500.0));
            }
        }
    }
    (color_err, depth_err)
}

#[test]
fn parquet_export_reads_back_as_the_same_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let version = tmp.path().join("dataset/1.0.0");
    dataset(&version);
    let out = tmp.path().join("lerobot");
    let s = export_lerobot(&version, &out, &LeRobotParams::default(), &|_, _| {}).unwrap();
    assert_eq!((s.episodes, s.frames, s.fps, s.depth), (6, 6 * 12 + 9, 30, true));
    assert_eq!(compare(&out), (0.0, 0.0));

    // The same dataset elsewhere exports to the same bytes.
    let elsewhere = tmp.path().join("moved/deeper/1.0.0");
    std::fs::create_dir_all(elsewhere.parent().unwrap()).unwrap();
    std::fs::rename(&version, &elsewhere).unwrap();
    let out2 = tmp.path().join("other/lerobot");
    export_lerobot(&elsewhere, &out2, &LeRobotParams::default(), &|_, _| {}).unwrap();
    assert_eq!(tree(&out), tree(&out2));
}

#[test]
fn video_export_reads_back_within_the_codecs_error() {
    let tmp = tempfile::tempdir().unwrap();
    let version = tmp.path().join("1.0.0");
    dataset(&version);
    let out = tmp.path().join("lerobot");
    let p = LeRobotParams { images: ImageStorage::Video, ..LeRobotParams::default() };
    let s = export_lerobot(&version, &out, &p, &|_, _| {}).unwrap();
    assert!(s.files.iter().any(|f| f.starts_with("videos/observation.images.depth/")), "{:?}", s.files);
    let (color, depth) = compare(&out);
    // AV1 at crf 30 on 64×64 synthetic frames; 12-bit log depth codes (one code is < 0.04 % of
    // depth + shift) after HEVC at crf 30.
    assert!(color < 6.0, "colour mean abs error {color}");
    assert!(depth < 0.01, "depth error {depth}");
}

#[test]
fn a_damaged_export_is_a_clear_import_error() {
    let tmp = tempfile::tempdir().unwrap();
    let version = tmp.path().join("1.0.0");
    dataset(&version);
    let out = tmp.path().join("lerobot");
    export_lerobot(&version, &out, &LeRobotParams::default(), &|_, _| {}).unwrap();
    let data = out.join("data/chunk-000/file-000.parquet");
    let b = std::fs::read(&data).unwrap();
    std::fs::write(&data, &b[..b.len() / 2]).unwrap();
    let e = ingest_path(&out, &DemoParams::default()).unwrap_err().to_string();
    assert!(e.contains("file-000.parquet") && e.contains("parquet"), "{e}");
    let info = out.join("meta/info.json");
    std::fs::write(&info, "{\"codebase_version\": \"v2.1\"}").unwrap();
    let e = ingest_path(&out, &DemoParams::default()).unwrap_err().to_string();
    assert!(e.contains("info.json"), "{e}");
}
