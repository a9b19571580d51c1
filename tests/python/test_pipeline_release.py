"""CT to release on manifests/sample.toml: `pipeline run` builds the dataset, `pipeline release` packages
it, pyarrow and the official mcap reader open what it holds, `pipeline verify` passes and then finds a
single flipped byte, and a second run changes nothing."""

import json
import subprocess

import pyarrow.parquet as pq
from mcap.reader import make_reader


def run(pipeline_bin, *args):
    return subprocess.run([pipeline_bin, *map(str, args)], capture_output=True, text=True)


def test_run_release_verify(built, pipeline_bin):
    m = built / "manifests/sample.toml"
    dataset = built / "build/sample/dataset/0.1.0"
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert manifest["name"] == "sample" and manifest["version"] == "0.1.0"
    # Three shipped bags and one made by the expert stage for the patients' scenes, and one expert
    # demonstration of each of the 3 variants of each of the 4 patients.
    assert len(manifest["episodes"]) == 16
    scenes = {e["scene_id"].split("_", 2)[-1] for e in manifest["episodes"]}
    assert scenes == {"base", "variant-01", "size-01", "shape-01"}, scenes
    for e in manifest["episodes"]:
        suffix = e["scene_id"].removeprefix(e["patient_id"] + "_")
        where = dataset / "scenes" / e["patient_id"] / ("" if suffix == "base" else f"variants/{suffix}")
        assert json.loads((where / "scene.json").read_text())["scene_id"] == ("base" if suffix == "base" else suffix)
    rows = 0
    for f in sorted(dataset.glob("data/*/*.parquet")):
        t = pq.read_table(f)
        assert t.schema.field("observation.state").type.list_size == 16
        rows += t.num_rows
    assert rows == manifest["totals"]["frames"] == sum(e["length"] for e in manifest["episodes"])
    mcaps = sorted(dataset.glob("mcap/**/*.mcap"))
    assert len(mcaps) == 16
    with open(mcaps[0], "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count > 0

    r = run(pipeline_bin, "release", "--manifest", m)
    assert r.returncode == 0, r.stdout + r.stderr
    release = built / "build/sample/releases/sample-0.1.0"
    assert (release / "SHA256SUMS").exists() and (release / "croissant.json").exists()
    r = run(pipeline_bin, "verify", release)
    assert r.returncode == 0, r.stdout + r.stderr
    again = run(pipeline_bin, "run", "--manifest", m)
    assert "nothing to do" in again.stdout + again.stderr and "up to date" in again.stdout

    victim = sorted(release.glob("data/*/*.parquet"))[0]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    r = run(pipeline_bin, "verify", release)
    assert r.returncode == 1 and victim.name in r.stderr, r.stderr
