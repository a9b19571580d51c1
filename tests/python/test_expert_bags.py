"""Interop: the scripted expert's ROS 2 bags (surgforge-expert's `synth_demo` example) read with the
Python `rosbags` package and the official `mcap` + `mcap-ros2-support` readers, with exact message
counts, timestamps, and decoded image and pose values.

Run: .venv/bin/pytest tests/python/test_expert_bags.py   (CARGO and CARGO_TARGET_DIR are honoured)
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import cargo_built

rosbags = pytest.importorskip("rosbags")
mcap_ros2 = pytest.importorskip("mcap_ros2")
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import Reader as Rosbag2Reader  # noqa: E402

TOPICS = {
    "/camera/color/image_raw": "sensor_msgs/msg/Image",
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tools/cauter/pose": "geometry_msgs/msg/PoseStamped",
    "/tools/grasper/pose": "geometry_msgs/msg/PoseStamped",
    "/tools/grasper/jaw": "sensor_msgs/msg/JointState",
    "/tools/cauter/cutting": "std_msgs/msg/Bool",
}
CAMERA = ["/camera/color/image_raw", "/camera/depth/image_raw", "/camera/color/camera_info"]
TOOLS = ["/tools/cauter/pose", "/tools/grasper/pose", "/tools/grasper/jaw", "/tools/cauter/cutting"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    exe = cargo_built("surgforge-expert", "synth_demo", example=True)
    out = tmp_path_factory.mktemp("expert")
    r = subprocess.run([exe, out, "--episodes", "2", "--seed", "7"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    expected = json.loads((out / "expected.json").read_text())
    return out / "bags", expected


def expected_counts(ep):
    s = ep["summary"]
    return {t: (s["frames"] if t in CAMERA else s["tool_samples"]) for t in TOPICS}


def check_image(msg, frame, kind, w, h):
    assert (msg.width, msg.height) == (w, h)
    assert msg.is_bigendian == 0
    if kind == "rgb8":
        assert msg.encoding == "rgb8" and msg.step == 3 * w
        a = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(h, w, 3)
        assert int(a.astype(np.uint64).sum()) == frame["rgb_sum"]
        assert a[h // 2, w // 2].tolist() == frame["center_rgb"]
    else:
        assert msg.encoding == "16UC1" and msg.step == 2 * w
        d = np.frombuffer(bytes(msg.data), dtype="<u2").reshape(h, w)
        assert int(d.astype(np.uint64).sum()) == frame["depth_sum"]
        assert int((d > 0).sum()) == frame["depth_nonzero"]
        assert int(d[h // 2, w // 2]) == frame["center_depth"]


def check_pose(msg, want):
    p, q = msg.pose.position, msg.pose.orientation
    assert [p.x, p.y, p.z, q.x, q.y, q.z, q.w] == want  # float64 written, float64 read
    assert msg.header.frame_id == "scene"
    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-12


def test_rosbags_reads_counts_times_and_values(demo):
    bags, expected = demo
    params = expected["params"]
    w, h = params["width"], params["height"]
    for ep in expected["episodes"]:
        bag = bags / ep["summary"]["id"]
        counts = expected_counts(ep)
        frames, tools = ep["frames"], ep["tools"]
        with Rosbag2Reader(bag) as reader:
            assert reader.message_count == sum(counts.values())
            assert {c.topic: c.msgcount for c in reader.connections} == counts
            assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
            assert reader.start_time == min(frames[0]["t_ns"], tools[0]["t_ns"])
        with AnyReader([bag]) as reader:
            seen = {t: 0 for t in TOPICS}
            last = 0
            for conn, t, raw in reader.messages():
                assert t >= last
                last = t
                i = seen[conn.topic]
                seen[conn.topic] += 1
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic in CAMERA:
                    f = frames[i]
                    assert t == f["t_ns"] and msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t
                    if conn.topic == "/camera/color/image_raw":
                        check_image(msg, f, "rgb8", w, h)
                    elif conn.topic == "/camera/depth/image_raw":
                        check_image(msg, f, "16UC1", w, h)
                    else:
                        fx, fy, cx, cy = ep["camera_k"]
                        assert list(msg.k) == [fx, 0, cx, 0, fy, cy, 0, 0, 1]
                        assert (msg.width, msg.height, msg.distortion_model) == (w, h, "plumb_bob")
                else:
                    s = tools[i]
                    assert t == s["t_ns"]
                    if conn.topic == "/tools/cauter/pose":
                        check_pose(msg, s["cauter"])
                    elif conn.topic == "/tools/grasper/pose":
                        check_pose(msg, s["grasper"])
                    elif conn.topic == "/tools/grasper/jaw":
                        assert list(msg.name) == ["grasper_jaw"] and list(msg.position) == [s["jaw"]]
                    else:
                        assert bool(msg.data) == s["cutting"]
            assert seen == counts
        # The protocol as the bag records it: cutting once, in one stretch; the jaw closes
        # after the cut has begun, and ends closed.
        cut = [s["cutting"] for s in tools]
        first, last = cut.index(True), len(cut) - 1 - cut[::-1].index(True)
        assert all(cut[first : last + 1]) and not cut[0] and not cut[-1]
        jaws = [s["jaw"] for s in tools]
        closing = next(i for i, j in enumerate(jaws) if j < jaws[0])
        assert closing > first and jaws[-1] < jaws[0]


def test_official_mcap_reader_decodes_ros2(demo):
    bags, expected = demo
    params = expected["params"]
    w, h = params["width"], params["height"]
    for ep in expected["episodes"]:
        path = bags / ep["summary"]["id"] / f"{ep['summary']['id']}_0.mcap"
        counts = expected_counts(ep)
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            header = reader.get_header()
            assert header.profile == "ros2"
            summary = reader.get_summary()
            assert summary is not None
            chans = summary.channels
            assert {c.topic: summary.schemas[c.schema_id].name for c in chans.values()} == TOPICS
            assert all(c.message_encoding == "cdr" for c in chans.values())
            assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
            stats = summary.statistics
            assert {chans[k].topic: v for k, v in stats.channel_message_counts.items()} == counts
            seen = {t: 0 for t in TOPICS}
            for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
                topic = channel.topic
                i = seen[topic]
                seen[topic] += 1
                if topic in CAMERA:
                    f_ = ep["frames"][i]
                    assert message.log_time == f_["t_ns"] == message.publish_time
                    if topic == "/camera/color/image_raw":
                        check_image(msg, f_, "rgb8", w, h)
                    elif topic == "/camera/depth/image_raw":
                        check_image(msg, f_, "16UC1", w, h)
                else:
                    s = ep["tools"][i]
                    assert message.log_time == s["t_ns"]
                    if topic == "/tools/cauter/pose":
                        check_pose(msg, s["cauter"])
                    elif topic == "/tools/grasper/pose":
                        check_pose(msg, s["grasper"])
                    elif topic == "/tools/grasper/jaw":
                        assert list(msg.position) == [s["jaw"]]
                    elif topic == "/tools/cauter/cutting":
                        assert msg.data == s["cutting"]
            assert seen == counts


def test_bags_are_small_enough_for_sample_data(demo):
    bags, expected = demo
    for ep in expected["episodes"]:
        mcap = Path(ep["summary"]["mcap"])
        assert mcap.stat().st_size == ep["summary"]["bytes"] < 2_000_000
