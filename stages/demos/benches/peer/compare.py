"""Our ingestion against the Python peer on the same 30 Hz 640x480 RGB-D ROS 2 bag, in one run,
rounds alternated; medians of frames/s and the load average.

    cargo build --release -p surgforge-demos --example ingest
    .venv/bin/python stages/demos/benches/peer/compare.py [--frames 120] [--rounds 5]

The bag is written by make_bag.py (rosbags, MCAP storage, textured colour frames and noisy depth,
tools at 125 Hz). Ours: the `ingest` example (`ingest_to_dir`: the demos stage's path: decode,
validate, synchronise, colour PNG + 16-bit depth PNG, states, report). The peer: ingest_peer.py
(rosbags + numpy + Pillow), at Pillow's default compression and at level 1 (our PNG setting is the
png crate's `Fast`)."""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--ours", type=Path, default=Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release/examples/ingest")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="ingest-peer-"))
    bag = work / "bag"
    subprocess.run([sys.executable, HERE / "make_bag.py", bag, str(a.frames)], check=True, capture_output=True)
    runs = {"ours": [], "peer (Pillow default)": [], "peer (Pillow level 1)": []}
    cmds = {
        "ours": lambda out: [str(a.ours), str(bag), str(out)],
        "peer (Pillow default)": lambda out: [sys.executable, HERE / "ingest_peer.py", bag, out],
        "peer (Pillow level 1)": lambda out: [sys.executable, HERE / "ingest_peer.py", bag, out, "--level", "1"],
    }
    loads = []
    for r in range(a.rounds):
        for name, cmd in cmds.items():
            out = work / "out"
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            p = subprocess.run(cmd(out), capture_output=True, text=True)
            dt = time.perf_counter() - t
            if p.returncode != 0:
                sys.exit(f"{name} failed: {p.stderr}")
            # The peer's own clock (after Python's start-up and imports: in its favour); ours from
            # outside the process, start-up included.
            runs[name].append(json.loads(p.stdout)["fps"] if name != "ours" else a.frames / dt)
            loads.append(os.getloadavg()[0])
    result = {"frames": a.frames, "bag_bytes": sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()),
              "load_1min": [min(loads), max(loads)], "cores": os.cpu_count()}
    ours = statistics.median(runs["ours"])
    for name, fps in runs.items():
        m = statistics.median(fps)
        result[name] = {"median_fps": round(m, 1), "fps": [round(x, 1) for x in fps], "ours_over_this": round(ours / m, 2)}
    print(json.dumps(result, indent=2))
    shutil.rmtree(work)


if __name__ == "__main__":
    main()
