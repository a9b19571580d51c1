//! `pipeline guidance synth | fit | predict | eval` end to end: synthetic study MAT-files, a fit
//! whose model file has the documented shape and the same bytes every time, a held-out camera
//! error bounded by what the synthetic rule allows, a BIC sweep with its curve, and broken
//! MAT-files that fail with exit code 1 and the file's name, never a panic.

use std::path::{Path, PathBuf};
use std::process::Output;
use surgforge_guidance::synthetic::{GuidanceRule, guided_demonstration};
use surgforge_guidance::{TUPLE_NAMES, read_study};
use surgforge_tests::*;

const SAMPLES: usize = 3000;

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

fn ok(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", text(o));
    assert!(!text(o).contains("panicked"), "{}", text(o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(o)))
}

/// Four synthetic recordings (seeds 0–3) in `dir/all`; the first three are the training files.
fn synth(dir: &Path) -> (Vec<PathBuf>, PathBuf) {
    let all = dir.join("all");
    let n = SAMPLES.to_string();
    let r = ok(&pipeline(&["guidance", "synth", "--out", &s(&all), "--recordings", "4", "--samples", &n, "--json"]));
    assert_eq!(r["recordings"].as_array().map(Vec::len), Some(4), "{r}");
    let files: Vec<PathBuf> = (0..4).map(|i| all.join(format!("recording_{i:03}.mat"))).collect();
    (files[..3].to_vec(), files[3].clone())
}

fn fit(train: &[PathBuf], extra: &[&str], out: &Path) -> serde_json::Value {
    let mut args = vec!["guidance".to_string(), "fit".into(), "--from".into()];
    args.extend(train.iter().map(|p| s(p)));
    args.extend(extra.iter().map(|a| a.to_string()));
    args.extend(["--out".into(), s(out), "--json".into()]);
    ok(&pipeline(&args.iter().map(String::as_str).collect::<Vec<_>>()))
}

/// Mean distance of the demonstrated camera from where the synthetic rule puts it without its lag
/// (midpoint raised by base + zoom · spread): the error of the rule itself used as a memoryless
/// predictor. It holds the noise (E|n| = σ·√(8/π) ≈ 0.80 mm for σ = 0.5 mm per axis) and the lag's
/// share (the camera trails the tools by 0.4 s, several mm at these speeds), which no prediction
/// from the tools at one instant can remove.
fn memoryless_rule_error(file: &Path) -> f64 {
    let rule = GuidanceRule::default();
    let rec = read_study(file).unwrap();
    let rows = rec.tuples.chunks_exact(9);
    let n = rows.len() as f64;
    rows.map(|t| {
        let spread = (0..3).map(|a| (t[a] - t[3 + a]).powi(2)).sum::<f64>().sqrt();
        let mut target = [0, 1, 2].map(|a| 0.5 * (t[a] + t[3 + a]));
        target[2] += rule.base_distance_mm + rule.zoom_per_mm * spread;
        (0..3).map(|a| (t[6 + a] - target[a]).powi(2)).sum::<f64>().sqrt()
    })
    .sum::<f64>()
        / n
}

#[test]
fn synth_fit_eval_and_predict_on_held_out_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let (train, held_out) = synth(dir.path());

    // The files read back as the synthetic mm tuples (metres + task origin written, undone on reading).
    let rec = read_study(&train[1]).unwrap();
    let want = guided_demonstration(SAMPLES, &GuidanceRule::default(), 1);
    assert_eq!(rec.tuples.len(), want.len());
    let worst = rec.tuples.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-9, "the file's tuples differ from the synthetic ones by up to {worst} mm");
    // Same arguments, same bytes; compressed files hold the same tuples.
    let again = dir.path().join("again");
    let comp = dir.path().join("compressed");
    let n = SAMPLES.to_string();
    ok(&pipeline(&["guidance", "synth", "--out", &s(&again), "--recordings", "4", "--samples", &n, "--json"]));
    ok(&pipeline(&[
        "guidance",
        "synth",
        "--out",
        &s(&comp),
        "--recordings",
        "4",
        "--samples",
        &n,
        "--compress",
        "--json",
    ]));
    for i in 0..4 {
        let name = format!("recording_{i:03}.mat");
        let a = std::fs::read(dir.path().join("all").join(&name)).unwrap();
        assert!(a == std::fs::read(again.join(&name)).unwrap(), "{name}: synth wrote different bytes");
        let c = std::fs::read(comp.join(&name)).unwrap();
        assert!(c.len() < a.len(), "{name}: compressed {} ≥ plain {}", c.len(), a.len());
        assert_eq!(
            read_study(&comp.join(&name)).unwrap().tuples,
            read_study(&dir.path().join("all").join(&name)).unwrap().tuples
        );
    }

    // Fit: the model file's format and shape.
    let model = dir.path().join("model.json");
    let summary = fit(&train, &["--components", "3"], &model);
    assert_eq!(
        (summary["n_samples"].as_u64(), summary["n_components"].as_u64()),
        (Some(3 * SAMPLES as u64), Some(3)),
        "{summary}"
    );
    assert_eq!(summary["converged"], true, "{summary}");
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&model).unwrap()).unwrap();
    assert_eq!(m["format"], "surgforge-guidance-gmm");
    assert_eq!(m["version"], 1);
    assert_eq!(m["units"], "mm");
    let dims: Vec<&str> = m["dimensions"].as_array().unwrap().iter().map(|d| d.as_str().unwrap()).collect();
    assert_eq!(dims, TUPLE_NAMES);
    let priors: Vec<f64> = m["priors"].as_array().unwrap().iter().map(|p| p.as_f64().unwrap()).collect();
    assert_eq!(priors.len(), 3);
    assert!((priors.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{priors:?}");
    assert!(m["means"].as_array().unwrap().iter().all(|v| v.as_array().unwrap().len() == 9));
    assert!(m["covariances"].as_array().unwrap().iter().all(|v| v.as_array().unwrap().len() == 81));
    assert_eq!(m["covariances"].as_array().unwrap().len(), 3);
    assert_eq!(m["fit"]["n_components"], 3);
    assert_eq!(m["stats"]["n_samples"], 3 * SAMPLES);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains("tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");

    // The same fit twice: the same bytes.
    let model2 = dir.path().join("model2.json");
    fit(&train, &["--components", "3"], &model2);
    assert!(std::fs::read(&model).unwrap() == std::fs::read(&model2).unwrap(), "two fits gave different model files");

    // Eval on the held-out recording. A memoryless predictor of this rule cannot do better than the
    // rule's own unlagged error (noise + lag); 3 components approximate the spread's norm by 3
    // planes, so allow half as much again. And far below the baseline of the mean camera position.
    let e = ok(&pipeline(&["guidance", "eval", "--model", &s(&model), "--from", &s(&held_out), "--json"]));
    let total = &e["total"];
    let mean = total["camera_error_mm"]["mean"].as_f64().unwrap();
    let floor = memoryless_rule_error(&held_out);
    let baseline = total["baseline_error_mm"].as_f64().unwrap();
    assert!(floor > 0.8 && floor < 10.0, "the rule's own memoryless error {floor} mm");
    assert!(mean < 1.5 * floor, "held-out camera error {mean} mm ≥ 1.5 × the rule's memoryless {floor} mm: {e}");
    assert!(mean < 0.5 * baseline, "held-out camera error {mean} mm is not well below the mean camera's {baseline} mm");
    let q = |k: &str| total["camera_error_mm"][k].as_f64().unwrap();
    assert!(q("median") <= q("p95") && q("p95") <= q("max") && q("median") > 0.0, "{total}");
    assert_eq!(total["n_samples"], SAMPLES);
    assert_eq!(e["files"].as_array().map(Vec::len), Some(1));
    assert_eq!(e["files"][0]["file"], s(&held_out));
    let z = &total["camera_to_tools_mm"];
    let (demo, pred) = (z["demonstration_mean"].as_f64().unwrap(), z["predicted_mean"].as_f64().unwrap());
    // The camera sits ≥ 80 mm above the tools' midpoint; the predicted zoom follows the demonstrated one.
    assert!(demo > 80.0 && (demo - pred).abs() < 0.05 * demo, "{z}");
    assert!(z["mean_abs_difference"].as_f64().unwrap() < mean, "{z}");
    // The compressed copy of the held-out file evaluates the same.
    let ec = ok(&pipeline(&[
        "guidance",
        "eval",
        "--model",
        &s(&model),
        "--from",
        &s(&comp.join("recording_003.mat")),
        "--json",
    ]));
    assert_eq!(
        ec["total"],
        e["total"]
            .as_object()
            .map(|o| {
                let mut o = o.clone();
                o.insert("file".into(), serde_json::Value::Null);
                serde_json::Value::Object(o)
            })
            .unwrap()
    );
    // Plain output: a row per file and a total.
    let plain = pipeline(&["guidance", "eval", "--model", &s(&model), "--from", &s(&dir.path().join("all"))]);
    assert!(plain.status.success(), "{}", text(&plain));
    let out = String::from_utf8_lossy(&plain.stdout);
    assert_eq!(out.lines().count(), 1 + 4 + 1, "{out}");
    assert!(out.lines().last().unwrap().starts_with("total"), "{out}");

    // Predict: a CSV with a header and one row per sample, the covariance's 9 values with --covariance.
    let csv = dir.path().join("pred.csv");
    let p = ok(&pipeline(&[
        "guidance",
        "predict",
        "--model",
        &s(&model),
        "--from",
        &s(&held_out),
        "--out",
        &s(&csv),
        "--covariance",
        "--json",
    ]));
    assert_eq!(p["rows"], SAMPLES);
    let text_csv = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..3], ["camera_x", "camera_y", "camera_z"]);
    assert_eq!(header.len(), 3 + 9);
    assert_eq!(header[3 + 5], "cov_camera_y_camera_z");
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), SAMPLES);
    // The covariance is symmetric (to rounding: the mixture's sum runs in another order for (a, b)
    // and (b, a)) with a positive diagonal; the means are eval's predictions.
    for (i, r) in rows.iter().enumerate() {
        let scale = r[3] + r[7] + r[11];
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * scale;
        assert!(r[3] > 0.0 && r[7] > 0.0 && r[11] > 0.0, "row {i}: {r:?}");
        assert!(close(r[4], r[6]) && close(r[5], r[9]) && close(r[8], r[10]), "row {i}: {r:?}");
    }
    let rec = read_study(&held_out).unwrap();
    let err: f64 = rows
        .iter()
        .zip(rec.tuples.chunks_exact(9))
        .map(|(r, t)| (0..3).map(|a| (r[a] - t[6 + a]).powi(2)).sum::<f64>().sqrt())
        .sum::<f64>()
        / SAMPLES as f64;
    assert!((err - mean).abs() <= 1e-12 * mean, "predict's rows give a mean error {err}, eval said {mean}");
}

#[test]
fn component_sweep_writes_the_curve_and_chooses_the_lowest_bic() {
    let dir = tempfile::tempdir().unwrap();
    let (train, _) = synth(dir.path());
    let model = dir.path().join("m.json");
    let svg = dir.path().join("curves/bic.svg");
    let summary = fit(&train, &["--components", "1..6", "--curve", &s(&svg)], &model);
    let svg_text = std::fs::read_to_string(&svg).unwrap();
    assert!(svg_text.starts_with("<svg") && svg_text.contains("</svg>"), "{svg_text}");
    let curve: serde_json::Value = serde_json::from_slice(&std::fs::read(svg.with_extension("json")).unwrap()).unwrap();
    let points = curve["curve"].as_array().unwrap();
    let ns: Vec<u64> = points.iter().map(|p| p["n_components"].as_u64().unwrap()).collect();
    assert_eq!(ns, [1, 2, 3, 4, 5, 6]);
    let min = points.iter().min_by(|a, b| a["bic"].as_f64().unwrap().total_cmp(&b["bic"].as_f64().unwrap())).unwrap();
    assert_eq!(curve["chosen"], min["n_components"], "{curve}");
    assert_eq!(summary["n_components"], curve["chosen"], "{summary}");
    assert_eq!(summary["curve_json"], s(&svg.with_extension("json")));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&model).unwrap()).unwrap();
    assert_eq!(m["priors"].as_array().map(Vec::len) as Option<usize>, curve["chosen"].as_u64().map(|n| n as usize));
    // BIC falls from one component: the data are not one Gaussian.
    assert!(points[0]["bic"].as_f64().unwrap() > min["bic"].as_f64().unwrap());
}

#[test]
fn broken_mat_files_fail_with_their_name_and_exit_1() {
    let dir = tempfile::tempdir().unwrap();
    let (train, held_out) = synth(dir.path());
    let good = std::fs::read(&held_out).unwrap();
    let truncated = dir.path().join("truncated.mat");
    std::fs::write(&truncated, &good[..good.len() / 2]).unwrap();
    let garbage = dir.path().join("garbage.mat");
    std::fs::write(&garbage, b"this is not a MAT-file at all, just some text").unwrap();
    let header_only = dir.path().join("header_only.mat");
    std::fs::write(&header_only, &good[..128]).unwrap();
    let model = dir.path().join("m.json");
    fit(&train, &["--components", "2"], &model);
    for bad in [&truncated, &garbage, &header_only] {
        let name = bad.file_name().unwrap().to_string_lossy().into_owned();
        let runs = [
            pipeline(&[
                "guidance",
                "fit",
                "--from",
                &s(&train[0]),
                &s(bad),
                "--components",
                "2",
                "--out",
                &s(&dir.path().join("x.json")),
            ]),
            pipeline(&["guidance", "eval", "--model", &s(&model), "--from", &s(bad)]),
            pipeline(&[
                "guidance",
                "predict",
                "--model",
                &s(&model),
                "--from",
                &s(bad),
                "--out",
                &s(&dir.path().join("x.csv")),
            ]),
        ];
        for o in &runs {
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{name}: {}", text(o));
            assert!(err.contains(&name) && err.contains("error:"), "{name}: stderr does not name the file: {err}");
            assert!(!err.contains("panicked"), "{name}: {err}");
        }
    }
    assert!(
        !dir.path().join("x.json").exists() && !dir.path().join("x.csv").exists(),
        "a failed command wrote its output"
    );
    // A broken model file, too.
    std::fs::write(dir.path().join("bad.json"), b"{\"format\": 1").unwrap();
    let o = pipeline(&["guidance", "eval", "--model", &s(&dir.path().join("bad.json")), "--from", &s(&held_out)]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.json"), "{}", text(&o));
    // Bad usage is exit 2.
    let o = pipeline(&[
        "guidance",
        "fit",
        "--from",
        &s(&train[0]),
        "--inputs",
        "nose",
        "--out",
        &s(&dir.path().join("y.json")),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nose"), "{}", text(&o));
}

/// The recordings as the demos stage writes them: kinematic-only episode directories whose states
/// carry the tools (cauter = left, grasper = right) and whose `camera_pose.csv` carries the camera.
fn as_episode_dirs(files: &[PathBuf], dir: &Path) -> Vec<PathBuf> {
    use surgforge_contract::ToolState;
    use surgforge_demos::episode::actions_from_states;
    use surgforge_demos::messages::Pose;
    use surgforge_demos::{Episode, Frame, RgbImage, SyncReport, write_episode_dir};
    files
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let rec = read_study(f).unwrap();
            let rows: Vec<&[f64]> = rec.tuples.chunks(9).collect();
            let states: Vec<ToolState> = rows
                .iter()
                .map(|r| {
                    let mut s = [0f32; 16];
                    s[..3].copy_from_slice(&[r[0] as f32, r[1] as f32, r[2] as f32]);
                    s[7..10].copy_from_slice(&[r[3] as f32, r[4] as f32, r[5] as f32]);
                    (s[6], s[13]) = (1.0, 1.0);
                    ToolState(s)
                })
                .collect();
            let ep = Episode {
                id: format!("episode_{i:03}"),
                actions: actions_from_states(&states),
                states,
                frames: (0..rows.len())
                    .map(|k| Frame {
                        timestamp_ns: k as i64 * 8_000_000,
                        color: RgbImage { width: 0, height: 0, data: Vec::new() },
                        depth: None,
                    })
                    .collect(),
                camera_info: None,
                report: SyncReport::default(),
                camera_poses: Some(
                    rows.iter()
                        .map(|r| Pose { position: [r[6], r[7], r[8]], orientation: [0.0, 0.0, 0.0, 1.0] })
                        .collect(),
                ),
                buttons: Vec::new(),
                frame_clock: Some("/camera/pose".into()),
            };
            write_episode_dir(&ep, dir).unwrap()
        })
        .collect()
}

#[test]
fn episodes_with_a_camera_pose_are_recordings_too() {
    let tmp = tempfile::tempdir().unwrap();
    let (train, held_out) = synth(tmp.path());
    let episodes = tmp.path().join("demos").join("episodes");
    let dirs = as_episode_dirs(&train, &episodes);
    assert_eq!(dirs.len(), 3);
    let model = tmp.path().join("from_episodes.json");
    // The demos stage's directory (its episodes/ subfolder) names all three.
    let r = fit(&[tmp.path().join("demos")], &["--components", "3"], &model);
    assert_eq!(r["n_samples"], 3 * SAMPLES, "{r}");
    // Tools as f32 in states.csv, the camera as f64: the fit sees the MAT route's data to f32 rounding.
    let from_mat = tmp.path().join("from_mat.json");
    let m = fit(&train, &["--components", "3"], &from_mat);
    let (a, b) = (r["log_likelihood"].as_f64().unwrap(), m["log_likelihood"].as_f64().unwrap());
    assert!((a - b).abs() < 0.05, "log-likelihood from episodes {a} vs from MAT files {b}");
    let e = ok(&pipeline(&["guidance", "eval", "--model", &s(&model), "--from", &s(&held_out), "--json"]));
    assert!(e["total"]["camera_error_mm"]["mean"].as_f64().is_some(), "{e}");
    // An episode without a camera pose says what is missing.
    let plain = tmp.path().join("plain");
    let d = &dirs[0];
    std::fs::create_dir_all(&plain).unwrap();
    for f in ["episode.json", "states.csv"] {
        std::fs::copy(d.join(f), plain.join(f)).unwrap();
    }
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(plain.join("episode.json")).unwrap()).unwrap();
    let mut j = j;
    j["has_camera_pose"] = serde_json::Value::Bool(false);
    std::fs::write(plain.join("episode.json"), serde_json::to_vec(&j).unwrap()).unwrap();
    let o = pipeline(&[
        "guidance",
        "fit",
        "--from",
        &s(&plain),
        "--components",
        "2",
        "--out",
        &s(&tmp.path().join("x.json")),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("camera_pose") && text(&o).contains("plain"), "{}", text(&o));
}
