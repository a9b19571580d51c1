"""The shard stage's outputs open in the tools users have: pyarrow and pandas read the parquet shards
with the documented schema, the official `mcap` reader (with mcap-protobuf-support and
foxglove-schemas-protobuf) reads and decodes every MCAP and its summary, jsonschema accepts
dataset.json, and `mlcroissant validate` accepts croissant.json. Also: two runs give identical bytes,
a changed patient rewrites only its own shard (and diff says so), verify finds one flipped byte in
any file of a release.

Uses the `make_dataset` example of surgforge-shard (3 patients × 2 episodes × 6 frames of 32×32).
"""
import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from conftest import REPO, cargo_built

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

STATE_NAMES = [
    "cauter_x", "cauter_y", "cauter_z", "cauter_qx", "cauter_qy", "cauter_qz", "cauter_qw",
    "grasper_x", "grasper_y", "grasper_z", "grasper_qx", "grasper_qy", "grasper_qz", "grasper_qw",
    "cauter_cutting", "grasper_jaw_rad",
]


@pytest.fixture(scope="module")
def tool():
    exe = cargo_built("surgforge-shard", "make_dataset", example=True)

    def run(*args, ok=True):
        r = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
        if ok:
            assert r.returncode == 0, r.stdout + r.stderr
        return r

    return run


@pytest.fixture(scope="module")
def dataset(tool, tmp_path_factory):
    root = tmp_path_factory.mktemp("shard")
    tool("write", "--out", root / "v1")
    tool("release", "--dataset", root / "v1", "--out", root / "releases")
    return root


def tree_hashes(d: Path):
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()}


def test_parquet_schema_rows_and_metadata(dataset):
    m = json.loads((dataset / "v1/dataset.json").read_text())
    shards = [f for f in m["files"] if f["kind"] == "parquet"]
    assert len(shards) == 3
    for f in shards:
        pf = pq.ParquetFile(dataset / "v1" / f["path"])
        assert pf.metadata.num_rows == f["rows"] == 12
        assert pf.metadata.num_row_groups == 3  # row_group_rows = 4
        s = pf.schema_arrow
        assert s.names[:13] == ["index", "episode_index", "frame_index", "timestamp", "timestamp_ns", "episode_id",
                                "patient_id", "scene_id", "split", "observation.image", "observation.depth",
                                "observation.state", "action"]
        assert s.names[13:] == [f"observation.state.{n}" for n in STATE_NAMES]
        assert s.field("observation.image").type == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        assert s.field("observation.state").type == pa.list_(pa.field("item", pa.float32()), 16)
        assert all(f.nullable for f in s), "nullable as `datasets` declares its features"
        assert s.field("timestamp").type == pa.float64()
        hf = json.loads(pf.schema_arrow.metadata[b"huggingface"])
        assert hf["info"]["features"]["observation.image"] == {"_type": "Image"}
        assert hf["info"]["features"]["observation.state"]["length"] == 16
        assert json.loads(pf.schema_arrow.metadata[b"surgforge"])["depth_unit"] == "mm"
        rg = pf.metadata.row_group(0)
        col = [rg.column(i) for i in range(rg.num_columns)]
        # zstd everywhere but the PNG bytes (compressed already; ShardParams.compress_images = false)
        for c in col:
            blob = c.path_in_schema in ("observation.image.bytes", "observation.depth.bytes")
            assert c.compression == ("UNCOMPRESSED" if blob else "ZSTD"), c.path_in_schema
        idx = next(c for c in col if c.path_in_schema == "index")
        assert idx.statistics is not None and idx.statistics.has_min_max
        t = pf.read()
        assert t.column("patient_id").unique().to_pylist() == [f["patient_id"]]
        assert t.column("split").unique().to_pylist() == [f["split"]]
        # state columns agree with the fixed-size list
        st = t.column("observation.state").to_pylist()
        assert [r[0] for r in st] == t.column("observation.state.cauter_x").to_pylist()
        png = t.column("observation.image").to_pylist()[0]["bytes"]
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        dpng = t.column("observation.depth").to_pylist()[0]["bytes"]
        assert dpng[24] == 16  # IHDR bit depth: 16-bit depth PNG
    # whole dataset through pyarrow.dataset: global ids unique and contiguous in a fresh build
    import pyarrow.dataset as ds
    table = ds.dataset(dataset / "v1/data", format="parquet").to_table()
    assert table.num_rows == m["totals"]["frames"] == 36
    assert sorted(table.column("index").to_pylist()) == list(range(36))
    assert sorted(set(table.column("episode_index").to_pylist())) == list(range(6))


def test_pandas_reads_a_shard_and_images_decode(dataset):
    pd = pytest.importorskip("pandas")
    m = json.loads((dataset / "v1/dataset.json").read_text())
    f = m["files"][[x["kind"] for x in m["files"]].index("parquet")]
    df = pd.read_parquet(dataset / "v1" / f["path"])
    assert len(df) == 12 and list(df["frame_index"][:6]) == list(range(6))
    assert df["timestamp"].iloc[1] == pytest.approx(0.033333333)
    ep = m["episodes"][0]
    assert ep["row_start"] == 0 and ep["length"] == 6


def test_mcap_reads_decodes_and_has_a_summary(dataset):
    pytest.importorskip("mcap_protobuf")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    m = json.loads((dataset / "v1/dataset.json").read_text())
    mcaps = [f for f in m["files"] if f["kind"] == "mcap"]
    assert len(mcaps) == 6
    for f in mcaps:
        with open(dataset / "v1" / f["path"], "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None
            assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
            topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
            assert topics == {
                "/camera/color": "foxglove.CompressedImage",
                "/camera/depth": "foxglove.CompressedImage",
                "/camera/calibration": "foxglove.CameraCalibration",
                "/tf": "foxglove.FrameTransform",
                "/scene": "foxglove.SceneUpdate",
                "/tool/state": "surgforge.ToolState",
            }
            counts = {}
            factory = DecoderFactory()
            for schema, channel, message in reader.iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.message_encoding == "json":
                    assert schema.encoding == "jsonschema"
                    decoded = json.loads(message.data)
                else:
                    assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
                    decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
                if channel.topic == "/camera/color":
                    assert decoded.format == "png" and decoded.data[:4] == b"\x89PNG"
                    assert decoded.timestamp.ToNanoseconds() == message.log_time
                if channel.topic == "/tf":
                    assert decoded.parent_frame_id == "scene"
                    assert decoded.child_frame_id in {"camera", "cauter", "grasper"}
                if channel.topic == "/scene":
                    assert sorted(e.id for e in decoded.entities) == ["kidney", "tumor"]
                    assert len(decoded.entities[0].triangles[0].indices) == 12
                if channel.topic == "/camera/calibration":
                    assert decoded.width == 32 and len(decoded.K) == 9 and len(decoded.P) == 12
                if channel.topic == "/tool/state":
                    assert set(decoded["state"]) == set(STATE_NAMES)
            assert counts == {"/camera/color": 6, "/camera/depth": 6, "/camera/calibration": 6, "/tf": 18,
                              "/scene": 1, "/tool/state": 6}
            assert summary.statistics.message_count == sum(counts.values())
            # seeking by time through the message indexes
            later = list(reader.iter_messages(topics=["/camera/color"], starting_at=f_start(m, f) + 60_000_000))
            assert len(later) == 4


def f_start(m, f):
    return next(e["first_timestamp_ns"] for e in m["episodes"] if e["mcap"] == f["path"])


def test_dataset_json_follows_its_schema(dataset):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((REPO / "schemas/dataset.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    for d in [dataset / "v1", dataset / "releases/synthetic-kidney-1.0.0"]:
        m = json.loads((d / "dataset.json").read_text())
        jsonschema.validate(m, schema)
    st = m["stats"]["observation.state"]
    assert len(st["mean"]) == 16 and st["count"] == 36
    assert all(lo <= q1 <= q99 <= hi for lo, q1, q99, hi in zip(st["min"], st["q01"], st["q99"], st["max"]))
    assert sorted(p for ps in m["splits"]["patients"].values() for p in ps) == ["case_00000", "case_00001", "case_00002"]
    assert len(m["splits"]["patients"]["test"]) == 1


def test_croissant_validates(dataset):
    exe = shutil.which("mlcroissant") or str(Path(os.sys.executable).parent / "mlcroissant")
    if not Path(exe).exists():
        pytest.skip("mlcroissant not installed")
    path = dataset / "releases/synthetic-kidney-1.0.0/croissant.json"
    r = subprocess.run([exe, "validate", "--jsonld", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    c = json.loads(path.read_text())
    assert c["conformsTo"] == "http://mlcommons.org/croissant/1.1"
    assert "rai:dataCollection" in c and "rai:dataLimitations" in c


def test_release_layout_and_sha256sums(dataset):
    rel = dataset / "releases/synthetic-kidney-1.0.0"
    listed = {}
    for line in (rel / "SHA256SUMS").read_text().splitlines():
        h, p = line.split("  ", 1)
        listed[p] = h
    assert {"dataset.json", "README.md", "croissant.json"} <= set(listed)
    assert tree_hashes(rel) == {**listed, "SHA256SUMS": hashlib.sha256((rel / "SHA256SUMS").read_bytes()).hexdigest()}
    card = (rel / "README.md").read_text()
    assert "## Splits" in card and "## Citations" in card and "cauter_x" in card


def test_two_runs_give_identical_bytes(tool, dataset, tmp_path):
    tool("write", "--out", tmp_path / "v1")
    tool("release", "--dataset", tmp_path / "v1", "--out", tmp_path / "releases")
    assert tree_hashes(tmp_path / "v1") == tree_hashes(dataset / "v1")
    assert tree_hashes(tmp_path / "releases") == tree_hashes(dataset / "releases")
    # releasing again is a no-op; a different dataset under the same version is refused
    r = json.loads(tool("release", "--dataset", tmp_path / "v1", "--out", tmp_path / "releases").stdout)
    assert r["unchanged"] is True
    tool("write", "--out", tmp_path / "other", "--change", "case_00000")
    r = tool("release", "--dataset", tmp_path / "other", "--out", tmp_path / "releases", ok=False)
    assert r.returncode == 1 and "different content" in r.stderr


def test_changing_one_patient_rewrites_only_its_shard(tool, dataset, tmp_path):
    v2 = tmp_path / "v2"
    s = json.loads(tool("write", "--out", v2, "--version", "1.1.0", "--change", "case_00001",
                        "--prev", dataset / "v1").stdout)
    a, b = tree_hashes(dataset / "v1"), tree_hashes(v2)
    changed = sorted(p for p in a if p in b and a[p] != b[p])
    shard = [p for p in changed if p.startswith("data/")]
    assert len(shard) == 1 and "case_00001" in shard[0]
    assert all("case_00001" in p for p in changed if p.startswith(("data/", "mcap/")))
    assert all(p in s["written"] for p in changed if p.startswith(("data/", "mcap/")))
    assert not any("case_00001" in p for p in s["reused"]) and len(s["reused"]) == 2 + 4
    d = json.loads(tool("diff", dataset / "v1", v2).stdout)
    assert d["episodes_changed"] == ["case_00001/demo_000", "case_00001/demo_001"]
    assert d["episodes_added"] == d["episodes_removed"] == []
    assert [f for f in d["files_changed"] if f.startswith("data/")] == shard
    assert tool("verify", v2).returncode == 0


@pytest.mark.parametrize("which", ["parquet", "mcap", "dataset.json", "meta", "README.md", "croissant.json", "SHA256SUMS"])
def test_verify_finds_one_flipped_byte(tool, dataset, tmp_path, which):
    rel = tmp_path / "rel"
    shutil.copytree(dataset / "releases/synthetic-kidney-1.0.0", rel)
    assert json.loads(tool("verify", rel).stdout) == []
    files = sorted(p for p in rel.rglob("*") if p.is_file())
    target = {
        "parquet": next(p for p in files if p.suffix == ".parquet"),
        "mcap": next(p for p in files if p.suffix == ".mcap"),
        "meta": rel / "meta/stats.json",
    }.get(which, rel / which)
    data = bytearray(target.read_bytes())
    for pos in [len(data) // 2, 0, len(data) - 2]:
        flipped = bytearray(data)
        flipped[pos] ^= 0x01
        target.write_bytes(bytes(flipped))
        r = tool("verify", rel, ok=False)
        assert r.returncode == 1, (which, pos)
        assert json.loads(r.stdout), (which, pos)
    target.write_bytes(bytes(data))
    assert tool("verify", rel).returncode == 0


def test_datasets_reads_images_and_lists(built):
    """Hugging Face `datasets` uses our `huggingface` metadata: every shard loads with `Image` features
    (PIL images) and 16-value float lists (the fields are declared as `datasets` declares them)."""
    import datasets
    from PIL import Image

    shards = sorted(str(p) for p in (built / "build/sample/dataset/0.1.0/data").glob("*/*.parquet"))
    for shard in shards:
        ds = datasets.load_dataset("parquet", data_files=[shard], split="train")
        assert isinstance(ds.features["observation.image"], datasets.Image), ds.features["observation.image"]
        assert isinstance(ds.features["observation.depth"], datasets.Image)
        state = ds.features["observation.state"]
        assert getattr(state, "length", None) == 16 and state.feature.dtype == "float32", state
        row = ds[0]
        assert isinstance(row["observation.image"], Image.Image) and row["observation.image"].mode == "RGB"
        assert isinstance(row["observation.depth"], Image.Image)
        assert len(row["observation.state"]) == 16 and all(isinstance(v, float) for v in row["observation.state"])
