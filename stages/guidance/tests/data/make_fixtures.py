"""Generates the committed fixtures of surgforge-guidance's tests (run once; the outputs are committed).

    .venv/bin/python stages/guidance/tests/data/make_fixtures.py

- study_plain.mat, study_compressed.mat: the study's layout (9×3 cell `data`) written by
  scipy.io.savemat (scipy 1.17.1), uncompressed and do_compression=True; N = 40 samples whose values
  are given by the formulas below (tests/mat_fixtures.rs recomputes them).
- gmr_model.json -> gmr_expected.json: a 4-component 9-D mixture (surgforge model
  format), 64 queries of the 6 tool coordinates (in gmr_expected.json), and the `gmr` package's (2.0.3) predictions of the 3
  camera coordinates, plus conditional covariances of the first 4 queries.
"""
import json
import os

import numpy as np
import scipy.io

HERE = os.path.dirname(os.path.abspath(__file__))
N = 40
i = np.arange(N, dtype=np.float64)


def position(k):
    # metres, recording frame: (0.784, 0.102, -0.436) is the task origin
    return np.stack([0.784 + 0.001 * (i + k), 0.102 - 0.002 * i + 0.01 * k, -0.436 + 0.0005 * i * k], axis=1)


rows = [
    ("leftTool position", position(1), "left instrument tip position [m]"),
    ("leftTool velocity", (0.01 * i).reshape(1, N), "left instrument speed"),
    ("leftTool button", (i % 3 == 0).astype(np.uint8).reshape(1, N), "left button"),
    ("rightTool position", position(2), "right instrument tip position [m]"),
    ("rightTool velocity", (0.02 * i).reshape(1, N), "right instrument speed"),
    ("rightTool button", (i % 5 == 0).astype(np.uint8).reshape(1, N), "right button"),
    ("camera position", position(3), "endoscope position [m] — UR3"),
    ("haptic pose", np.arange(7 * 4, dtype=np.float64).reshape(7, 4), "haptic device pose"),
]
cell = np.empty((9, 3), dtype=object)
cell[0] = ["Variable", "Data", "Description"]
for r, (name, data, desc) in enumerate(rows, start=1):
    cell[r] = [name, data, desc]
for name, compress in [("study_plain.mat", False), ("study_compressed.mat", True)]:
    scipy.io.savemat(os.path.join(HERE, name), {"data": cell}, do_compression=compress)

# GMR fixture
from gmr import GMM  # noqa: E402

rng = np.random.default_rng(20)
k, d = 4, 9
means = rng.normal(0, 30, size=(k, d))
covs = []
for _ in range(k):
    a = rng.normal(0, 1, size=(d, d))
    covs.append(a @ a.T * 10 + np.eye(d) * 5)
covs = np.array(covs)
priors = np.array([0.1, 0.2, 0.3, 0.4])
model = {
    "format": "surgforge-guidance-gmm", "version": 1,
    "dimensions": ["left_x", "left_y", "left_z", "right_x", "right_y", "right_z", "camera_x", "camera_y", "camera_z"],
    "units": "mm", "priors": priors.tolist(), "means": means.tolist(),
    "covariances": [c.reshape(-1).tolist() for c in covs], "fit": None, "stats": None,
}
with open(os.path.join(HERE, "gmr_model.json"), "w") as f:
    json.dump(model, f, indent=1)
queries = rng.normal(0, 35, size=(64, 6))
g = GMM(n_components=k, priors=priors, means=means, covariances=covs)
pred = g.predict(np.arange(6), queries)
cov = [g.condition(np.arange(6), queries[j]).to_mvn().covariance.reshape(-1).tolist() for j in range(4)]
with open(os.path.join(HERE, "gmr_expected.json"), "w") as f:
    json.dump({"queries": queries.tolist(), "predictions": pred.tolist(), "covariances_first_4": cov}, f)
