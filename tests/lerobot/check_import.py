"""Compares the episodes the demos stage imported from a LeRobot-written dataset (make_dvrk_dataset.py)
with what was written: frame counts, the two tools' positions (metres → mm), orientations, the cutting
flag (psm1 jaw > 0.5), the grasper jaw, and a colour PNG per frame.

    python tests/lerobot/check_import.py --episodes DIR --truth truth.json
"""

import argparse
import csv
import json
import pathlib
import sys

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=pathlib.Path, required=True)
    ap.add_argument("--truth", type=pathlib.Path, required=True)
    args = ap.parse_args()
    truth = json.loads(args.truth.read_text())["episodes"]
    dirs = sorted(p for p in args.episodes.iterdir() if p.is_dir())
    problems = []
    if len(dirs) != len(truth):
        problems.append(f"{len(dirs)} episodes imported, {len(truth)} written")
    worst = 0.0
    for d, frames in zip(dirs, truth):
        rows = list(csv.DictReader(open(d / "states.csv")))
        if len(rows) != len(frames):
            problems.append(f"{d.name}: {len(rows)} frames, {len(frames)} written")
            continue
        if len(list((d / "color").glob("*.png"))) != len(frames):
            problems.append(f"{d.name}: colour frames missing")
        for r, s in zip(rows, frames):
            s = np.asarray(s)
            want = np.concatenate([s[0:3] * 1000, s[3:7], s[8:11] * 1000, s[11:15], [1.0 if s[7] > 0.5 else 0.0], [s[15]]])
            cols = ["cauter_x", "cauter_y", "cauter_z", "cauter_qx", "cauter_qy", "cauter_qz", "cauter_qw",
                    "grasper_x", "grasper_y", "grasper_z", "grasper_qx", "grasper_qy", "grasper_qz", "grasper_qw",
                    "cauter_cutting", "grasper_jaw_rad"]
            got = np.array([float(r[c]) for c in cols])
            worst = max(worst, float(np.abs(got - want).max()))
    if worst > 1e-3:
        problems.append(f"largest difference {worst} (mm or unit) > 1e-3")
    print(json.dumps({"episodes": len(dirs), "frames": sum(len(f) for f in truth), "max_abs_difference": worst, "problems": problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
