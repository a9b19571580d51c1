"""Kinematic-only recordings, camera poses and instrument buttons: bags written by `rosbags`
(rosbag2 with MCAP storage, ROS 1) ingest through surgforge-demos' `ingest` example with exact
counts (frames, camera poses, button samples) and values: tools and camera at 125 Hz like the
camera-guidance study, the camera pose as PoseStamped or on /tf (a child frame among others),
buttons as std_msgs/Bool; and a camera pose put onto the frames of an image bag.

Run: .venv/bin/pytest tests/python/test_demos_kinematic.py
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Ros2Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore, get_types_from_msg  # noqa: E402

from test_demos_rosbags import DT, N, T0, TOOL_TIMES, frame_t, ingest, write_rosbag2  # noqa: E402

HZ = 125
STEP = 10**9 // HZ  # 8 ms
M = 50  # tool samples
CAM_OFFSET = 4_000_000  # the camera pose sampled half-way between tool samples
TOOLS = [T0 + i * STEP for i in range(M)]
CAMERA = [T0 + CAM_OFFSET + i * STEP for i in range(M - 1)]  # inside the tools' range
BUTTON_EVERY = 5
BUTTONS = TOOLS[::BUTTON_EVERY]  # 10 samples per button


def tool(t: int, k: int):
    """Linear positions and a constant-rate rotation: interpolation is exact."""
    s = (t - T0) / 1e9
    a = (0.5 + k) * s
    return (0.01 * k + 0.05 * s, 0.02 - 0.03 * s, 0.1 + 0.01 * k), (0.0, math.sin(a / 2), 0.0, math.cos(a / 2))


def camera(t: int):
    s = (t - T0) / 1e9
    a = 0.2 + 0.3 * s
    return (0.784 + 0.01 * s, 0.102, -0.436 + 0.02 * s), (math.sin(a / 2), 0.0, 0.0, math.cos(a / 2))


def left(t: int) -> bool:
    return (t - T0) // STEP % 20 >= 10


def right(t: int) -> bool:
    return (t - T0) // STEP in range(15, 40)


def study_messages(ts, ros1: bool, camera_on_tf: bool):
    T = ts.types
    if "tf2_msgs/msg/TFMessage" not in T:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Point, Quat, V3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]

    def hdr(t, frame="world"):
        stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    def pose_stamped(t, pq):
        p, q = pq
        return T["geometry_msgs/msg/PoseStamped"](header=hdr(t), pose=T["geometry_msgs/msg/Pose"](
            position=Point(x=p[0], y=p[1], z=p[2]), orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])))

    def stamped(t, child, pq):
        p, q = pq
        return T["geometry_msgs/msg/TransformStamped"](header=hdr(t), child_frame_id=child, transform=T[
            "geometry_msgs/msg/Transform"](translation=V3(x=p[0], y=p[1], z=p[2]),
                                           rotation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])))

    out = []
    for t in TOOLS:
        out.append(("/left/pose", "geometry_msgs/msg/PoseStamped", t, pose_stamped(t, tool(t, 0))))
        out.append(("/right/pose", "geometry_msgs/msg/PoseStamped", t, pose_stamped(t, tool(t, 1))))
    for t in BUTTONS:
        out.append(("/left/button", "std_msgs/msg/Bool", t, T["std_msgs/msg/Bool"](data=left(t))))
        out.append(("/right/button", "std_msgs/msg/Bool", t, T["std_msgs/msg/Bool"](data=right(t))))
    for t in CAMERA:
        if camera_on_tf:
            # Our child frame beside another one, in one message.
            tfs = [stamped(t, "ur3_tool0", ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))), stamped(t, "endoscope", camera(t))]
            out.append(("/tf", "tf2_msgs/msg/TFMessage", t, T["tf2_msgs/msg/TFMessage"](transforms=tfs)))
        else:
            out.append(("/camera/pose", "geometry_msgs/msg/PoseStamped", t, pose_stamped(t, camera(t))))
    out.sort(key=lambda m: m[2])
    return out


def write_study_bag(path: Path, ros1: bool, camera_on_tf: bool) -> Path:
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    w = Ros1Writer(path) if ros1 else Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    conns = {}
    with w:
        for topic, ty, t, msg in study_messages(ts, ros1, camera_on_tf):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, ty, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(msg, ty) if ros1 else ts.serialize_cdr(msg, ty))
    return path


def study_mapping(camera_pose):
    m = {
        "color_topic": None, "depth_topic": None, "camera_info_topic": None,
        "cauter_pose": {"topic": "/left/pose"}, "grasper_pose": {"topic": "/right/pose"},
        "grasper_jaw": None, "cutting": None,
        "buttons": {"left": {"type": "bool", "topic": "/left/button"},
                    "right": {"type": "bool", "topic": "/right/button"}},
    }
    if camera_pose is not None:
        m["camera_pose"] = camera_pose
    return {"mapping": m}


def held(samples, f, t):
    """The last button value at or before t; false before the first."""
    before = [s for s in samples if s <= t]
    return f(before[-1]) if before else False


def check_study_episode(stdout: str, clock: list[int], clock_topic: str, with_camera: bool):
    summary = json.loads(stdout)
    assert len(summary["episodes"]) == 1
    ep = summary["episodes"][0]
    assert ep["frames"] == len(clock)
    assert ep["timestamps_ns"] == clock
    d = Path(ep["dir"])
    meta = json.loads((d / "episode.json").read_text())
    assert meta["has_color"] is False and meta["frame_clock"] == clock_topic
    assert meta["has_depth"] is False and meta["buttons"] == ["left", "right"]
    assert meta.get("has_camera_pose", False) == with_camera
    assert not (d / "color").exists() and not (d / "depth").exists()
    rows = list(csv.DictReader(open(d / "states.csv")))
    assert len(rows) == len(clock)
    for row, t in zip(rows, clock):
        assert int(row["timestamp_ns"]) == t
        for k, name in enumerate(["cauter", "grasper"]):
            p, q = tool(t, k)
            for j, ax in enumerate("xyz"):
                assert float(row[f"{name}_{ax}"]) == pytest.approx(p[j] * 1000, abs=1e-3)
            for j, ax in enumerate(["qx", "qy", "qz", "qw"]):
                assert float(row[f"{name}_{ax}"]) == pytest.approx(q[j], abs=1e-6)
    buttons = list(csv.DictReader(open(d / "buttons.csv")))
    assert len(buttons) == len(clock)
    assert list(buttons[0].keys()) == ["frame", "timestamp_ns", "left", "right"]
    for i, (row, t) in enumerate(zip(buttons, clock)):
        assert (int(row["frame"]), int(row["timestamp_ns"])) == (i, t)
        assert row["left"] == ("1" if held(BUTTONS, left, t) else "0")
        assert row["right"] == ("1" if held(BUTTONS, right, t) else "0")
    report = json.loads((d / "report.json").read_text())
    counts = {s["role"]: s["count"] for s in report["topics"]}
    assert counts["button:left"] == counts["button:right"] == len(BUTTONS)
    assert counts["cauter_pose"] == counts["grasper_pose"] == M
    assert counts["frame_clock"] == len(clock)
    if with_camera:
        assert counts["camera_pose"] == len(CAMERA)
        poses = list(csv.DictReader(open(d / "camera_pose.csv")))
        assert len(poses) == len(clock)
        assert list(poses[0].keys()) == ["frame", "timestamp_ns", "x", "y", "z", "qx", "qy", "qz", "qw"]
        for row, t in zip(poses, clock):
            p, q = camera(t)
            assert int(row["timestamp_ns"]) == t
            # At its own stamps: the recorded value in mm, f64 (float64 m × 1000).
            for j, ax in enumerate("xyz"):
                assert float(row[ax]) == pytest.approx(p[j] * 1000, rel=1e-12)
            for j, ax in enumerate(["qx", "qy", "qz", "qw"]):
                assert float(row[ax]) == pytest.approx(q[j], abs=1e-12)
    else:
        assert "camera_pose" not in counts and not (d / "camera_pose.csv").exists()
    assert report["findings"] == []


@pytest.mark.parametrize("ros1", [False, True], ids=["rosbag2_mcap", "ros1"])
@pytest.mark.parametrize("camera_on_tf", [False, True], ids=["pose_stamped", "tf"])
def test_kinematic_only_bag_on_the_camera_pose_clock(tmp_path, ros1, camera_on_tf):
    bag = write_study_bag(tmp_path / ("study.bag" if ros1 else "study_bag"), ros1, camera_on_tf)
    cam = {"topic": "/tf", "child_frame_id": "endoscope"} if camera_on_tf else {"topic": "/camera/pose"}
    r = ingest(bag, tmp_path / "out", study_mapping(cam))
    assert r.returncode == 0, r.stderr
    check_study_episode(r.stdout, CAMERA, cam["topic"], with_camera=True)


@pytest.mark.parametrize("ros1", [False, True], ids=["rosbag2_mcap", "ros1"])
def test_kinematic_only_bag_without_camera_is_on_the_first_tools_clock(tmp_path, ros1):
    bag = write_study_bag(tmp_path / ("study.bag" if ros1 else "study_bag"), ros1, camera_on_tf=False)
    r = ingest(bag, tmp_path / "out", study_mapping(None))
    assert r.returncode == 0, r.stderr
    check_study_episode(r.stdout, TOOLS, "/left/pose", with_camera=False)


def test_depth_without_colour_is_a_clear_error(tmp_path):
    bag = write_study_bag(tmp_path / "study_bag", False, camera_on_tf=False)
    params = study_mapping(None)
    params["mapping"]["depth_topic"] = "/camera/depth/image_raw"
    r = ingest(bag, tmp_path / "out", params)
    assert r.returncode == 1
    assert "depth_topic needs color_topic" in r.stderr, r.stderr


def test_camera_pose_missing_names_the_topic(tmp_path):
    bag = write_study_bag(tmp_path / "study_bag", False, camera_on_tf=False)
    r = ingest(bag, tmp_path / "out", study_mapping({"topic": "/endoscope/pose"}))
    assert r.returncode == 1
    assert "/endoscope/pose" in r.stderr and "camera_pose" in r.stderr, r.stderr


def camera_on_image_bag(t: int):
    s = (t - T0) / 1e9
    return (0.2 + 0.1 * s, -0.05 * s, 0.3), (0.0, 0.0, 0.0, 1.0)


def test_camera_pose_and_buttons_on_an_image_bag_are_interpolated_onto_the_frames(tmp_path):
    # The camera pose at every other tool time (and the ends): frames between are interpolated
    # (linear in time, so exactly); a button at three times.
    cam_times = [TOOL_TIMES[0]] + TOOL_TIMES[2:-1:2] + [TOOL_TIMES[-1]]
    button_times = [frame_t(2) + 1, frame_t(5), frame_t(8) - 1]

    def extra(ts, ros1):
        T = ts.types
        Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
        out = []
        for t in cam_times:
            p, q = camera_on_image_bag(t)
            stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
            out.append(("/camera/pose", "geometry_msgs/msg/PoseStamped", t, T["geometry_msgs/msg/PoseStamped"](
                header=Header(stamp=stamp, frame_id="world"), pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))))
        for k, t in enumerate(button_times):
            out.append(("/tool/button", "std_msgs/msg/Bool", t, T["std_msgs/msg/Bool"](data=k != 1)))
        return out

    bag = write_rosbag2(tmp_path / "bag", False, extra=extra)
    params = {"mapping": {"camera_pose": {"topic": "/camera/pose"},
                          "buttons": {"clutch": {"type": "bool", "topic": "/tool/button"}}}}
    r = ingest(bag, tmp_path / "out", params)
    assert r.returncode == 0, r.stderr
    ep = json.loads(r.stdout)["episodes"][0]
    assert ep["frames"] == N
    d = Path(ep["dir"])
    meta = json.loads((d / "episode.json").read_text())
    assert "has_color" not in meta and "frame_clock" not in meta and meta["has_camera_pose"] is True
    assert all((d / "color" / f"{i:06}.png").exists() for i in range(N))
    poses = list(csv.DictReader(open(d / "camera_pose.csv")))
    assert [int(p["timestamp_ns"]) for p in poses] == [frame_t(i) for i in range(N)]
    for i, row in enumerate(poses):
        p, q = camera_on_image_bag(frame_t(i))
        assert [float(row[a]) for a in "xyz"] == pytest.approx(np.array(p) * 1000, abs=1e-9)
        assert [float(row[a]) for a in ["qx", "qy", "qz", "qw"]] == pytest.approx(q, abs=1e-12)
    buttons = list(csv.DictReader(open(d / "buttons.csv")))
    want = [False, False, False, True, True, False, False, False, True, True]
    assert [row["clutch"] == "1" for row in buttons] == want
    counts = {s["role"]: s["count"] for s in json.loads((d / "report.json").read_text())["topics"]}
    assert counts["camera_pose"] == len(cam_times) and counts["button:clutch"] == len(button_times)
    assert counts["color"] == N
