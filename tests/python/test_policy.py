"""The policy (`surgforge-policy`) from the command line on the sample dataset: `pipeline policy train`
(a tiny network, two epochs, progress as JSON events with validation figures), `pipeline policy eval`
(the policy beside the mean-trajectory baseline, on the test split's frames) and `pipeline policy
rollout` (closed loop in a held-out scene's environment until it ends, for both controllers), and
errors that name the missing file."""

import json
import struct
import subprocess

DATASET = "build/sample/dataset/0.1.0"

TINY = """[network]
image_size = 32
patch_size = 8
vit_dim = 16
vit_depth = 1
vit_heads = 2
action_hidden = 16
action_dim = 8
lstm_hidden = 16
attention_heads = 2
window = 4
[train]
epochs = 2
batch_size = 16
learning_rate = 1e-3
stride = 8
"""


def run(pipeline_bin, *args):
    return subprocess.run([pipeline_bin, *map(str, args)], capture_output=True, text=True)


def test_policy_trains_evaluates_and_rolls_out_on_the_sample(built, pipeline_bin, tmp_path):
    ds = built / DATASET
    dj = json.loads((ds / "dataset.json").read_text())
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    out = tmp_path / "run"
    r = run(pipeline_bin, "policy", "train", "--dataset", ds, "--config", cfg, "--out", out, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines() if line.strip()]
    epochs = [e["record"] for e in events if e["event"] == "epoch"]
    assert [e["epoch"] for e in epochs] == [0, 1]
    val_frames = sum(e["length"] for e in dj["episodes"] if e["split"] == "validation")
    for e in epochs:
        assert e["train_loss"] > 0 and e["samples_per_s"] > 0
        # The sample's four patients split into train and test only: no validation figures then.
        if val_frames:
            assert e["validation"]["frames"] == val_frames
        else:
            assert e["validation"] is None and e["validation_loss"] is None
    assert events[-1]["event"] == "finished"
    # The weights are a safetensors file: an 8-byte header length, a JSON header of f32 tensors.
    blob = (out / "model/weights.safetensors").read_bytes()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    tensors = {k: v for k, v in header.items() if k != "__metadata__"}
    assert tensors and all(v["dtype"] == "F32" for v in tensors.values())
    assert max(v["data_offsets"][1] for v in tensors.values()) == len(blob) - 8 - n
    desc = json.loads((out / "model/policy.json").read_text())
    assert desc["format"] == "surgforge-policy" and desc["config"]["network"]["window"] == 4

    r = run(pipeline_bin, "policy", "eval", "--model", out / "model", "--dataset", ds, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    assert [row["name"] for row in rep["rows"]] == ["policy (w = 4)", "mean trajectory", "hold the last action"]
    test_frames = sum(e["length"] for e in dj["episodes"] if e["split"] == "test")
    for row in rep["rows"]:
        m = row["metrics"]
        assert m["frames"] == test_frames
        assert row["position_mae_cm"] >= 0 and 0 <= m["cutting_accuracy"] <= 1
    text = run(pipeline_bin, "policy", "eval", "--model", out / "model", "--dataset", ds)
    assert text.returncode == 0 and "mean trajectory" in text.stdout and "cauter cm" in text.stdout

    # The sample's expert records with a 40-degree camera (manifests/sample.toml).
    params = tmp_path / "sim.toml"
    params.write_text("fov_y_deg = 40.0\n")
    traj = tmp_path / "trajectories"
    r = run(pipeline_bin, "policy", "rollout", "--model", out / "model", "--dataset", ds, "--environments", "1",
            "--params", params, "--trajectories", traj, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    # One trajectory file per rollout: every action stepped, as many as the episode's steps.
    files = sorted(traj.glob("*.json"))
    assert len(files) == len(rep["rollouts"]) == 3
    for ro in rep["rollouts"]:
        env = ro["environment"].replace("/", "__")
        name = f"{env}__{ro['controller']}.json".replace(" ", "_").replace("(", "_").replace(")", "_").replace("=", "_")
        t = json.loads((traj / name).read_text())
        assert t["controller"] == ro["controller"] and t["success"] == ro["success"] and t["control_hz"] == 30
        assert len(t["actions"]) == ro["metrics"]["steps"] and all(len(a) == 16 for a in t["actions"])
    assert [ro["controller"] for ro in rep["rollouts"]] == ["policy (w = 4)", "mean trajectory", "recorded demonstration"]
    for ro in rep["rollouts"]:
        m = ro["metrics"]
        assert m["done"] and m["steps"] > 0
        assert ro["success"] == (ro["failure"] is None)
        assert ro["failure"] in (None, "penetration", "healthy_tissue_cut", "tumour_dropped", "left_workspace", "timeout")
    for s in rep["summary"]:
        assert s["environments"] == 1 and s["successes"] + sum(s["failures"].values()) == 1


def test_training_starts_from_a_pretrained_vit(built, pipeline_bin, repo, tmp_path):
    """`--vit-weights`: a timm checkpoint (the parity fixture of stages/policy/tests/vit_import.rs)
    starts the encoder, widened to RGB-D, and the model says where its ViT came from; resuming with
    another file is refused."""
    ds = built / DATASET
    fixtures = repo / "stages/policy/tests/fixtures"
    cfg = tmp_path / "vit.toml"
    cfg.write_text(
        "[network]\nimage_size = 32\npatch_size = 8\nvit_dim = 32\nvit_depth = 2\nvit_heads = 4\n"
        "vit_mlp_ratio = 2\naction_hidden = 16\naction_dim = 8\nlstm_hidden = 16\nattention_heads = 2\n"
        "window = 2\n[train]\nepochs = 1\nstride = 16\nlearning_rate = 1e-3\n"
    )
    out = tmp_path / "run"
    r = run(pipeline_bin, "policy", "train", "--dataset", ds, "--config", cfg, "--out", out,
            "--vit-weights", fixtures / "vit_timm.safetensors", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines() if line.strip()]
    imported = [e["import"] for e in events if e["event"] == "vit_imported"]
    assert len(imported) == 1 and imported[0]["naming"] == "timm" and imported[0]["tensors"] == 30
    assert any("RGB-D" in a for a in imported[0]["adapted"])
    desc = json.loads((out / "model/policy.json").read_text())
    assert desc["provenance"]["vit_init"]["sha256"] == imported[0]["sha256"]
    r = run(pipeline_bin, "policy", "train", "--dataset", ds, "--config", cfg, "--out", out, "--resume",
            "--epochs", "2", "--vit-weights", fixtures / "vit_transformers.safetensors")
    assert r.returncode == 1 and "was not started from the ViT checkpoint" in r.stderr, r.stderr
    r = run(pipeline_bin, "policy", "train", "--dataset", ds, "--config", cfg, "--out", tmp_path / "o2",
            "--vit-weights", tmp_path / "missing.safetensors")
    assert r.returncode == 1 and "missing.safetensors" in r.stderr, r.stderr


def test_policy_errors_name_the_file(built, pipeline_bin, tmp_path):
    ds = built / DATASET
    r = run(pipeline_bin, "policy", "eval", "--model", tmp_path / "nothing", "--dataset", ds)
    assert r.returncode == 1 and "policy.json" in r.stderr, r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[network]\nimage_size = 30\n")
    r = run(pipeline_bin, "policy", "train", "--dataset", ds, "--config", bad, "--out", tmp_path / "o")
    assert r.returncode == 1 and "network.image_size" in r.stderr and "bad.toml" in r.stderr, r.stderr
    r = run(pipeline_bin, "policy", "train", "--dataset", tmp_path, "--out", tmp_path / "o")
    assert r.returncode == 1 and "dataset.json" in r.stderr, r.stderr


SHIPPED = "sample-data/models/policy-small"


def test_shipped_policy_on_the_samples_unseen_patient(built, pipeline_bin, repo, tmp_path):
    """The shipped small policy (trained on manifests/policy-phantoms.toml, none of whose patients is
    the sample's) on the sample dataset's test patient: offline, its position MAE per tool is under
    the study's 0.5 cm and under the mean trajectory's; in closed loop, two environments run until
    the environment ends them, beside the recorded demonstrations (which succeed there)."""
    model = repo / SHIPPED
    size = sum(f.stat().st_size for f in model.iterdir())
    assert size <= 10 * 1024 * 1024, size
    desc = json.loads((model / "policy.json").read_text())
    assert desc["provenance"]["dataset"] == "policy-phantoms 0.1.0"
    ds = built / DATASET
    r = run(pipeline_bin, "policy", "eval", "--model", model, "--dataset", ds, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {row["name"]: row["metrics"] for row in json.loads(r.stdout)["rows"]}
    policy, mean = rows["policy (w = 10)"], rows["mean trajectory"]
    for tool in ("cauter", "grasper"):
        mae = policy[f"{tool}_position_mae_cm"]
        assert mae < 0.5 and mae < mean[f"{tool}_position_mae_cm"], (tool, rows)
    params = tmp_path / "sim.toml"
    params.write_text("fov_y_deg = 40.0\n")
    r = run(pipeline_bin, "policy", "rollout", "--model", model, "--dataset", ds, "--environments", "2",
            "--params", params, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(r.stdout)
    by = {}
    for ro in rep["rollouts"]:
        assert ro["metrics"]["done"] and ro["success"] == (ro["failure"] is None)
        by.setdefault(ro["controller"], []).append(ro)
    assert len(by["policy (w = 10)"]) == 2
    assert all(ro["success"] for ro in by["recorded demonstration"]), by["recorded demonstration"]
