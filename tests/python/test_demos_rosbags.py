"""Interop: bags written by the Python `rosbags` (and `mcap`) packages ingest with exact frame
counts and values through surgforge-demos' `ingest` example; broken bags give clear errors;
recorded scene transforms (`/tf`, `/tf_static`) are applied; recording folders with TIFF depth
written by SimpleITK ingest.

Run: .venv/bin/pytest tests/python/test_demos_rosbags.py   (the `ingest` example, dev profile; CARGO overrides the cargo binary)
"""

from __future__ import annotations

import csv
import json
import math
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

rosbags = pytest.importorskip("rosbags")
from mcap.writer import CompressionType, Writer as McapWriter  # noqa: E402
from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Ros2Writer  # noqa: E402
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from conftest import cargo_built  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

T0 = 1_700_000_000 * 10**9
N = 10
W, H = 4, 3
DT = 33_333_333
TOOL_TIMES = [T0 - 10_000_000] + [T0 + i * DT for i in range(N)] + [T0 + (N - 1) * DT + 10_000_000]


def frame_t(i: int) -> int:
    return T0 + i * DT


def cauter(t: int):
    s = (t - T0) / 1e9
    a = 0.6 * s
    return (0.01 + 0.03 * s, -0.02 * s, 0.1), (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def grasper(t: int):
    s = (t - T0) / 1e9
    a = 0.3 * s
    return (0.05, 0.01 * s, 0.2 - 0.01 * s), (math.sin(a / 2), 0.0, 0.0, math.cos(a / 2))


def jaw(t: int) -> float:
    return 0.25 + 0.5 * (t - T0) / 1e9


def cutting(t: int) -> bool:
    return t >= frame_t(4)


def color(i: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([(x * 40 + i) % 256, (y * 60) % 256, np.full_like(x, 10 * i)], axis=-1).astype(np.uint8)


def depth(i: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    return (1000 + 10 * i + x + 4 * y).astype(np.uint16)


def messages(ts, ros1: bool, extra=()):
    """(topic, msgtype, log time, message) in time order; `extra` adds more of them."""
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]

    def hdr(t, frame=""):
        stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    Pose, Point, Quat = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def pose_stamped(t, pq):
        (p, q) = pq
        return T["geometry_msgs/msg/PoseStamped"](
            header=hdr(t, "world"),
            pose=Pose(position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])),
        )

    out = []
    ci = dict(
        header=hdr(T0, "camera"), height=H, width=W, distortion_model="plumb_bob",
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        binning_x=0, binning_y=0,
    )
    mats = dict(
        d=np.zeros(5), k=np.array([100.0, 0, 2, 0, 100, 1.5, 0, 0, 1]), r=np.eye(3).ravel(),
        p=np.array([100.0, 0, 2, 0, 0, 100, 1.5, 0, 0, 0, 1, 0]),
    )
    if ros1:
        mats = {k.upper(): v for k, v in mats.items()}
    out.append(("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", T0, T["sensor_msgs/msg/CameraInfo"](**ci, **mats)))
    for t in TOOL_TIMES:
        out.append(("/tools/cauter/pose", "geometry_msgs/msg/PoseStamped", t, pose_stamped(t, cauter(t))))
        out.append(("/tools/grasper/pose", "geometry_msgs/msg/PoseStamped", t, pose_stamped(t, grasper(t))))
        js = T["sensor_msgs/msg/JointState"](
            header=hdr(t), name=["jaw"], position=np.array([jaw(t)]), velocity=np.array([], dtype=np.float64),
            effort=np.array([], dtype=np.float64),
        )
        out.append(("/tools/grasper/jaw", "sensor_msgs/msg/JointState", t, js))
        out.append(("/tools/cauter/cutting", "std_msgs/msg/Bool", t, T["std_msgs/msg/Bool"](data=cutting(t))))
    Image = T["sensor_msgs/msg/Image"]
    for i in range(N):
        t = frame_t(i)
        out.append(("/camera/color/image_raw", "sensor_msgs/msg/Image", t, Image(
            header=hdr(t, "camera"), height=H, width=W, encoding="rgb8", is_bigendian=0, step=W * 3,
            data=color(i).ravel())))
        out.append(("/camera/depth/image_raw", "sensor_msgs/msg/Image", t, Image(
            header=hdr(t, "camera"), height=H, width=W, encoding="16UC1", is_bigendian=0, step=W * 2,
            data=depth(i).astype("<u2").view(np.uint8).ravel())))
    out.extend(extra)
    out.sort(key=lambda m: m[2])
    return out


def write_rosbag2(path: Path, compress: bool, skip: tuple[str, ...] = (), extra=lambda ts, ros1: (),
                  storage=StoragePlugin.MCAP, mode=CompressionMode.STORAGE) -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    w = Ros2Writer(path, version=9, storage_plugin=storage)
    if compress:
        w.set_compression(mode, CompressionFormat.ZSTD)
    conns = {}
    with w:
        for topic, ty, t, msg in messages(ts, ros1=False, extra=extra(ts, False)):
            if topic in skip:
                continue
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=ts)
            w.write(conns[topic], t, ts.serialize_cdr(msg, ty))
    return path


def write_mcap(path: Path, compression: CompressionType, encoding: str = "cdr") -> Path:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(path, "wb") as f:
        w = McapWriter(f, compression=compression)
        w.start(profile="ros2", library="test")
        chans = {}
        for topic, ty, t, msg in messages(ts, ros1=False):
            if topic not in chans:
                text, _ = ts.generate_msgdef(ty, ros_version=2)
                sid = w.register_schema(name=ty, encoding="ros2msg", data=text.encode())
                chans[topic] = w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
            w.add_message(chans[topic], log_time=t, data=bytes(ts.serialize_cdr(msg, ty)), publish_time=t)
        w.finish()
    return path


def write_ros1(path: Path, fmt, extra=lambda ts, ros1: ()) -> Path:
    ts = get_typestore(Stores.ROS1_NOETIC)
    w = Ros1Writer(path)
    if fmt is not None:
        w.set_compression(fmt)
    conns = {}
    with w:
        for topic, ty, t, msg in messages(ts, ros1=True, extra=extra(ts, True)):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(msg, ty))
    return path


def ingest(bag: Path, out: Path, params: dict | None = None) -> subprocess.CompletedProcess:
    cmd = [str(cargo_built("surgforge-demos", "ingest", example=True)), str(bag), str(out)]
    if params is not None:
        pfile = out.parent / "params.json"
        pfile.write_text(json.dumps(params))
        cmd += ["--params", str(pfile)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800)


def read_png(path: Path) -> np.ndarray:
    """A minimal PNG reader (8-bit RGB, 16-bit grey; non-interlaced) so the test needs no Pillow."""
    b = path.read_bytes()
    assert b[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat = 8, b""
    while pos < len(b):
        (n,), kind = struct.unpack(">I", b[pos:pos + 4]), b[pos + 4:pos + 8]
        body = b[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth_bits, ctype = struct.unpack(">IIBB", body[:10])
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    channels = {2: 3, 0: 1}[ctype]
    bpp = channels * depth_bits // 8
    raw = zlib.decompress(idat)
    stride = w * bpp
    out = bytearray()
    prev = bytearray(stride)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            up = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + up) & 255
            elif f == 3:
                line[x] = (line[x] + (a + up) // 2) & 255
            elif f == 4:
                p = a + up - c
                pa, pb, pc = abs(p - a), abs(p - up), abs(p - c)
                pr = a if pa <= pb and pa <= pc else (up if pb <= pc else c)
                line[x] = (line[x] + pr) & 255
        out += line
        prev = line
    dtype = np.uint8 if depth_bits == 8 else ">u2"
    arr = np.frombuffer(bytes(out), dtype=dtype).astype(np.uint16 if depth_bits == 16 else np.uint8)
    return arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)


def check_episode(out: Path, stdout: str, scene=lambda t, p, q: (p, q)):
    """`scene(t, p_mm, q)` is the expected transform of a tool pose into the scene frame."""
    summary = json.loads(stdout)
    assert len(summary["episodes"]) == 1
    ep = summary["episodes"][0]
    assert ep["frames"] == N
    assert ep["timestamps_ns"] == [frame_t(i) for i in range(N)]
    d = Path(ep["dir"])
    rows = list(csv.DictReader(open(d / "states.csv")))
    assert len(rows) == N
    for i, row in enumerate(rows):
        t = frame_t(i)
        assert int(row["timestamp_ns"]) == t
        (cp, cq), (gp, gq) = cauter(t), grasper(t)
        (cp, cq), (gp, gq) = scene(t, np.array(cp) * 1000, cq), scene(t, np.array(gp) * 1000, gq)
        for k, ax in enumerate("xyz"):
            assert float(row[f"cauter_{ax}"]) == pytest.approx(cp[k], abs=1e-3)
            assert float(row[f"grasper_{ax}"]) == pytest.approx(gp[k], abs=1e-3)
        for k, ax in enumerate(["qx", "qy", "qz", "qw"]):
            assert float(row[f"cauter_{ax}"]) == pytest.approx(cq[k], abs=1e-6)
            assert float(row[f"grasper_{ax}"]) == pytest.approx(gq[k], abs=1e-6)
        assert float(row["cauter_cutting"]) == (1.0 if cutting(t) else 0.0)
        assert np.float32(row["grasper_jaw_rad"]) == np.float32(jaw(t))
        nxt = rows[min(i + 1, N - 1)]
        for name in ["cauter_x", "grasper_qw", "grasper_jaw_rad"]:
            assert row[f"action_{name}"] == nxt[name]
        assert np.array_equal(read_png(d / "color" / f"{i:06}.png"), color(i))
        assert np.array_equal(read_png(d / "depth" / f"{i:06}.png"), depth(i))
    ci = json.loads((d / "camera_info.json").read_text())
    assert (ci["width"], ci["height"], ci["k"][0]) == (W, H, 100.0)
    report = json.loads((d / "report.json").read_text())
    assert report["frames_kept"] == N and report["findings"] == []


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_mcap_chunk_compressions(tmp_path, compression):
    bag = write_mcap(tmp_path / "demo.mcap", compression)
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 0, r.stderr
    check_episode(tmp_path / "out", r.stdout)


@pytest.mark.parametrize("compress", [True, False])
def test_rosbag2_directory(tmp_path, compress):
    bag = write_rosbag2(tmp_path / "demo_bag", compress)
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 0, r.stderr
    check_episode(tmp_path / "out", r.stdout)


def test_rosbag2_sqlite3_storage(tmp_path):
    """rosbag2's sqlite3 storage (the default up to Humble): the directory, and its .db3 file alone."""
    bag = write_rosbag2(tmp_path / "humble_bag", False, storage=StoragePlugin.SQLITE3)
    meta = (bag / "metadata.yaml").read_text()
    assert "sqlite3" in meta
    (db3,) = sorted(bag.glob("*.db3"))
    assert db3.read_bytes()[:16] == b"SQLite format 3\0"
    dirs = []
    for source, out in [(bag, "out"), (db3, "out_file"), (write_rosbag2(tmp_path / "iron_bag", False), "out_mcap")]:
        r = ingest(source, tmp_path / out)
        assert r.returncode == 0, r.stderr
        check_episode(tmp_path / out, r.stdout)
        dirs.append(Path(json.loads(r.stdout)["episodes"][0]["dir"]))
    # The same episode as the MCAP storage gives, file for file (report.json names its source, and
    # episode.json's id is the source's name).
    files = sorted(p.relative_to(dirs[2]) for p in dirs[2].rglob("*") if p.is_file() and p.name != "report.json")
    assert len(files) > 2 * N
    for d in dirs[:2]:
        for f in files:
            if f.name == "episode.json":
                a, b = json.loads((d / f).read_text()), json.loads((dirs[2] / f).read_text())
                assert a.pop("id") in ("humble_bag", db3.stem) and b.pop("id") == "iron_bag"
                assert a == b
            else:
                assert (d / f).read_bytes() == (dirs[2] / f).read_bytes(), f


def test_rosbag2_sqlite3_broken_and_compressed_are_clear_errors(tmp_path):
    bag = write_rosbag2(tmp_path / "msg_zstd", True, storage=StoragePlugin.SQLITE3, mode=CompressionMode.MESSAGE)
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 1 and "msg_zstd" in r.stderr and "compression" in r.stderr.lower(), r.stderr
    assert "not supported" in r.stderr and "panicked" not in r.stderr, r.stderr
    good = write_rosbag2(tmp_path / "good", False, storage=StoragePlugin.SQLITE3)
    (db3,) = sorted(good.glob("*.db3"))
    data = db3.read_bytes()
    cut = tmp_path / "cut.db3"
    cut.write_bytes(data[: len(data) // 3])
    r = ingest(cut, tmp_path / "out_cut")
    assert r.returncode == 1 and "cut.db3" in r.stderr and "panicked" not in r.stderr, r.stderr


@pytest.mark.parametrize("fmt", [None, Ros1Writer.CompressionFormat.LZ4, Ros1Writer.CompressionFormat.BZ2])
def test_ros1_bag(tmp_path, fmt):
    bag = write_ros1(tmp_path / "demo.bag", fmt)
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 0, r.stderr
    check_episode(tmp_path / "out", r.stdout)


def test_truncated_bag_is_a_clear_error(tmp_path):
    full = write_mcap(tmp_path / "full.mcap", CompressionType.ZSTD).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) * 2 // 3])
    r = ingest(cut, tmp_path / "out")
    assert r.returncode == 1
    assert "cut.mcap" in r.stderr and "panicked" not in r.stderr
    ros1 = write_ros1(tmp_path / "full.bag", Ros1Writer.CompressionFormat.LZ4).read_bytes()
    cut1 = tmp_path / "cut.bag"
    cut1.write_bytes(ros1[: len(ros1) // 2])
    r = ingest(cut1, tmp_path / "out")
    assert r.returncode == 1 and "cut.bag" in r.stderr and "panicked" not in r.stderr


def test_wrong_encoding_names_file_topic_and_encoding(tmp_path):
    bag = write_mcap(tmp_path / "json.mcap", CompressionType.NONE, encoding="json")
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 1
    # The first mapped message in the bag is a tool pose (tools start 10 ms before the camera).
    assert "json.mcap: topic /tools/cauter/pose: message encoding is \"json\", expected \"cdr\"" in r.stderr, r.stderr


def test_missing_topic_names_it(tmp_path):
    bag = write_rosbag2(tmp_path / "no_grasper", True, skip=("/tools/grasper/pose",))
    r = ingest(bag, tmp_path / "out")
    assert r.returncode == 1
    assert "missing topic /tools/grasper/pose" in r.stderr, r.stderr


# --- Recorded scene transforms: scene <- base on /tf_static or /tf (tf2_msgs/TFMessage) ---------


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def qrot(q, v):
    x, y, z, w = q
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return r @ np.asarray(v, dtype=float)


def base_in_scene(t: int):
    """The moving base: 20 mm/s along y and 0.4 rad/s about z from (0.1, 0, 0.02) m."""
    s = (t - T0) / 1e9
    a = 0.2 + 0.4 * s
    return (0.1, 0.02 * s, 0.02), (0.0, 0.0, math.sin(a / 2), math.cos(a / 2))


def tf_messages(times, static: bool):
    def make(ts, ros1):
        if "tf2_msgs/msg/TFMessage" not in ts.types:
            # The ROS 1 store has no tf2_msgs: register it from its definition.
            from rosbags.typesys import get_types_from_msg
            ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        T = ts.types
        Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        out = []
        for t in times:
            stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
            (p, q) = base_in_scene(t)

            def stamped(parent, child, p, q):
                hdr = Header(seq=0, stamp=stamp, frame_id=parent) if ros1 else Header(stamp=stamp, frame_id=parent)
                return T["geometry_msgs/msg/TransformStamped"](
                    header=hdr, child_frame_id=child,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=V3(x=p[0], y=p[1], z=p[2]), rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3])))

            # Our pair, beside one that is not.
            tfs = [stamped("world", "camera", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)), stamped("scene", "base", p, q)]
            topic = "/tf_static" if static else "/tf"
            ty = "tf2_msgs/msg/TFMessage"
            out.append((topic, ty, t, T[ty](transforms=tfs)))
        return out

    return make


SCENE_TF = {"mapping": {"scene_tf": {"parent_frame_id": "scene", "child_frame_id": "base"}}}


def test_static_scene_transform_from_tf_static(tmp_path):
    bag = write_rosbag2(tmp_path / "static_bag", True, extra=tf_messages([T0 + 3 * DT], static=True))
    r = ingest(bag, tmp_path / "out", SCENE_TF)
    assert r.returncode == 0, r.stderr
    tr, rot = base_in_scene(T0 + 3 * DT)
    check_episode(tmp_path / "out", r.stdout,
                  scene=lambda t, p, q: (qrot(rot, p) + np.array(tr) * 1000, qmul(rot, q)))


@pytest.mark.parametrize("ros1", [False, True])
def test_moving_scene_transform_on_tf_is_interpolated(tmp_path, ros1):
    # Every other tool time (and the ends): the frames in between are interpolated; translation
    # linear and rotation at a constant rate about z, so the interpolation is exact.
    times = [TOOL_TIMES[0]] + TOOL_TIMES[2:-1:2] + [TOOL_TIMES[-1]]
    extra = tf_messages(times, static=False)
    bag = write_ros1(tmp_path / "moving.bag", None, extra=extra) if ros1 else \
        write_rosbag2(tmp_path / "moving_bag", False, extra=extra)
    r = ingest(bag, tmp_path / "out", SCENE_TF)
    assert r.returncode == 0, r.stderr

    def scene(t, p, q):
        tr, rot = base_in_scene(t)
        return qrot(rot, p) + np.array(tr) * 1000, qmul(rot, q)

    check_episode(tmp_path / "out", r.stdout, scene=scene)


def test_missing_scene_transform_names_the_pair(tmp_path):
    bag = write_rosbag2(tmp_path / "no_tf", True)
    r = ingest(bag, tmp_path / "out", {"mapping": {"scene_tf": {"parent_frame_id": "scene", "child_frame_id": "psm1"}}})
    assert r.returncode == 1
    assert "no transform scene ← psm1 on /tf, /tf_static" in r.stderr, r.stderr


# --- Recording folders with TIFF depth written by SimpleITK ---------------------------------------


@pytest.mark.parametrize("kind", ["uint16", "float32"])
def test_folder_with_tiff_depth(tmp_path, kind):
    sitk = pytest.importorskip("SimpleITK")
    rec = tmp_path / "rec"
    (rec / "color").mkdir(parents=True)
    (rec / "depth").mkdir()
    names = ["timestamp_ns", "cauter_x", "cauter_y", "cauter_z", "cauter_qx", "cauter_qy", "cauter_qz", "cauter_qw",
             "grasper_x", "grasper_y", "grasper_z", "grasper_qx", "grasper_qy", "grasper_qz", "grasper_qw",
             "cauter_cutting", "grasper_jaw_rad"]
    with open(rec / "tools.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for t in TOOL_TIMES:
            (cp, cq), (gp, gq) = cauter(t), grasper(t)
            w.writerow([t, *cp, *cq, *gp, *gq, int(cutting(t)), repr(jaw(t))])
    for i in range(N):
        t = frame_t(i)
        sitk.WriteImage(sitk.GetImageFromArray(color(i), isVector=True), str(rec / "color" / f"{t}.png"))
        d = depth(i)
        # Float depth is metres (REP 118): millimetres back after the conversion.
        arr = d if kind == "uint16" else (d.astype(np.float32) / 1000)
        sitk.WriteImage(sitk.GetImageFromArray(arr), str(rec / "depth" / f"{t}.tif"))
    r = ingest(rec, tmp_path / "out")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    ep = summary["episodes"][0]
    assert ep["timestamps_ns"] == [frame_t(i) for i in range(N)]
    d = Path(ep["dir"])
    rows = list(csv.DictReader(open(d / "states.csv")))
    for i, row in enumerate(rows):
        (cp, _), _ = cauter(frame_t(i)), None
        assert float(row["cauter_x"]) == pytest.approx(cp[0] * 1000, abs=1e-3)
        assert np.array_equal(read_png(d / "color" / f"{i:06}.png"), color(i))
        assert np.array_equal(read_png(d / "depth" / f"{i:06}.png"), depth(i))
