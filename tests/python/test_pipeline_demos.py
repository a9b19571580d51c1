"""The demos stage inside `pipeline run`: bags written by rosbags / mcap become episodes of the patient,
a broken bag is a warning naming it while the others go on, and `pipeline inspect` reads bags."""

import csv
import json
import shutil
import subprocess

from mcap.writer import CompressionType

from conftest import REPO
from test_demos_rosbags import N, write_mcap, write_rosbag2


def run(pipeline_bin, *args):
    return subprocess.run([pipeline_bin, *map(str, args)], capture_output=True, text=True)


def test_bags_become_episodes_and_a_broken_one_is_named(tmp_path, pipeline_bin):
    bags = tmp_path / "bags"
    bags.mkdir()
    write_mcap(bags / "a.mcap", CompressionType.ZSTD)
    write_rosbag2(bags / "b_rosbag2", compress=False)
    good = (bags / "a.mcap").read_bytes()
    (bags / "c_truncated.mcap").write_bytes(good[: len(good) // 2])
    manifest = (REPO / "manifests/sample.toml").read_text().replace("../sample-data", str(REPO / "sample-data"))
    manifest = manifest.replace('out = "../build/sample"', 'out = "out"')
    manifest = manifest.replace('demos = ["../sample-data/demos/case_00000/*"]\n', "")
    manifest = "\n".join(line for line in manifest.splitlines() if "sample-data/demos/case_00000" not in line) + "\n"
    manifest = manifest.replace(
        'id = "case_00000"\n', f'id = "case_00000"\ndemos = ["{bags}/*.mcap", "{bags}/b_rosbag2"]\n', 1
    )
    m = tmp_path / "m.toml"
    m.write_text(manifest)
    r = run(pipeline_bin, "run", "--manifest", m, "--patient", "case_00000", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]
    warnings = [e["message"] for e in events if e["event"] == "warning" and e["stage"] == "demos"]
    assert any("c_truncated.mcap" in w for w in warnings), warnings
    stage = tmp_path / "out/work/case_00000/demos"
    record = json.loads((stage / "record.json").read_text())["metrics"]
    ids = sorted(e["id"] for e in record["episodes"] if e["scene_id"] == "case_00000_base")
    assert ids == ["case_00000_a", "case_00000_b_rosbag2"]
    # And the expert's demonstration of each variant scene.
    assert sorted(e["scene_id"] for e in record["episodes"] if e["id"] not in ids) == [
        "case_00000_shape-01", "case_00000_size-01", "case_00000_variant-01"]
    for ep in ids:
        rows = list(csv.DictReader(open(stage / "episodes" / ep / "states.csv")))
        assert len(rows) == N
    assert [f["source"].endswith("c_truncated.mcap") for f in record["failed"]] == [True]
    # Fixing the bag reruns the demos stage only.
    (bags / "c_truncated.mcap").write_bytes(good)
    r = run(pipeline_bin, "run", "--manifest", m, "--patient", "case_00000", "--json")
    done = [e["stage"] for e in map(json.loads, r.stdout.splitlines()) if e["event"] == "done" and "patient" in e]
    assert done == ["demos"], r.stdout


def test_inspect_lists_topics_with_counts_and_times(tmp_path, pipeline_bin):
    bag = write_mcap(tmp_path / "a.mcap", CompressionType.LZ4)
    r = run(pipeline_bin, "inspect", bag, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["kind"] == "bag" and summary["profile"] == "ros2"
    topics = {t["topic"]: t for t in summary["topics"]}
    color = topics["/camera/color/image_raw"]
    assert color["type"] == "sensor_msgs/msg/Image" and color["message_count"] == N
    assert color["first_log_time_ns"] < color["last_log_time_ns"]
    r = run(pipeline_bin, "inspect", tmp_path / "missing.mcap")
    assert r.returncode == 1 and "missing.mcap" in r.stderr
    # rosbag2's sqlite3 storage: the directory and its .db3 file give the same topics.
    from rosbags.rosbag2 import StoragePlugin

    humble = write_rosbag2(tmp_path / "humble", False, storage=StoragePlugin.SQLITE3)
    for path in [humble, next(humble.glob("*.db3"))]:
        r = run(pipeline_bin, "inspect", path, "--json")
        assert r.returncode == 0, r.stderr
        summary = json.loads(r.stdout)
        assert summary["kind"] == "bag" and summary["profile"] == "ros2", path
        got = {t["topic"]: t for t in summary["topics"]}
        assert got.keys() == topics.keys(), path
        for name, t in got.items():
            assert t["message_count"] == topics[name]["message_count"], name
            assert t["type"] == topics[name]["type"], name


def test_work_files_do_not_depend_on_where_the_data_sit(pipeline_bin, tmp_path):
    """The same manifest and data in two folders give the same demos work files: recordings are named
    by their path relative to the manifest in the stage's metrics and every episode's report.json."""
    import shutil
    import subprocess

    from conftest import REPO

    trees = []
    for where in ["a", "deeper/b"]:
        root = tmp_path / where
        (root / "manifests").mkdir(parents=True)
        shutil.copy(REPO / "manifests/sample.toml", root / "manifests/sample.toml")
        shutil.copytree(REPO / "sample-data/demos/case_00001", root / "sample-data/demos/case_00001")
        shutil.copytree(REPO / "sample-data/kits23/case_00001", root / "sample-data/kits23/case_00001")
        (root / "sample-data/models").mkdir()
        (root / "sample-data/models/phantom-v2").symlink_to(REPO / "sample-data/models/phantom-v2")
        r = subprocess.run([pipeline_bin, "run", "--manifest", root / "manifests/sample.toml", "--patient", "case_00001"],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        demos = root / "build/sample/work/case_00001/demos"
        files = {str(p.relative_to(demos)): p.read_bytes() for p in sorted(demos.rglob("report.json"))}
        metrics = json.loads((demos / "record.json").read_text())["metrics"]
        assert files and str(root) not in json.dumps(metrics)
        trees.append((files, metrics))
    assert trees[0] == trees[1]
    assert trees[0][1]["episodes"][0]["source"].startswith("../sample-data/demos/case_00001/")
