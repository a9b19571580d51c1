"""The environment (`surgforge-sim`): `pipeline sim replay` on the sample dataset (every expert episode
succeeds; offsets of 5 mm fail, each with its reason), `pipeline sim render` frames opened with Pillow,
and the Python package built by maturin from stages/sim/python, checked by Gymnasium's own
environment checker and a random rollout."""

import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import REPO

DATASET = "build/sample/dataset/0.1.0"


def run(pipeline_bin, *args):
    return subprocess.run([pipeline_bin, *map(str, args)], capture_output=True, text=True)


def replay(pipeline_bin, built, *extra):
    r = run(pipeline_bin, "sim", "replay", "--dataset", built / DATASET, "--json", *extra)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout)


def test_every_sample_expert_episode_replays_as_a_success(built, pipeline_bin):
    out = replay(pipeline_bin, built)
    assert out["total"] >= 4
    for e in out["episodes"]:
        m = e["metrics"]
        assert m["success"], e
        assert m["failure"] is None
        assert m["path_coverage"] >= 0.95
        assert m["healthy_cut_mm"] == 0.0
        assert m["max_penetration_mm"] < out["params"]["penetration_limit_mm"]
        assert m["tumour_clearance_mm"] >= out["params"]["lift_clear_mm"]
    assert out["succeeded"] == out["total"]


def episode_normals(built):
    """Per episode key, the outward kidney normal at its tumour (from the dataset's scene copy)."""
    dj = json.loads((built / DATASET / "dataset.json").read_text())
    normals = {}
    for e in dj["episodes"]:
        scene = built / DATASET / "scenes" / e["patient_id"]
        suffix = e["scene_id"].removeprefix(e["patient_id"] + "_")
        if suffix != "base":
            scene = scene / "variants" / suffix
        normals[e["key"]] = np.array(json.loads((scene / "scene.json").read_text())["tumour"]["surface_normal"])
    return normals


def test_offsets_of_5_mm_fail_with_their_reasons(built, pipeline_bin):
    for key, n in sorted(episode_normals(built).items())[:4]:
        # Lifted off the tissue by 5 mm: the cut misses the path, the tumour never comes free.
        up = replay(pipeline_bin, built, "--episode", key, "--offset-mm", ",".join(f"{v * 5:.6f}" for v in n))
        m = up["episodes"][0]["metrics"]
        assert not m["success"] and m["failure"] == "timeout", (key, m)
        assert m["path_coverage"] < 0.95 and not m["tumour_free"]
        # Pushed 5 mm into the kidney: deeper than the 4 mm limit.
        down = replay(pipeline_bin, built, "--episode", key, "--offset-mm", ",".join(f"{-v * 5:.6f}" for v in n))
        m = down["episodes"][0]["metrics"]
        assert m["failure"] in ("penetration", "healthy_tissue_cut"), (key, m)
        assert m["max_penetration_mm"] > 1.0 or m["healthy_cut_mm"] > 10.0


def test_replay_errors_name_the_episode_or_the_file(built, pipeline_bin, tmp_path):
    r = run(pipeline_bin, "sim", "replay", "--dataset", built / DATASET, "--episode", "nobody/none")
    assert r.returncode == 1 and "nobody/none" in r.stderr
    r = run(pipeline_bin, "sim", "replay", "--dataset", tmp_path)
    assert r.returncode == 1 and "dataset.json" in r.stderr
    bad = tmp_path / "p.toml"
    bad.write_text("cut_tolerance_mm = -1\n")
    r = run(pipeline_bin, "sim", "replay", "--dataset", built / DATASET, "--params", bad)
    assert r.returncode == 1 and "cut_tolerance_mm" in r.stderr and "p.toml" in r.stderr
    r = run(pipeline_bin, "sim", "replay", "--dataset", built / DATASET, "--offset-mm", "1,2")
    assert r.returncode == 2


def test_render_writes_frames_that_show_the_task(built, pipeline_bin, tmp_path):
    scene = built / "build/sample/work/case_00000/scene"
    r = run(pipeline_bin, "sim", "render", "--scene", scene, "--out", tmp_path, "--every", "20",
            "--width", "96", "--height", "80", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["metrics"]["success"]
    frames = sorted(tmp_path.glob("frame_*.png"))
    assert len(frames) == out["frames_written"] >= 5
    first, last = (np.asarray(Image.open(f)) for f in (frames[0], frames[-1]))
    assert first.shape == (80, 96, 3) and first.dtype == np.uint8
    assert (first != last).any()
    depth = np.asarray(Image.open(tmp_path / frames[0].name.replace("frame_", "depth_")))
    assert depth.shape == (80, 96) and depth.max() > 0
    assert json.loads((tmp_path / "metrics.json").read_text())["success"]


@pytest.fixture(scope="session")
def surgforge_sim(tmp_path_factory):
    """The Python package as users get it: a wheel built by maturin from stages/sim/python, installed
    into a fresh folder on sys.path."""
    wheels = tmp_path_factory.mktemp("wheels")
    site = tmp_path_factory.mktemp("site")
    maturin = pathlib.Path(sys.executable).parent / "maturin"
    r = subprocess.run(
        [maturin, "build", "-m", REPO / "stages/sim/python/Cargo.toml", "--profile", "dev", "-o", wheels, "-q"],
        cwd=REPO, capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = wheels.glob("surgforge_sim-*.whl")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", site, wheel],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    sys.path.insert(0, str(site))
    import surgforge_sim

    return surgforge_sim


def test_gymnasium_checks_the_environment(built, surgforge_sim):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    scene = built / "build/sample/work/case_00001/scene"
    env = gym.make("surgforge/TumourRemoval-v0", scene_dir=scene, params={"width": 64, "height": 48, "time_limit_s": 3.0})
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"observation.images.color", "observation.images.depth", "observation.state"}
    assert obs["observation.images.color"].shape == (48, 64, 3)
    assert obs["observation.images.depth"].shape == (48, 64, 1) and obs["observation.images.depth"].dtype == np.uint16
    assert obs["observation.state"].shape == (16,)
    assert surgforge_sim.STATE_NAMES[0] == "cauter_x" and len(surgforge_sim.STATE_NAMES) == 16
    # A random rollout: every observation inside the space, every episode ending with a reason.
    ended = 0
    for i in range(300):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            assert info["failure"] in ("penetration", "healthy_tissue_cut", "tumour_dropped", "left_workspace", "timeout")
            assert reward == 0.0
            ended += 1
            obs, info = env.reset(seed=i)
    assert ended >= 1
    # Same seed, same first observation.
    a, _ = env.reset(seed=5)
    b, _ = env.reset(seed=5)
    assert all((a[k] == b[k]).all() for k in a)


def test_a_dataset_episode_succeeds_through_the_python_env(built, surgforge_sim):
    """The sample dataset's actions, stepped from Python at the dataset's frame rate, complete the task."""
    import pyarrow.parquet as pq

    dj = json.loads((built / DATASET / "dataset.json").read_text())
    e = dj["episodes"][0]
    table = pq.read_table(built / DATASET / e["file"], columns=["observation.state", "action"])
    rows = table.slice(e["row_start"], e["length"])
    states = np.asarray(rows.column("observation.state").to_pylist(), dtype=np.float32)
    actions = np.asarray(rows.column("action").to_pylist(), dtype=np.float32)
    env = surgforge_sim.SurgforgeEnv(built / DATASET / "scenes" / e["patient_id"], params={"width": 32, "height": 32})
    env.reset(seed=0, options={"state": states[0]})
    total = 0.0
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        total += reward
        if terminated or truncated:
            break
    assert info["success"], info
    assert total == 1.0
