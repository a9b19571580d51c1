//! Cross-checks against files made by the Python tools (tests/data/make_fixtures.py): MAT-files
//! written by scipy.io.savemat, and predictions of the `gmr` package.

use std::path::PathBuf;

use surgforge_guidance::{ModelFile, Regression, TASK_ORIGIN_MM, read_model, read_study};

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

#[test]
fn reads_the_study_layout_as_scipy_writes_it() {
    const N: usize = 40;
    for file in ["study_plain.mat", "study_compressed.mat"] {
        let rec = read_study(&data(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(rec.len(), N, "{file}");
        for i in 0..N {
            let fi = i as f64;
            for (slot, k) in [(0, 1.0), (3, 2.0), (6, 3.0)] {
                // The script's metres, back through m → mm and the task origin.
                let m = [0.784 + 0.001 * (fi + k), 0.102 - 0.002 * fi + 0.01 * k, -0.436 + 0.0005 * fi * k];
                for j in 0..3 {
                    let want = m[j] * 1000.0 - TASK_ORIGIN_MM[j];
                    let got = rec.tuples[i * 9 + slot + j];
                    assert!((got - want).abs() < 1e-9, "{file}: sample {i} slot {slot} axis {j}: {got} vs {want}");
                }
            }
            assert_eq!(rec.left_button[i], (i % 3 == 0) as u8);
            assert_eq!(rec.right_button[i], (i % 5 == 0) as u8);
            assert!((rec.left_velocity[i] - 0.01 * fi).abs() < 1e-15);
            assert!((rec.right_velocity[i] - 0.02 * fi).abs() < 1e-15);
        }
        let (dims, values) = rec.haptic_pose.as_ref().expect("haptic pose");
        assert_eq!(dims, &vec![7, 4]);
        // Column-major: element (r, c) = 4r + c.
        assert_eq!(values[1], 4.0);
        let cam = rec.descriptions.iter().find(|(n, _)| n == "camera position").expect("camera description");
        assert_eq!(cam.1, "endoscope position [m] — UR3");
    }
}

#[test]
fn gmr_matches_the_python_package() {
    let model: ModelFile = read_model(&data("gmr_model.json")).expect("model");
    let gmm = model.gmm().expect("gmm");
    let inputs = model.indices(&["left_x", "left_y", "left_z", "right_x", "right_y", "right_z"]).expect("inputs");
    let outputs = model.indices(&["camera_x", "camera_y", "camera_z"]).expect("outputs");
    let r = Regression::new(&gmm, &inputs, &outputs).expect("regression");
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(data("gmr_expected.json")).expect("read")).expect("json");
    let rows = |key: &str| -> Vec<Vec<f64>> { serde_json::from_value(expected[key].clone()).expect("rows") };
    let queries = rows("queries");
    let want = rows("predictions");
    let flat: Vec<f64> = queries.concat();
    let got = r.predict_batch(&flat).expect("batch");
    let scale = want.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut worst = 0.0f64;
    for (q, w) in want.iter().enumerate() {
        for o in 0..3 {
            let g = got[q * 3 + o];
            // Relative to the value, with the outputs' scale as the floor for values near zero.
            worst = worst.max((g - w[o]).abs() / w[o].abs().max(1e-3 * scale));
        }
    }
    assert!(worst < 1e-9, "worst relative difference {worst:e}");
    for (q, w) in rows("covariances_first_4").iter().enumerate() {
        let (_, cov) = r.predict_with_covariance(&queries[q]).expect("covariance");
        for (a, b) in cov.iter().zip(w) {
            assert!((a - b).abs() <= 1e-9 * b.abs().max(1e-3), "query {q}: covariance {a} vs {b}");
        }
    }
}
