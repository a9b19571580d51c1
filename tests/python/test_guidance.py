"""Interop: `pipeline guidance` against the tools the camera-guidance study's users have.

- study-layout MAT-files written by `scipy.io.savemat` (plain and compressed) are read by
  `pipeline guidance predict / eval`, with the study's m → mm and task-origin conversion;
  and scipy reads the files `pipeline guidance synth` writes;
- our model file loaded into the `gmr` package predicts what `pipeline guidance predict` writes,
  means and covariances, to 1e-9 relative;
- our fit's mean log-likelihood is at least scikit-learn's `GaussianMixture` (same N, tolerance,
  iteration cap, regularisation) less 0.01 nats per sample.

Run: .venv/bin/python -m pytest -q tests/python/test_guidance.py   (builds the dev `pipeline` first)
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import scipy.io
from gmr import GMM
from sklearn.mixture import GaussianMixture

ORIGIN_MM = np.array([784.0, 102.0, -436.0])
TOOLS = ["left_x", "left_y", "left_z", "right_x", "right_y", "right_z"]
CAMERA = ["camera_x", "camera_y", "camera_z"]
SAMPLES = 2000
N_COMPONENTS = 3


def run(pipeline_bin, *args) -> dict:
    r = subprocess.run([str(pipeline_bin), "guidance", *map(str, args), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "panicked" not in r.stderr, r.stderr
    return json.loads(r.stdout)


def tuples_of(path: Path) -> np.ndarray:
    """A study file's n × 9 tuples (mm, task frame) as the study computes them, read with scipy."""
    data = scipy.io.loadmat(path)["data"]
    rows = {str(data[r, 0][0]): data[r, 1] for r in range(1, data.shape[0])}
    pos = [rows[v] * 1000.0 - ORIGIN_MM for v in ("leftTool position", "rightTool position", "camera position")]
    return np.hstack(pos)


def study_cell(tuples_mm: np.ndarray) -> np.ndarray:
    """The study's 9×3 cell `data` for n × 9 tuples: positions N×3 in metres, recording frame."""
    n = len(tuples_mm)
    metres = [(tuples_mm[:, 3 * j : 3 * j + 3] + ORIGIN_MM) / 1000.0 for j in range(3)]

    def speed(p):  # m/s by backward difference at 125 Hz
        return np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1) * 125.0]).reshape(1, n)

    rows = [
        ("leftTool position", metres[0], "left instrument tip position [m]"),
        ("leftTool velocity", speed(metres[0]), "left instrument speed"),
        ("leftTool button", (np.arange(n) % 50 == 0).astype(np.uint8).reshape(1, n), "left button"),
        ("rightTool position", metres[1], "right instrument tip position [m]"),
        ("rightTool velocity", speed(metres[1]), "right instrument speed"),
        ("rightTool button", np.zeros((1, n), dtype=np.uint8), "right button"),
        ("camera position", metres[2], "endoscope position [m]"),
        ("haptic pose", np.zeros((7, 1)), "haptic device pose"),
    ]
    cell = np.empty((9, 3), dtype=object)
    cell[0] = ["Variable", "Data", "Description"]
    for r, row in enumerate(rows, start=1):
        cell[r] = list(row)
    return cell


def python_demonstration(n: int, seed: int) -> np.ndarray:
    """A guided demonstration made here, independently of ours: tools on sinusoids, the camera above
    their midpoint raised with their spread, noise (mm, task frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 125.0
    tools = []
    for rest in (-40.0, 40.0):
        axes = [rng.uniform(5, 15) * np.sin(2 * np.pi * t / rng.uniform(3, 15) + rng.uniform(0, 6)) for _ in range(3)]
        axes[0] = axes[0] + rest
        tools.append(np.stack(axes, axis=1))
    mid = 0.5 * (tools[0] + tools[1])
    spread = np.linalg.norm(tools[0] - tools[1], axis=1)
    cam = mid + np.stack([0 * spread, 0 * spread, 80.0 + 0.6 * spread], axis=1) + rng.normal(0, 0.5, (n, 3))
    return np.hstack([tools[0], tools[1], cam])


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def fitted(pipeline_bin, tmp: Path) -> tuple[Path, list[Path], Path]:
    """Four synthetic recordings by our CLI; a 3-component model fitted on the first three."""
    out = tmp / "synth"
    run(pipeline_bin, "synth", "--out", out, "--recordings", 4, "--samples", SAMPLES)
    files = sorted(out.glob("recording_*.mat"))
    assert [f.name for f in files] == [f"recording_{i:03}.mat" for i in range(4)]
    model = tmp / "model.json"
    run(pipeline_bin, "fit", "--from", *files[:3], "--components", N_COMPONENTS, "--out", model)
    return model, files[:3], files[3]


def test_savemat_study_files_are_read_by_predict_and_eval(pipeline_bin, tmp_path):
    model, _, _ = fitted(pipeline_bin, tmp_path)
    n = 1500
    tuples = python_demonstration(n, 7)
    results = []
    for compress in (False, True):
        mat = tmp_path / f"scipy_{'z' if compress else 'plain'}.mat"
        scipy.io.savemat(mat, {"data": study_cell(tuples)}, do_compression=compress)
        pred = tmp_path / f"pred_{mat.stem}.csv"
        p = run(pipeline_bin, "predict", "--model", model, "--from", mat, "--out", pred)
        assert p["rows"] == n and p["from"][0]["rows"] == n, p
        header, values = read_csv(pred)
        assert header == CAMERA and values.shape == (n, 3)
        e = run(pipeline_bin, "eval", "--model", model, "--from", mat)
        assert e["total"]["n_samples"] == n and len(e["files"]) == 1, e
        # The tuples were read as the study converts them: the demonstrated camera-to-tools distance
        # and the camera error match ours computed from the mm values we wrote.
        mid = 0.5 * (tuples[:, 0:3] + tuples[:, 3:6])
        demo = np.linalg.norm(tuples[:, 6:9] - mid, axis=1).mean()
        got = e["total"]["camera_to_tools_mm"]["demonstration_mean"]
        assert abs(got - demo) < 1e-9 * demo, (got, demo)
        err = np.linalg.norm(values - tuples[:, 6:9], axis=1)
        assert abs(e["total"]["camera_error_mm"]["mean"] - err.mean()) < 1e-9 * err.mean()
        assert abs(e["total"]["camera_error_mm"]["median"] - np.median(err)) < 1e-9 * err.mean()
        assert abs(e["total"]["camera_error_mm"]["p95"] - np.percentile(err, 95)) < 1e-9 * err.mean()
        results.append((values, e["total"]))
    assert np.array_equal(results[0][0], results[1][0]), "compressed and plain files predict differently"
    assert results[0][1] == results[1][1]
    # The same queries as a CSV (the mm tuples, all nine columns) give the same predictions.
    queries = tmp_path / "queries.csv"
    with open(queries, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TOOLS + CAMERA)
        w.writerows([[repr(float(v)) for v in row] for row in tuples])
    pred = tmp_path / "pred_csv.csv"
    p = run(pipeline_bin, "predict", "--model", model, "--from", queries, "--out", pred)
    assert p["rows"] == n
    _, from_csv = read_csv(pred)
    np.testing.assert_allclose(from_csv, results[0][0], rtol=1e-9, atol=1e-9)


def test_scipy_reads_synth_files_and_gmr_predicts_what_we_predict(pipeline_bin, tmp_path):
    model, _, held_out = fitted(pipeline_bin, tmp_path)
    x = tuples_of(held_out)
    assert x.shape == (SAMPLES, 9)
    e = run(pipeline_bin, "eval", "--model", model, "--from", held_out)
    mid = 0.5 * (x[:, 0:3] + x[:, 3:6])
    demo = np.linalg.norm(x[:, 6:9] - mid, axis=1).mean()
    assert abs(e["total"]["camera_to_tools_mm"]["demonstration_mean"] - demo) < 1e-9 * demo

    m = json.loads(model.read_text())
    assert m["format"] == "surgforge-guidance-gmm" and m["dimensions"] == TOOLS + CAMERA
    k = len(m["priors"])
    g = GMM(
        n_components=k,
        priors=np.array(m["priors"]),
        means=np.array(m["means"]),
        covariances=np.array(m["covariances"]).reshape(k, 9, 9),
    )
    pred = tmp_path / "pred.csv"
    run(pipeline_bin, "predict", "--model", model, "--from", held_out, "--out", pred, "--covariance")
    header, ours = read_csv(pred)
    assert header[:3] == CAMERA and len(header) == 12
    inputs = np.arange(6)
    theirs = g.predict(inputs, x[:, :6])
    np.testing.assert_allclose(ours[:, :3], theirs, rtol=1e-9, atol=0)
    for j in range(0, SAMPLES, 97):
        cov = g.condition(inputs, x[j, :6]).to_mvn().covariance.reshape(-1)
        np.testing.assert_allclose(ours[j, 3:], cov, rtol=1e-9, atol=1e-9 * np.abs(cov).max())


def sklearn_gmm(m: dict) -> GaussianMixture:
    """A fitted-looking scikit-learn mixture with our model file's parameters."""
    k = len(m["priors"])
    g = GaussianMixture(n_components=k, covariance_type="full")
    g.weights_ = np.array(m["priors"])
    g.means_ = np.array(m["means"])
    g.covariances_ = np.array(m["covariances"]).reshape(k, 9, 9)
    g.precisions_cholesky_ = np.array([np.linalg.cholesky(np.linalg.inv(c)) for c in g.covariances_])
    return g


def test_fit_log_likelihood_matches_scikit_learn(pipeline_bin, tmp_path):
    """On these samples the 2-component optimum is unique (scikit-learn finds the same one from every
    seed), so there our fit must reach it: ≥ scikit-learn's − 0.01 nats per sample. With 3 components
    EM's local optima differ by ~0.5 nats from seed to seed on both sides, so comparing seeds says
    little; instead scikit-learn's EM started from our 3-component fit must gain < 0.01 nats per
    sample (ours is a converged EM fixed point)."""
    model3, train, _ = fitted(pipeline_bin, tmp_path)
    x = np.vstack([tuples_of(f) for f in train])
    model2 = tmp_path / "model2.json"
    run(pipeline_bin, "fit", "--from", *train, "--components", 2, "--out", model2)
    for model in (model2, model3):
        m = json.loads(model.read_text())
        ours = m["stats"]["log_likelihood"]
        assert m["stats"]["n_samples"] == len(x) == 3 * SAMPLES
        # The reported log-likelihood is the model's own, as scikit-learn scores it.
        assert abs(sklearn_gmm(m).score(x) - ours) < 1e-8 * abs(ours), (sklearn_gmm(m).score(x), ours)
        fit = m["fit"]
        same = dict(covariance_type="full", tol=fit["tol"], reg_covar=fit["reg_covar"], max_iter=fit["max_iter"])
        k = len(m["priors"])
        if k == 2:
            theirs = GaussianMixture(n_components=k, n_init=fit["n_init"], random_state=0, **same).fit(x).score(x)
            assert ours >= theirs - 0.01, (ours, theirs)
        else:
            warm = GaussianMixture(
                n_components=k,
                weights_init=np.array(m["priors"]),
                means_init=np.array(m["means"]),
                precisions_init=np.linalg.inv(np.array(m["covariances"]).reshape(k, 9, 9)),
                **same,
            ).fit(x)
            assert warm.score(x) - ours < 0.01, (warm.score(x), ours)
