"""Writes a LeRobot v3.0 dataset with LeRobot's own writer, laid out as Open-H-Embodiment's dVRK
converter lays its data out (two PSMs: position in metres, orientation xyzw, jaw; an endoscope camera
as AV1 video; robot_type "dvrk"), for the import check in scripts/lerobot-check.

    <lerobot venv>/bin/python tests/lerobot/make_dvrk_dataset.py --out DIR --truth truth.json

truth.json holds every frame's 16 values (the order of the state vector), to compare the imported
episodes with.
"""

import argparse
import json
import pathlib

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--truth", type=pathlib.Path, required=True)
    args = ap.parse_args()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = []
    for arm in ["psm1", "psm2"]:
        names += [f"{arm}_pose.position.{a}" for a in "xyz"] + [f"{arm}_pose.orientation.{a}" for a in "xyzw"] + [f"{arm}_jaw"]
    h, w = 64, 96
    features = {
        "observation.state": {"dtype": "float32", "shape": (16,), "names": names},
        "action": {"dtype": "float32", "shape": (16,), "names": [n.replace("pose", "sp") for n in names]},
        "observation.images.endoscope.left": {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("openh/dvrk_sample", fps=30, features=features, root=args.out, robot_type="dvrk", use_videos=True)
    truth = []
    rng = np.random.default_rng(0)
    for e in range(2):
        frames = []
        for f in range(20 + 5 * e):
            t = f / 30
            q1 = np.array([0.0, np.sin(0.2 * t), 0.0, np.cos(0.2 * t)])
            q2 = np.array([np.sin(0.1 * t), 0.0, 0.0, np.cos(0.1 * t)])
            s = np.concatenate([[0.01 * t, 0.02, -0.1 + 0.005 * e], q1, [0.9 if f % 8 < 4 else 0.1],
                                [-0.01, 0.03 * t, -0.1], q2, [0.3 + 0.01 * f]]).astype(np.float32)
            img = np.zeros((h, w, 3), np.uint8)
            img[:, :, 0] = 120 + f
            img[h // 4 : h // 2, (f * 2) % w : (f * 2) % w + 10] = 250
            img[:, :, 1] = rng.integers(40, 60, (h, w), dtype=np.uint8)
            ds.add_frame({"observation.state": s, "action": s, "observation.images.endoscope.left": img, "task": "dissect"})
            frames.append(s.astype(float).tolist())
        ds.save_episode()
        truth.append(frames)
    ds.finalize()
    args.truth.write_text(json.dumps({"names": names, "episodes": truth}))


if __name__ == "__main__":
    main()
