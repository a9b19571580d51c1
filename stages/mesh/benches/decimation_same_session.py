"""Decimation, ours against fast-simplification, back to back in one session, on the same input.

    /tmp/peers-venv/bin/python stages/mesh/benches/decimation_same_session.py [ROUNDS] [RUNS]

Needs the release example (`cargo build --release -p surgforge-mesh --example decimate_kidney`,
found through CARGO_TARGET_DIR). Writes the phantom's raw kidney marching-cubes mesh (184,672
triangles) to /tmp/mesh-dec/raw.ply, then alternates ROUNDS times: RUNS decimations to 10 % by
ours (a fresh process), RUNS by fast_simplification.simplify(target_reduction=0.9) (bench_05's
call). Prints per-round medians (wall and CPU ms), the median of the per-round ratios, and the
peers' quality measure (bench_05.quality: all vertices + 50k area-weighted samples each way) of
both outputs and of vtkQuadricDecimation(0.9) on the same input.

BASE_EXE=PATH (optional) also times another build of the example (e.g. a copy of the binary from
before a change) in every round, between ours and the peer, so before and after come from the same
session; its output is written to raw_base_dec.ply and scored too.
"""
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, "/work/shared/bench/peers")
import fast_simplification  # noqa: E402
from bench_05_decimation import quality  # noqa: E402

ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 5
RUNS = int(sys.argv[2]) if len(sys.argv) > 2 else 3
DIR = Path("/tmp/mesh-dec")
EXE = Path(os.environ.get("CARGO_TARGET_DIR", Path(__file__).resolve().parents[3] / "target")) / "release/examples/decimate_kidney"

subprocess.run([EXE, "prepare", DIR], check=True)
raw = trimesh.load(DIR / "raw.ply", process=False)
v = np.asarray(raw.vertices, dtype=np.float64)
f = np.asarray(raw.faces, dtype=np.int64)
v32 = v.astype(np.float32)
BASE = os.environ.get("BASE_EXE")
if BASE:
    (DIR / "raw_base.ply").write_bytes((DIR / "raw.ply").read_bytes())


def peer(runs):
    w, c, out = [], [], None
    for _ in range(runs):
        a, b = time.perf_counter(), time.process_time()
        out = fast_simplification.simplify(v32, f, target_reduction=0.9)
        w.append(1e3 * (time.perf_counter() - a))
        c.append(1e3 * (time.process_time() - b))
    return w, c, out


def closed(vd, fd):
    """trimesh's watertightness and the number of edges shared by more than two faces."""
    m = trimesh.Trimesh(np.asarray(vd, dtype=np.float64), np.asarray(fd, dtype=np.int64), process=True)
    edges = np.sort(m.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return f"watertight {m.is_watertight}, non-manifold edges {int((counts > 2).sum())}"


rows = []
for r in range(ROUNDS):
    load = os.getloadavg()[0]
    ours = json.loads(subprocess.run([EXE, "time", DIR / "raw.ply", str(RUNS)], check=True, capture_output=True, text=True).stdout)
    if BASE:
        base = json.loads(subprocess.run([BASE, "time", DIR / "raw_base.ply", str(RUNS)], check=True, capture_output=True, text=True).stdout)
    pw, pc, fs_out = peer(RUNS)
    row = {
        "load": load,
        "ours_wall": statistics.median(ours["ms"]),
        "ours_cpu": statistics.median(ours["cpu_ms"]),
        "fs_wall": statistics.median(pw),
        "fs_cpu": statistics.median(pc),
    }
    row["ratio_wall"] = row["ours_wall"] / row["fs_wall"]
    row["ratio_cpu"] = row["ours_cpu"] / row["fs_cpu"]
    if BASE:
        row["base_wall"] = statistics.median(base["ms"])
        row["base_cpu"] = statistics.median(base["cpu_ms"])
        row["base_ratio_wall"] = row["base_wall"] / row["fs_wall"]
        row["base_ratio_cpu"] = row["base_cpu"] / row["fs_cpu"]
    rows.append(row)
    print(json.dumps({k: round(x, 3) for k, x in row.items()}), flush=True)

summary = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
print("medians over rounds:", json.dumps({k: round(x, 3) for k, x in summary.items()}))
print("ours:", {k: ours[k] for k in ("triangles", "closed_manifold", "genus")})
if os.environ.get("QUALITY", "1") == "1":
    dec = trimesh.load(DIR / "raw_dec.ply", process=False)
    print("ours (trimesh):", closed(dec.vertices, dec.faces))

if os.environ.get("QUALITY", "1") == "1":
    dec = trimesh.load(DIR / "raw_dec.ply", process=False)
    q = quality(v, f, np.asarray(dec.vertices, dtype=np.float64), np.asarray(dec.faces, dtype=np.int64))
    print(f"ours quality: MSD {q['mean_surface_distance_mm']:.4f} mm, HD {q['hausdorff_mm']:.3f} mm, dV {q['volume_change_pct']:+.3f} %")
    if BASE:
        dec = trimesh.load(DIR / "raw_base_dec.ply", process=False)
        q = quality(v, f, np.asarray(dec.vertices, dtype=np.float64), np.asarray(dec.faces, dtype=np.int64))
        print(f"base quality: MSD {q['mean_surface_distance_mm']:.4f} mm, HD {q['hausdorff_mm']:.3f} mm, dV {q['volume_change_pct']:+.3f} %")
    vd, fd = fs_out
    q = quality(v, f, np.asarray(vd, dtype=np.float64), np.asarray(fd, dtype=np.int64))
    print(f"fast-simplification quality: MSD {q['mean_surface_distance_mm']:.4f} mm, HD {q['hausdorff_mm']:.3f} mm, {len(fd)} faces, {closed(vd, fd)}")
    if os.environ.get("PYMESHLAB", "1") == "1":
        import pymeshlab
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
        a, b = time.perf_counter(), time.process_time()
        ms.meshing_decimation_quadric_edge_collapse(targetperc=0.1)
        t, tc = time.perf_counter() - a, time.process_time() - b
        m = ms.current_mesh()
        vd, fd = m.vertex_matrix(), m.face_matrix().astype(np.int64)
        q = quality(v, f, vd, fd)
        print(f"pymeshlab (bench_05's defaults, one run): {1e3 * t:.0f} ms wall / {1e3 * tc:.0f} ms CPU, MSD {q['mean_surface_distance_mm']:.4f} mm, HD {q['hausdorff_mm']:.3f} mm, {len(fd)} faces, {closed(vd, fd)}")
    if os.environ.get("VTK", "1") == "1":
        import vtk
        from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy
        pd = vtk.vtkPolyData()
        pts = vtk.vtkPoints()
        pts.SetData(numpy_to_vtk(v, deep=True))
        pd.SetPoints(pts)
        cells = vtk.vtkCellArray()
        cells.SetData(numpy_to_vtk(np.arange(0, 3 * len(f) + 1, 3), deep=True), numpy_to_vtk(f.ravel(), deep=True))
        pd.SetPolys(cells)
        d = vtk.vtkQuadricDecimation()
        d.SetInputData(pd)
        d.SetTargetReduction(0.9)
        a = time.perf_counter()
        d.Update()
        t = time.perf_counter() - a
        o = d.GetOutput()
        vd = vtk_to_numpy(o.GetPoints().GetData()).astype(np.float64)
        fd = vtk_to_numpy(o.GetPolys().GetConnectivityArray()).reshape(-1, 3).astype(np.int64)
        q = quality(v, f, vd, fd)
        print(f"vtkQuadricDecimation: {1e3 * t:.0f} ms, MSD {q['mean_surface_distance_mm']:.4f} mm, HD {q['hausdorff_mm']:.3f} mm, {len(fd)} faces, {closed(vd, fd)}")
