"""The peer of `pipeline export lerobot`: LeRobot's own writing path (LeRobotDataset.create, add_frame,
save_episode, image features in parquet) on the same frames, timed.

    /path/to/lerobot-venv/bin/python stages/export/benches/lerobot_peer.py --frames-from EXPORT_DIR --out DIR

--frames-from reads the frames of a LeRobot export made by surgforge (states, actions, PNG images), so both
writers get the same frames; the time covers only LeRobot's writing (create, add_frame, save_episode,
finalize), not reading the source. Prints one JSON line: frames, seconds, frames_per_s.
"""

import argparse
import io
import json
import pathlib
import shutil
import time

import numpy as np
import pyarrow.parquet as pq
from PIL import Image


def source_episodes(root: pathlib.Path):
    info = json.loads((root / "meta/info.json").read_text())
    files = sorted((root / "data").glob("*/*.parquet"))
    cols = ["episode_index", "observation.state", "action", "observation.images.color"]
    eps: dict[int, list] = {}
    for f in files:
        t = pq.read_table(f, columns=cols).to_pydict()
        for e, s, a, img in zip(t["episode_index"], t["observation.state"], t["action"], t["observation.images.color"]):
            eps.setdefault(e, []).append((s, a, img["bytes"]))
    return info, eps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames-from", type=pathlib.Path, required=True)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info, eps = source_episodes(args.frames_from)
    h, w, _ = info["features"]["observation.images.color"]["shape"]
    # Decode outside the timed part: LeRobot's add_frame takes arrays.
    decoded = {
        e: [(np.asarray(s, np.float32), np.asarray(a, np.float32), np.asarray(Image.open(io.BytesIO(b)).convert("RGB")))
            for s, a, b in frames]
        for e, frames in eps.items()
    }
    names = info["features"]["observation.state"]["names"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (16,), "names": names},
        "action": {"dtype": "float32", "shape": (16,), "names": names},
        "observation.images.color": {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
    }
    if args.out.exists():
        shutil.rmtree(args.out)
    n = 0
    t0 = time.perf_counter()
    ds = LeRobotDataset.create("surgforge/peer", fps=info["fps"], features=features, root=args.out,
                               robot_type=info.get("robot_type"), use_videos=False)
    for e in sorted(decoded):
        for s, a, img in decoded[e]:
            ds.add_frame({"observation.state": s, "action": a, "observation.images.color": img, "task": "peer"})
            n += 1
        ds.save_episode()
    ds.finalize()
    dt = time.perf_counter() - t0
    print(json.dumps({"frames": n, "seconds": dt, "frames_per_s": n / dt}))


if __name__ == "__main__":
    main()
