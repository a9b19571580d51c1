"""Camera guidance over ROS 2 bags and datasets, checked with the study users' tools:

- `pipeline guidance synth --format ros2` writes rosbag2 directories that `rosbags` reads: the two
  instruments, their buttons and the camera pose at exactly 125 Hz, the positions those of the MAT
  route's tuples (m), the camera's optical axis pointing at the instruments' midpoint, and with
  `--frames` the endoscope's RGB-D view at 25 Hz;
- kinematic-only synthetic bags ingest with exact counts and give the MAT route's model;
- `pipeline run` over a manifest whose patients' recordings are such bags, with `[stages.guidance]`:
  the dataset's shards carry `observation.camera_pose` (pyarrow, Hugging Face `datasets` as
  List(float64, 7)); `<out>/guidance/<version>/` holds the model, the BIC curve and the held-out
  evaluation; the CLI's `--from <dataset version>` gives the same model bytes and the same figures;
  a second run is up to date, and a changed `[stages.guidance]` reruns that stage only.

Run: .venv/bin/python -m pytest -q tests/python/test_guidance_dataset.py
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import scipy.io

from conftest import REPO
from test_demos_rosbags import ingest

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

ORIGIN_MM = np.array([784.0, 102.0, -436.0])
SAMPLES = 1250  # 10 s at 125 Hz
STEP_NS = 8_000_000


def pipeline(pipeline_bin, *args) -> subprocess.CompletedProcess:
    r = subprocess.run([str(pipeline_bin), *map(str, args)], capture_output=True, text=True)
    assert "panicked" not in r.stderr, r.stderr
    return r


def ok_json(pipeline_bin, *args):
    r = pipeline(pipeline_bin, *args, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def mat_tuples(path: Path) -> np.ndarray:
    data = scipy.io.loadmat(path)["data"]
    rows = {str(data[r, 0][0]): data[r, 1] for r in range(1, data.shape[0])}
    pos = [rows[v] * 1000.0 - ORIGIN_MM for v in ("leftTool position", "rightTool position", "camera position")]
    return np.hstack(pos)


def read_bag(path: Path) -> dict[str, list]:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with Reader(path) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_synth_bags_are_read_by_rosbags_at_125_hz(pipeline_bin, tmp_path):
    ok_json(pipeline_bin, "guidance", "synth", "--out", tmp_path / "mat", "--recordings", 1, "--samples", SAMPLES)
    ok_json(pipeline_bin, "guidance", "synth", "--format", "ros2", "--frames", "32x24", "--out", tmp_path / "bags",
            "--recordings", 1, "--samples", SAMPLES)
    want = mat_tuples(tmp_path / "mat/recording_000.mat")
    msgs = read_bag(tmp_path / "bags/recording_000")
    counts = {k: len(v) for k, v in msgs.items()}
    assert counts == {"/tools/left/pose": SAMPLES, "/tools/right/pose": SAMPLES, "/camera/pose": SAMPLES,
                      "/tools/left/button": SAMPLES, "/tools/right/button": SAMPLES,
                      "/camera/color/image_raw": SAMPLES // 5, "/camera/depth/image_raw": SAMPLES // 5,
                      "/camera/color/camera_info": SAMPLES // 5}
    for topic, cols in [("/tools/left/pose", slice(0, 3)), ("/tools/right/pose", slice(3, 6)),
                        ("/camera/pose", slice(6, 9))]:
        times = np.array([t for t, _ in msgs[topic]])
        assert (np.diff(times) == STEP_NS).all()
        got = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in msgs[topic]])
        np.testing.assert_allclose(got * 1000.0, want[:, cols], rtol=0, atol=1e-9)
    # The camera looks at the instruments' midpoint: its optical z axis points there.
    for i in range(0, SAMPLES, 97):
        q = msgs["/camera/pose"][i][1].pose.orientation
        z = quat_matrix([q.x, q.y, q.z, q.w])[:, 2]
        to_mid = (want[i, 0:3] + want[i, 3:6]) / 2 - want[i, 6:9]
        np.testing.assert_allclose(z, to_mid / np.linalg.norm(to_mid), atol=1e-9)
    # The endoscope sees both tips, at about the camera's distance.
    _, depth = msgs["/camera/depth/image_raw"][10]
    d = np.frombuffer(depth.data, "<u2").reshape(24, 32)
    dist = np.linalg.norm(want[50, 6:9] - (want[50, 0:3] + want[50, 3:6]) / 2)
    assert (d > 0).sum() >= 4 and abs(np.median(d[d > 0]) - dist) < 0.5 * dist
    _, color = msgs["/camera/color/image_raw"][10]
    rgb = np.frombuffer(color.data, np.uint8).reshape(24, 32, 3).astype(int)
    assert ((rgb[..., 0] > rgb[..., 1] + 40) & (d > 0)).any() and ((rgb[..., 1] > rgb[..., 0] + 40) & (d > 0)).any()


def test_kinematic_synth_bags_ingest_and_fit_like_the_mat_files(pipeline_bin, tmp_path):
    ok_json(pipeline_bin, "guidance", "synth", "--out", tmp_path / "mat", "--recordings", 2, "--samples", SAMPLES)
    ok_json(pipeline_bin, "guidance", "synth", "--format", "ros2", "--out", tmp_path / "bags", "--recordings", 2,
            "--samples", SAMPLES)
    mapping = {"mapping": {
        "color_topic": None, "depth_topic": None, "camera_info_topic": None,
        "cauter_pose": {"topic": "/tools/left/pose"}, "grasper_pose": {"topic": "/tools/right/pose"},
        "grasper_jaw": None, "cutting": None, "camera_pose": {"topic": "/camera/pose"},
        "buttons": {"left": {"type": "bool", "topic": "/tools/left/button"},
                    "right": {"type": "bool", "topic": "/tools/right/button"}},
    }}
    episodes = []
    for r in range(2):
        out = tmp_path / f"ingest{r}"
        res = ingest(tmp_path / f"bags/recording_{r:03}", out, mapping)
        assert res.returncode == 0, res.stderr
        ep = json.loads(res.stdout)["episodes"][0]
        assert ep["frames"] == SAMPLES
        report = json.loads((Path(ep["dir"]) / "report.json").read_text())
        counts = {s["role"]: s["count"] for s in report["topics"]}
        assert counts["camera_pose"] == counts["cauter_pose"] == counts["grasper_pose"] == SAMPLES
        assert counts["button:left"] == counts["button:right"] == SAMPLES
        episodes.append(ep["dir"])
    args = ["--components", 3, "--seed", 1]
    ok_json(pipeline_bin, "guidance", "fit", "--from", *sorted(tmp_path.glob("mat/*.mat")),
            "--out", tmp_path / "mat.json", *args)
    ok_json(pipeline_bin, "guidance", "fit", "--from", *episodes, "--out", tmp_path / "bag.json", *args)
    a = json.loads((tmp_path / "mat.json").read_text())
    b = json.loads((tmp_path / "bag.json").read_text())
    # Positions went through float32 tool states (mm): the same mixture to well under a millimetre.
    np.testing.assert_allclose(np.array(a["means"]), np.array(b["means"]), atol=0.05)
    np.testing.assert_allclose(a["priors"], b["priors"], atol=1e-4)


def guided_manifest(tmp: Path, bags: Path) -> Path:
    s = (REPO / "manifests/sample.toml").read_text().replace("../sample-data", str(REPO / "sample-data"))
    s = s.replace('out = "../build/sample"', 'out = "out"')
    s = s.replace("variants = 1\nsize_variants = [1.3]\nshape_variants = 1\n", "variants = 0\n")
    s = s.replace("variant_episodes = 1\n", "variant_episodes = 0\n")
    s = s.replace('[release]\nformats = ["lerobot"]\n', "")
    s = "\n".join(line for line in s.splitlines() if not line.startswith("demos = ")) + "\n"
    ids = re.findall(r'id = "(case_\d+)"', s)
    assert len(ids) == 4
    for k, pid in enumerate(ids):
        recs = ", ".join(f'"{bags}/recording_{2 * k + j:03}"' for j in range(2))
        s = s.replace(f'id = "{pid}"\n', f'id = "{pid}"\ndemos = [{recs}]\n', 1)
    first_patient = s.index("[[patients]]")
    s = s[:first_patient] + """[stages.demos.mapping]
cauter_pose = { topic = "/tools/left/pose" }
grasper_pose = { topic = "/tools/right/pose" }
camera_pose = { topic = "/camera/pose" }
buttons = { left = { type = "bool", topic = "/tools/left/button" }, right = { type = "bool", topic = "/tools/right/button" } }

[stages.guidance]
min_components = 1
max_components = 6

""" + s[first_patient:]
    m = tmp / "m.toml"
    m.write_text(s)
    return m


def test_stages_guidance_fits_over_the_dataset_version(pipeline_bin, tmp_path):
    ok_json(pipeline_bin, "guidance", "synth", "--format", "ros2", "--frames", "32x24", "--out", tmp_path / "bags",
            "--recordings", 8, "--samples", SAMPLES, "--seed", 3)
    m = guided_manifest(tmp_path, tmp_path / "bags")
    events = [json.loads(x) for x in ok_json(pipeline_bin, "run", "--manifest", m).splitlines()]
    done = {e["stage"]: e for e in events if e["event"] == "done" and "patient" not in e}
    assert set(done) == {"shard", "guidance"}, events
    ds = tmp_path / "out/dataset/0.1.0"
    dj = json.loads((ds / "dataset.json").read_text())
    assert dj["totals"]["episodes"] == 8 and dj["totals"]["frames"] == 8 * SAMPLES // 5
    assert any(f["name"] == "observation.camera_pose" and f["shape"] == [7] for f in dj["features"])

    # The shards: pyarrow sees the column; datasets reads it as a length-7 float64 list, images as Image.
    shards = sorted(str(p) for p in ds.glob("data/*/*.parquet"))
    t = pq.read_table(shards[0])
    assert str(t.schema.field("observation.camera_pose").type) == "fixed_size_list<item: double>[7]"
    poses = np.array(t.column("observation.camera_pose").to_pylist())
    assert poses.shape == (t.num_rows, 7) and np.isfinite(poses).all()
    np.testing.assert_allclose(np.linalg.norm(poses[:, 3:], axis=1), 1.0, atol=1e-9)
    import datasets
    d = datasets.load_dataset("parquet", data_files=shards, split="train")
    assert isinstance(d.features["observation.camera_pose"], datasets.List)
    assert d.features["observation.camera_pose"].length == 7
    assert d.features["observation.camera_pose"].feature.dtype == "float64"
    assert isinstance(d.features["observation.image"], datasets.Image)
    assert len(d[0]["observation.camera_pose"]) == 7
    assert pipeline(pipeline_bin, "verify", ds).returncode == 0

    # The artefact: model, BIC curve, evaluation; the held-out camera error beats the mean camera.
    g = tmp_path / "out/guidance/0.1.0"
    assert sorted(p.name for p in g.iterdir()) == ["bic.json", "bic.svg", "eval.json", "model.json", "record.json"]
    assert (g / "bic.svg").read_text().lstrip().startswith("<svg")
    bic = json.loads((g / "bic.json").read_text())
    assert [c["n_components"] for c in bic["curve"]] == list(range(1, 7))
    ev = json.loads((g / "eval.json").read_text())
    test = ev["splits"]["test"]
    assert test["camera_error_mm"]["mean"] < 0.6 * test["baseline_error_mm"], test
    model = json.loads((g / "model.json").read_text())
    assert model["dimensions"] == ["left_x", "left_y", "left_z", "right_x", "right_y", "right_z",
                                   "camera_x", "camera_y", "camera_z"]
    assert len(model["priors"]) == bic["chosen"]

    # The CLI over the same dataset version: the same model bytes, the same held-out figures.
    ok_json(pipeline_bin, "guidance", "fit", "--from", ds, "--split", "train", "--components", "1..6",
            "--out", tmp_path / "cli.json")
    assert (tmp_path / "cli.json").read_bytes() == (g / "model.json").read_bytes()
    cli = json.loads(ok_json(pipeline_bin, "guidance", "eval", "--model", g / "model.json", "--from", ds,
                             "--split", "test"))
    assert cli["total"]["n_samples"] == test["n_samples"]
    assert cli["total"]["camera_error_mm"] == pytest.approx(test["camera_error_mm"], rel=1e-12)

    # Up to date; a changed [stages.guidance] reruns no patient stage, and the dataset version (whose
    # provenance holds the manifest's hash) reuses every shard and MCAP.
    events = [json.loads(x) for x in ok_json(pipeline_bin, "run", "--manifest", m).splitlines()]
    assert not [e for e in events if e["event"] == "done"], events
    def guidance_row():
        rows = json.loads(ok_json(pipeline_bin, "status", "--manifest", m))
        return next(r for r in rows if r["patient"] == "(dataset)" and r["stage"] == "guidance")

    assert guidance_row()["state"] == "fresh"
    m.write_text(m.read_text().replace("max_components = 6", "max_components = 4"))
    row = guidance_row()
    assert row["state"] == "stale", row
    events = [json.loads(x) for x in ok_json(pipeline_bin, "run", "--manifest", m).splitlines()]
    done = {e["stage"]: e for e in events if e["event"] == "done"}
    assert set(done) == {"shard", "guidance"} and done["shard"]["summary"]["written"] == [], events
    assert [c["n_components"] for c in json.loads((g / "bic.json").read_text())["curve"]] == [1, 2, 3, 4]
    assert guidance_row()["state"] == "fresh"


def test_a_dataset_without_camera_poses_is_a_clear_error(pipeline_bin, built, tmp_path):
    """The sample dataset records no camera pose: `--from` it names the dataset and the fix."""
    ds = built / "build/sample/dataset/0.1.0"
    r = pipeline(pipeline_bin, "guidance", "fit", "--from", ds, "--out", tmp_path / "m.json")
    assert r.returncode == 1
    assert str(ds) in r.stderr and "camera pose" in r.stderr and "camera_pose" in r.stderr, r.stderr
    assert not (tmp_path / "m.json").exists()
