"""Every NIfTI read path of ours against nibabel's load, in one run, on both file kinds of the peers'
data: the 512x512x256 int16 CT (74.6 MB .nii.gz) and its uint8 label map (0.4 MB .nii.gz).

    PEERS_DIR=/tmp/peers /tmp/peers-venv/bin/python stages/ct/benches/read_paths_vs_nibabel.py [--rounds 7]

Our paths (the release `ct_load` example, `cargo build --release -p surgforge-ct --example ct_load`):
`read_hu` (the ct stage's CT read), `read_label_map` (labels, as the ct, segment, mesh and scene stages
read them), `mesh_read` (that plus the reorientation to RAS+: what `pipeline mesh` times as its read;
these files are LPS, so it flips two axes) and `inspect` (`pipeline inspect`'s report: header plus the statistics of every voxel), each
on both files. nibabel's load is `np.asanyarray(nib.load(path).dataobj)`: the stored array, no scaling,
which is less than our paths do. Rounds alternate nibabel and us; each of our figures is the median of
3 loads in one process, nibabel's one load per round in this process (warm). Prints JSON: per-path
medians, ratio nibabel / ours of the medians, the machine's load average.
"""
import argparse
import json
import os
import statistics
import subprocess
import time

import nibabel as nib
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", "..", ".."))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--no-huge-too", action="store_true",
                    help="also time each of our paths with SURGFORGE_NO_HUGEPAGES=1 (4 KiB pages)")
    args = ap.parse_args()
    peers = os.environ.get("PEERS_DIR", "/tmp/peers")
    files = {
        "ct": os.path.join(peers, "data", "gz", "ct.nii.gz"),
        "labels": os.path.join(peers, "data", "gz", "seg.nii.gz"),
    }
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
    ct_load = os.path.join(target, "release", "examples", "ct_load")
    # Which of our paths apply to which file: read_hu on labels is legal (a u8 map as HU) but no stage
    # does it, and read_label_map on the CT fails (values outside 0..=255).
    ours_paths = {"ct": ["read_hu", "inspect"], "labels": ["read_label_map", "mesh_read", "inspect"]}
    flag = {"read_hu": [], "read_label_map": ["--labels"], "mesh_read": ["--labels-ras"], "inspect": ["--inspect"]}

    def nibabel_load(path):
        t = time.perf_counter()
        a = np.asanyarray(nib.load(path).dataobj)
        assert a.shape == (512, 512, 256)
        return time.perf_counter() - t

    def ours(path, mode, huge=True):
        env = dict(os.environ)
        if not huge:
            env["SURGFORGE_NO_HUGEPAGES"] = "1"
        r = subprocess.run([ct_load, path, "3"] + flag[mode], capture_output=True, text=True, check=True, env=env)
        return json.loads(r.stdout)["median_s"]

    times = {}
    load_avg = [open("/proc/loadavg").read().split()[:3]]
    for kind, path in files.items():  # warm the page cache and both tools
        nibabel_load(path)
        for mode in ours_paths[kind]:
            ours(path, mode)
    for _ in range(args.rounds):
        for kind, path in files.items():
            times.setdefault(f"nibabel/{kind}", []).append(nibabel_load(path))
            for mode in ours_paths[kind]:
                times.setdefault(f"ours/{kind}/{mode}", []).append(ours(path, mode))
                if args.no_huge_too:
                    times.setdefault(f"ours/{kind}/{mode}/no_hugepages", []).append(ours(path, mode, huge=False))
    load_avg.append(open("/proc/loadavg").read().split()[:3])
    med = {k: statistics.median(v) for k, v in times.items()}
    ratios = {
        k: med[f"nibabel/{k.split('/')[1]}"] / v for k, v in med.items() if k.startswith("ours/")
    }
    print(json.dumps({"rounds": args.rounds, "median_s": med, "nibabel_over_ours": ratios,
                      "min_s": {k: min(v) for k, v in times.items()},
                      "max_s": {k: max(v) for k, v in times.items()},
                      "loadavg_start_end": load_avg, "cores": os.cpu_count()}, indent=1))


if __name__ == "__main__":
    main()
