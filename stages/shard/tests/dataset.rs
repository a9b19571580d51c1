//! End-to-end over the library: write, rewrite, change a patient, release, verify, diff.

use std::collections::BTreeMap;
use std::path::Path;

use surgforge_shard::synthetic::{synthetic_episode, synthetic_inputs};
use surgforge_shard::{
    DatasetInfo, DatasetInputs, EpisodeInput, Provenance, ShardError, ShardParams, diff, release, verify, write_dataset,
};

fn inputs(episodes: Vec<EpisodeInput>) -> DatasetInputs {
    DatasetInputs {
        info: DatasetInfo {
            name: "t".into(),
            version: "1.0.0".into(),
            description: "test".into(),
            license: "CC-BY-4.0".into(),
            creators: vec![],
            url: None,
        },
        provenance: Provenance { manifest_hash: "m".into(), code_version: "c".into(), ..Default::default() },
        patients: surgforge_shard::PatientEpisodes::group(episodes),
        extra_files: vec![],
        left_out: Vec::new(),
    }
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

fn params() -> ShardParams {
    ShardParams { row_group_rows: 3, ..Default::default() }
}

#[test]
fn deterministic_incremental_verified_and_diffed() {
    let tmp = tempfile::tempdir().unwrap();
    let data = inputs(synthetic_inputs(3, 2, 5, 16));
    let a = tmp.path().join("a");
    let s = write_dataset(&data, &params(), None, &a).unwrap();
    assert_eq!((s.patients, s.episodes, s.frames), (3, 6, 30));
    assert_eq!(s.written.len(), 3 + 6);
    assert!(verify(&a).is_empty(), "{:?}", verify(&a));

    // From scratch again: identical bytes. Over itself: everything reused, still identical.
    let b = tmp.path().join("b");
    write_dataset(&data, &params(), None, &b).unwrap();
    assert_eq!(tree(&a), tree(&b));
    let s = write_dataset(&data, &params(), Some(&b), &b).unwrap();
    assert!(s.written.is_empty() && s.reused.len() == 9);
    assert_eq!(tree(&a), tree(&b));
    // A damaged previous file is not reused: it is encoded again, and the bytes are the same.
    let shard = tree(&b).into_keys().find(|p| p.ends_with(".parquet")).unwrap();
    let mut damaged = std::fs::read(b.join(&shard)).unwrap();
    let mid = damaged.len() / 2;
    damaged[mid] ^= 1;
    std::fs::write(b.join(&shard), &damaged).unwrap();
    let s = write_dataset(&data, &params(), Some(&b), &b).unwrap();
    assert_eq!(s.written, vec![shard], "{s:?}");
    assert_eq!(tree(&a), tree(&b));

    // Patient 1 gets longer episodes: only its shard and MCAPs are rewritten.
    let mut changed = data.clone();
    let episodes = changed.patients.iter_mut().flat_map(|p| match &mut p.source {
        surgforge_shard::EpisodeSource::Memory(eps) => eps.iter_mut(),
        _ => unreachable!("in-memory inputs"),
    });
    for ep in episodes.filter(|e| e.patient_id == "case_00001") {
        let scene = ep.scene.clone();
        *ep = EpisodeInput::from_episode("case_00001", "case_00001", &synthetic_episode(&ep.episode_id, 7, 16, 99))
            .unwrap();
        ep.scene = scene;
    }
    let c = tmp.path().join("c");
    let s = write_dataset(&changed, &params(), Some(&a), &c).unwrap();
    assert!(s.written.iter().all(|p| p.contains("case_00001")), "{:?}", s.written);
    assert_eq!(s.written.len(), 3);
    assert!(verify(&c).is_empty(), "{:?}", verify(&c));
    let (ta, tc) = (tree(&a), tree(&c));
    for (p, bytes) in &ta {
        if (p.starts_with("data/") || p.starts_with("mcap/")) && !p.contains("case_00001") {
            assert_eq!(Some(bytes), tc.get(p), "{p}");
        }
    }
    let d = diff(&a, &c).unwrap();
    assert_eq!(d.episodes_changed, vec!["case_00001/demo_000", "case_00001/demo_001"]);
    assert!(d.episodes_added.is_empty() && d.episodes_removed.is_empty());
    assert_eq!(d.files_changed.iter().filter(|f| f.starts_with("data/")).count(), 1);
    assert!(diff(&a, &b).unwrap().is_empty());

    // Releases: identical is a no-op, different content under the same version is refused.
    let rel = tmp.path().join("releases");
    let r = release(&a, &rel, false, &[]).unwrap();
    assert!(!r.unchanged);
    assert!(verify(&r.dir).is_empty(), "{:?}", verify(&r.dir));
    assert!(release(&b, &rel, false, &[]).unwrap().unchanged);
    assert!(matches!(release(&c, &rel, false, &[]), Err(ShardError::ReleaseExists { .. })));

    // One flipped byte anywhere is found.
    for (p, bytes) in tree(&r.dir) {
        let path = r.dir.join(&p);
        let mut f = bytes.clone();
        let i = f.len() / 2;
        f[i] ^= 0x20;
        std::fs::write(&path, &f).unwrap();
        assert!(!verify(&r.dir).is_empty(), "flipped byte in {p} not found");
        std::fs::write(&path, &bytes).unwrap();
    }
    assert!(verify(&r.dir).is_empty());
}

#[test]
fn bad_inputs_are_errors_that_name_them() {
    let tmp = tempfile::tempdir().unwrap();
    let mut eps = synthetic_inputs(1, 1, 3, 8);
    eps[0].states.pop();
    let e = write_dataset(&inputs(eps), &params(), None, &tmp.path().join("x")).unwrap_err().to_string();
    assert!(e.contains("case_00000") && e.contains("demo_000") && e.contains("3 frames, 2 states"), "{e}");
    let mut eps = synthetic_inputs(1, 1, 3, 8);
    eps[0].episode_id = "../up".into();
    assert!(write_dataset(&inputs(eps), &params(), None, &tmp.path().join("x")).is_err());
    let bad = ShardParams { train_fraction: 0.9, ..Default::default() };
    assert!(matches!(write_dataset(&inputs(vec![]), &bad, None, &tmp.path().join("x")), Err(ShardError::Params(_))));
    assert!(!tmp.path().join("x").exists());
}

/// Episodes that record the camera pose give every shard an `observation.camera_pose` column (null
/// for the episodes without); datasets without any keep the schema they had; verify checks either.
#[test]
fn camera_poses_become_a_nullable_column_only_where_recorded() {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    use arrow_array::types::Float64Type;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let tmp = tempfile::tempdir().unwrap();
    let mut eps = synthetic_inputs(2, 2, 4, 8);
    let pose = |f: usize| [f as f64 + 0.25, -3.5, 120.0, 0.0, 0.0, 0.0, 1.0];
    eps[0].camera_poses = Some((0..4).map(pose).collect());
    let a = tmp.path().join("a");
    write_dataset(&inputs(eps.clone()), &params(), None, &a).unwrap();
    assert!(verify(&a).is_empty(), "{:?}", verify(&a));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(a.join("dataset.json")).unwrap()).unwrap();
    let feature = m["features"].as_array().unwrap().iter().find(|f| f["name"] == "observation.camera_pose").unwrap();
    assert_eq!((feature["dtype"].as_str(), feature["shape"][0].as_u64()), (Some("float64"), Some(7)));
    for (file, valid) in [("data/train/case_00000.parquet", 4usize), ("data/train/case_00001.parquet", 0)] {
        let path = ["train", "validation", "test"]
            .iter()
            .map(|s| a.join(file.replace("train", s)))
            .find(|p| p.exists())
            .unwrap();
        let reader =
            ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap()).unwrap().build().unwrap();
        let (mut got, mut nulls) = (Vec::new(), 0);
        for b in reader {
            let b = b.unwrap();
            let col = b.column_by_name("observation.camera_pose").unwrap().as_fixed_size_list();
            nulls += col.null_count();
            let v = col.values().as_primitive::<Float64Type>();
            for i in 0..col.len() {
                if col.is_valid(i) {
                    got.push((0..7).map(|k| v.value(i * 7 + k)).collect::<Vec<_>>());
                }
            }
        }
        assert_eq!((got.len(), nulls), (valid, 8 - valid), "{file}");
        for (f, g) in got.iter().enumerate() {
            assert_eq!(g, &pose(f).to_vec());
        }
    }
    // Without any camera pose: no column, as before.
    let b = tmp.path().join("b");
    eps[0].camera_poses = None;
    write_dataset(&inputs(eps.clone()), &params(), None, &b).unwrap();
    assert!(verify(&b).is_empty());
    let text = std::fs::read_to_string(b.join("dataset.json")).unwrap();
    assert!(!text.contains("camera_pose"));
    // A camera pose per frame or none.
    eps[1].camera_poses = Some(vec![pose(0)]);
    let e = write_dataset(&inputs(eps), &params(), None, &tmp.path().join("c")).unwrap_err().to_string();
    assert!(e.contains("4 frames but 1 camera poses"), "{e}");
}
