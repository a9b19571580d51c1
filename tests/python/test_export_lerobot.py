"""`pipeline export lerobot` on the sample dataset, opened with Hugging Face `datasets` and pyarrow:
every value equals the shards', images decode to the same pixels, the metadata follows LeRobot v3.0,
two exports are byte-identical, and bad input fails cleanly. (LeRobot itself loads the export in
scripts/lerobot-check, from its own venv.)"""

import hashlib
import io
import json
import pathlib
import subprocess

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from PIL import Image

STATE_NAMES = 16


def run(pipeline_bin, *args):
    return subprocess.run([pipeline_bin, *map(str, args)], capture_output=True, text=True)


def tree(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def export(built, pipeline_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "sample"
    r = run(pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", out, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads(r.stdout)
    return out, summary


def shard_rows(built):
    rows = {}
    for f in sorted((built / "build/sample/dataset/0.1.0/data").glob("*/*.parquet")):
        t = pq.read_table(f).to_pylist()
        for r in t:
            rows[(r["patient_id"], r["episode_id"], r["frame_index"])] = r
    return rows


def test_layout_and_metadata(export, built):
    out, summary = export
    info = json.loads((out / "meta/info.json").read_text())
    manifest = json.loads((built / "build/sample/dataset/0.1.0/dataset.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_frames"] == manifest["totals"]["frames"] == summary["frames"]
    assert info["total_episodes"] == len(manifest["episodes"]) and info["total_tasks"] == 1
    assert info["fps"] == 30 and info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet" and info["video_path"] is None
    assert list(info["features"])[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    assert info["features"]["observation.state"]["names"][0] == "cauter_x" and info["features"]["observation.state"]["shape"] == [16]
    assert info["features"]["observation.images.color"]["dtype"] == "image"
    assert info["features"]["observation.images.color"]["names"] == ["height", "width", "channels"]
    # splits are contiguous episode ranges covering every episode, train first
    ranges = [tuple(map(int, v.split(":"))) for v in info["splits"].values()]
    assert ranges[0][0] == 0 and ranges[-1][1] == info["total_episodes"]
    assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
    tasks = pd.read_parquet(out / "meta/tasks.parquet")
    assert list(tasks["task_index"]) == [0] and tasks.index[0].startswith("Cut around the tumour")
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == list(range(len(eps)))
    assert eps[0]["dataset_from_index"] == 0 and eps[-1]["dataset_to_index"] == info["total_frames"]
    assert all(a["dataset_to_index"] == b["dataset_from_index"] for a, b in zip(eps, eps[1:]))
    for e in eps:
        assert e["tasks"] == [tasks.index[0]] and e["length"] == e["dataset_to_index"] - e["dataset_from_index"]
        assert e["stats/observation.state/count"] == [e["length"]] and len(e["stats/observation.images.color/mean"]) == 3
        split = next(k for k, v in info["splits"].items() if int(v.split(":")[0]) <= e["episode_index"] < int(v.split(":")[1]))
        assert e["surgforge/split"] == split


def test_values_equal_the_shards_through_datasets(export, built):
    import datasets

    out, _ = export
    ds = datasets.load_dataset("parquet", data_files=sorted(str(p) for p in (out / "data").glob("*/*.parquet")), split="train")
    assert isinstance(ds.features["observation.images.color"], datasets.Image)
    assert isinstance(ds.features["observation.images.depth"], datasets.Image)
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    key = {e: (p, i) for e, p, i in zip(eps["episode_index"], eps["surgforge/patient_id"], eps["surgforge/episode_id"])}
    rows = shard_rows(built)
    assert len(ds) == len(rows)
    for i, r in enumerate(ds):
        assert r["index"] == i
        s = rows[(*key[r["episode_index"]], r["frame_index"])]
        assert np.array_equal(np.asarray(r["observation.state"], np.float32), np.asarray(s["observation.state"], np.float32))
        assert np.array_equal(np.asarray(r["action"], np.float32), np.asarray(s["action"], np.float32))
        assert r["timestamp_ns"] == s["timestamp_ns"]
        assert abs(r["timestamp"] - r["frame_index"] / 30) < 1e-6
        img = r["observation.images.color"]
        assert isinstance(img, Image.Image) and img.mode == "RGB"
        assert np.array_equal(np.asarray(img), np.asarray(Image.open(io.BytesIO(s["observation.image"]["bytes"])).convert("RGB")))
        depth = np.asarray(r["observation.images.depth"])
        assert np.array_equal(depth, np.asarray(Image.open(io.BytesIO(s["observation.depth"]["bytes"]))))


def lerobot_sample_indices(n):
    """lerobot.datasets.compute_stats.sample_indices."""
    k = max(min(n, 100), min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, k)).astype(int).tolist()


def test_stats_are_exact(export, built, pipeline_bin, tmp_path):
    """Numeric statistics over every frame equal numpy's; image statistics are numpy's over LeRobot's
    sample of frames by default, and over every frame with --image-stats all."""
    out, _ = export
    stats = json.loads((out / "meta/stats.json").read_text())
    rows = list(shard_rows(built).values())
    state = np.array([r["observation.state"] for r in rows], np.float32).astype(np.float64)
    s = stats["observation.state"]
    assert s["count"] == [len(rows)]
    np.testing.assert_array_equal(s["min"], state.min(0))
    np.testing.assert_array_equal(s["max"], state.max(0))
    np.testing.assert_allclose(s["mean"], state.mean(0), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(s["std"], state.std(0), rtol=1e-9, atol=1e-9)
    for q in ["q01", "q10", "q50", "q90", "q99"]:
        np.testing.assert_array_equal(s[q], np.quantile(state, int(q[1:]) / 100, axis=0))
    assert stats["index"]["max"] == [len(rows) - 1]

    def pixels(rs):
        return np.concatenate([np.asarray(Image.open(io.BytesIO(r["observation.image"]["bytes"])).convert("RGB")).reshape(-1, 3) for r in rs]) / 255.0

    def check(c, px, frames):
        assert np.asarray(c["mean"]).shape == (3, 1, 1) and c["count"] == [frames]
        np.testing.assert_allclose(np.asarray(c["mean"]).ravel(), px.mean(0), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(c["std"]).ravel(), px.std(0), rtol=1e-9)
        for q in ["q01", "q10", "q50", "q90", "q99"]:
            np.testing.assert_allclose(np.asarray(c[q]).ravel(), np.quantile(px, int(q[1:]) / 100, axis=0), rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(c["max"]).ravel(), px.max(0))

    by_episode = {}
    for (p, e, f), r in sorted(shard_rows(built).items()):
        by_episode.setdefault((p, e), []).append(r)
    sampled = [eps[i] for eps in by_episode.values() for i in lerobot_sample_indices(len(eps))]
    assert len(sampled) < len(rows)
    check(stats["observation.images.color"], pixels(sampled), len(sampled))
    every = tmp_path / "every"
    r = run(pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", every, "--image-stats", "all")
    assert r.returncode == 0, r.stderr
    check(json.loads((every / "meta/stats.json").read_text())["observation.images.color"], pixels(rows), len(rows))


def test_export_is_reproducible_and_replaces_only_exports(export, built, pipeline_bin, tmp_path):
    out, _ = export
    again = tmp_path / "again"
    r = run(pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", again)
    assert r.returncode == 0, r.stderr
    assert tree(again) == tree(out)
    # A second export over the first replaces it; a folder of other files is refused and kept.
    r = run(pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", again, "--no-depth")
    assert r.returncode == 0, r.stderr
    assert "observation.images.depth" not in json.loads((again / "meta/info.json").read_text())["features"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    r = run(pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", other)
    assert r.returncode == 1 and "not a LeRobot dataset" in r.stderr
    assert (other / "notes.txt").read_text() == "mine"


def test_damaged_dataset_is_refused(built, pipeline_bin, tmp_path):
    import shutil

    src = built / "build/sample/dataset/0.1.0"
    bad = tmp_path / "0.1.0"
    shutil.copytree(src, bad)
    shard = sorted(bad.glob("data/*/*.parquet"))[0]
    b = bytearray(shard.read_bytes())
    b[len(b) // 2] ^= 0xFF
    shard.write_bytes(bytes(b))
    out = tmp_path / "out"
    r = run(pipeline_bin, "export", "lerobot", "--dataset", bad, "--out", out)
    assert r.returncode == 1
    assert "does not verify" in r.stderr and shard.name in r.stderr, r.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_video_without_ffmpeg_is_a_clear_error(built, pipeline_bin, tmp_path):
    out = tmp_path / "v"
    env = {"PATH": str(tmp_path)}  # no ffmpeg here
    r = subprocess.run(
        [pipeline_bin, "export", "lerobot", "--dataset", built / "build/sample/dataset/0.1.0", "--out", out, "--images", "video"],
        capture_output=True, text=True, env=env,
    )
    assert r.returncode == 1 and "ffmpeg" in r.stderr and "--images parquet" in r.stderr, r.stderr
    assert not out.exists()


def test_release_carries_the_lerobot_export(built, pipeline_bin, export, tmp_path):
    """manifests/sample.toml asks for `[release] formats = ["lerobot"]`: the release holds lerobot/, byte
    for byte the export, listed in SHA256SUMS; it verifies, a flipped byte in it is found, and a second
    release is a no-op."""
    out, _ = export
    m = built / "manifests/sample.toml"
    r = run(pipeline_bin, "release", "--manifest", m, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    release = built / "build/sample/releases/sample-0.1.0"
    assert tree(release / "lerobot") == tree(out)
    sums = (release / "SHA256SUMS").read_text()
    assert "  lerobot/meta/info.json\n" in sums and "  lerobot/data/chunk-000/file-000.parquet\n" in sums
    assert "## Also in this release: `lerobot/`" in (release / "README.md").read_text()
    assert run(pipeline_bin, "verify", release).returncode == 0
    r = run(pipeline_bin, "release", "--manifest", m, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["unchanged"] is True, r.stdout + r.stderr
    import shutil

    copy = tmp_path / "rel"
    shutil.copytree(release, copy)
    f = copy / "lerobot/meta/stats.json"
    b = bytearray(f.read_bytes())
    b[10] ^= 1
    f.write_bytes(bytes(b))
    r = run(pipeline_bin, "verify", copy)
    assert r.returncode == 1 and "lerobot/meta/stats.json" in r.stderr, r.stdout + r.stderr
