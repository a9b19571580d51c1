"""Our NIfTI load against nibabel in the same session, on the peers' 512x512x256 int16 CT.

    PEERS_DIR=/tmp/peers /tmp/peers-venv/bin/python stages/ct/benches/compare_nibabel.py [--rounds 5]

Needs the release `ct_load` example (cargo build --release -p surgforge-ct --example ct_load) and a venv
with numpy + nibabel (the peers' one). Rounds alternate nibabel and us, so both see the same machine
load; each round is one load of each file by each tool. Prints JSON: medians, ratios, peak memory.
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import nibabel as nib
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", "..", ".."))


def busy_cores(interval=0.5):
    """Cores busy (all processes) over `interval` seconds, from /proc/stat; we sleep meanwhile."""
    def sample():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
        return sum(v) - v[3] - v[4], time.perf_counter()
    (b0, t0), _ = sample(), time.sleep(interval)
    b1, t1 = sample()
    return (b1 - b0) / os.sysconf("SC_CLK_TCK") / (t1 - t0)


def wait_quiet(limit_s, cores):
    """Waits until other processes use under `cores` cores, for at most `limit_s`; returns the last reading."""
    t0 = time.perf_counter()
    busy = busy_cores()
    while busy > cores and time.perf_counter() - t0 < limit_s:
        busy = busy_cores()
    return busy


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--quiet-wait", type=float, default=0.0,
                    help="before each round, wait up to this many seconds for the other processes to use "
                         "under --quiet-cores cores (the peers' bench does the same)")
    ap.add_argument("--quiet-cores", type=float, default=0.5)
    args = ap.parse_args()
    peers = os.environ.get("PEERS_DIR", "/tmp/peers")
    gz = os.path.join(peers, "data", "gz", "ct.nii.gz")
    nii = os.path.join(peers, "data", "nii", "ct.nii")
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
    ct_load = os.path.join(target, "release", "examples", "ct_load")

    cpu = {"nibabel_gz": [], "ours_gz": []}  # more keys are added as they are measured

    def nibabel_load(path, **kw):
        t = time.perf_counter()
        c = time.process_time()
        a = np.asanyarray(nib.load(path, **kw).dataobj)
        if isinstance(a, np.memmap):
            int(a.ravel(order="K")[::1024].sum())  # touch every page, as the peers' bench does
        assert a.dtype == np.int16 and a.shape == (512, 512, 256)
        if path == gz:
            cpu["nibabel_gz"].append(time.process_time() - c)
        return time.perf_counter() - t

    def ours(path, raw=False, flag=None):
        extra = (["--raw"] if raw else []) + ([flag] if flag else [])
        r = subprocess.run([ct_load, path, "1"] + extra, capture_output=True, text=True, check=True)
        return json.loads(r.stdout)

    times = {k: [] for k in ["nibabel_gz", "ours_gz", "ours_gz_two_threads", "ours_gz_streaming", "ours_gz_raw", "zlib_rs_inflate_only", "own_inflate_1t", "own_inflate_2t", "nibabel_nii_nommap", "nibabel_nii_mmap_touch", "ours_nii"]}
    peaks = {}
    loadavg_start = open("/proc/loadavg").read().split()[:3]
    nibabel_load(gz)
    ours(gz)  # warm the page cache
    foreign = []
    for _ in range(args.rounds):
        foreign.append(wait_quiet(args.quiet_wait, args.quiet_cores) if args.quiet_wait > 0 else busy_cores())
        times["nibabel_gz"].append(nibabel_load(gz))
        r = ours(gz)
        times["ours_gz"].append(r["median_s"])
        cpu["ours_gz"].append(r["cpu_s_per_run"])
        peaks["ours_gz"] = r["peak_over_decoded"]
        r = ours(gz, flag="--two-threads")
        times["ours_gz_two_threads"].append(r["median_s"])
        cpu.setdefault("ours_gz_two_threads", []).append(r["cpu_s_per_run"])
        peaks["ours_gz_two_threads"] = r["peak_over_decoded"]
        r = ours(gz, flag="--streaming")
        times["ours_gz_streaming"].append(r["median_s"])
        cpu.setdefault("ours_gz_streaming", []).append(r["cpu_s_per_run"])
        peaks["ours_gz_streaming"] = r["peak_over_decoded"]
        r = ours(gz, raw=True)
        times["ours_gz_raw"].append(r["median_s"])
        peaks["ours_gz_raw"] = r["peak_over_decoded"]
        times["zlib_rs_inflate_only"].append(ours(gz, flag="--inflate-only")["median_s"])
        times["own_inflate_1t"].append(ours(gz, flag="--own-inflate-1t")["median_s"])
        times["own_inflate_2t"].append(ours(gz, flag="--own-inflate-2t")["median_s"])
        times["nibabel_nii_nommap"].append(nibabel_load(nii, mmap=False))
        times["nibabel_nii_mmap_touch"].append(nibabel_load(nii))
        r = ours(nii)
        times["ours_nii"].append(r["median_s"])
        peaks["ours_nii"] = r["peak_over_decoded"]
    med = {k: statistics.median(v) for k, v in times.items()}
    # nibabel's peak: a fresh process loading the .nii.gz once.
    code = f"import nibabel as nib, numpy as np, resource; a = np.asanyarray(nib.load({gz!r}).dataobj); print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)"
    nib_peak = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    out = {
        "rounds": args.rounds,
        # Per round, nibabel's .nii.gz time over ours (read_hu), in the same round.
        "per_round_ratio_read_hu": [n / o for n, o in zip(times["nibabel_gz"], times["ours_gz"])],
        "per_round_ratio_two_threads": [n / o for n, o in zip(times["nibabel_gz"], times["ours_gz_two_threads"])],
        "per_round_ratio_streaming": [n / o for n, o in zip(times["nibabel_gz"], times["ours_gz_streaming"])],
        "median_s": med,
        "min_s": {k: min(v) for k, v in times.items()},
        "speedup_vs_nibabel": {
            "nii.gz read_hu (auto: streaming unless a core is free)": med["nibabel_gz"] / med["ours_gz"],
            "nii.gz read_hu, two-thread inflate forced": med["nibabel_gz"] / med["ours_gz_two_threads"],
            "nii.gz read_hu, old streaming path": med["nibabel_gz"] / med["ours_gz_streaming"],
            "own inflate, 1 thread, in memory": med["nibabel_gz"] / med["own_inflate_1t"],
            "own inflate, 2 threads, in memory": med["nibabel_gz"] / med["own_inflate_2t"],
            "nii.gz read (raw bytes)": med["nibabel_gz"] / med["ours_gz_raw"],
            "zlib-rs inflate alone (floor)": med["nibabel_gz"] / med["zlib_rs_inflate_only"],
            "nii read_hu vs mmap=False": med["nibabel_nii_nommap"] / med["ours_nii"],
            "nii read_hu vs mmap+touch": med["nibabel_nii_mmap_touch"] / med["ours_nii"],
        },
        # CPU seconds per load (all threads): on a loaded machine wall time is shared with other work.
        "cpu_s_median": {k: statistics.median(v) for k, v in cpu.items()},
        "peak_rss_over_decoded": {**peaks, "nibabel_gz (includes the interpreter)": nib_peak / (512 * 512 * 256 * 2)},
        "loadavg_start": loadavg_start,
        # Cores other processes kept busy just before each round (2 cores on the shared VM).
        "busy_cores_before_rounds": foreign,
        "loadavg": open("/proc/loadavg").read().split()[:3],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
