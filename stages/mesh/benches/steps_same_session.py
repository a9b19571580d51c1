"""Marching cubes and windowed-sinc smoothing, ours against VTK and scikit-image, alternating in one session.

    PEERS_DIR=/tmp/peers /tmp/peers-venv/bin/python stages/mesh/benches/steps_same_session.py [ROUNDS] [RUNS]

Needs the release example (`cargo build --release -p surgforge-mesh --example mesh_steps`, found through
CARGO_TARGET_DIR) and the peers' label volume ($PEERS_DIR/data/nii/seg.nii, from bench_01/common.py),
which `phantom::kidney_phantom()` rebuilds voxel for voxel. Per round: RUNS of ours (a fresh process:
crop + marching cubes of the kidney, then windowed sinc 20 / 0.1), RUNS of vtkDiscreteFlyingEdges3D on
the whole label map and vtkWindowedSincPolyDataFilter with 3D Slicer's flags (bench_03's calls), and
RUNS of skimage.measure.marching_cubes on the bounding-box crop (bench_02's call). Prints per-round
medians (wall and CPU ms), the median over rounds of the ratios ours / peer, and watertightness.
"""
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import nibabel as nib
import trimesh
import vtk
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy

sys.path.insert(0, "/work/shared/bench/peers")
from bench_02_skimage_mc import bbox_crop, mc as skimage_mc  # noqa: E402

ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 5
RUNS = int(sys.argv[2]) if len(sys.argv) > 2 else 3
PEERS = Path(os.environ.get("PEERS_DIR", "/tmp/peers"))
EXE = Path(os.environ.get("CARGO_TARGET_DIR", Path(__file__).resolve().parents[3] / "target")) / "release/examples/mesh_steps"
SPACING = (0.8, 0.8, 2.5)

seg = np.asanyarray(nib.load(PEERS / "data/nii/seg.nii").dataobj)
img = vtk.vtkImageData()
img.SetDimensions(*seg.shape)
img.SetSpacing(*SPACING)
img.GetPointData().SetScalars(numpy_to_vtk(seg.ravel(order="F"), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR))


def timed(fn, runs):
    w, c, out = [], [], None
    for _ in range(runs):
        a, b = time.perf_counter(), time.process_time()
        out = fn()
        w.append(1e3 * (time.perf_counter() - a))
        c.append(1e3 * (time.process_time() - b))
    return statistics.median(w), statistics.median(c), out


def dfe():
    f = vtk.vtkDiscreteFlyingEdges3D()
    f.SetInputData(img)
    f.SetValue(0, 1)
    f.ComputeGradientsOff()
    f.ComputeNormalsOff()
    f.ComputeScalarsOff()
    f.Update()
    return f.GetOutput()


def sinc(mesh):
    s = vtk.vtkWindowedSincPolyDataFilter()
    s.SetInputData(mesh)
    s.SetNumberOfIterations(20)
    s.SetPassBand(0.1)
    s.BoundarySmoothingOff()
    s.FeatureEdgeSmoothingOff()
    s.NonManifoldSmoothingOn()
    s.NormalizeCoordinatesOn()
    s.Update()
    return s.GetOutput()


def sk():
    sl, lo = bbox_crop(seg == 1)
    return skimage_mc((seg[sl] == 1).astype(np.float32), SPACING)


def watertight_vtk(pd):
    v = vtk_to_numpy(pd.GetPoints().GetData())
    f = vtk_to_numpy(pd.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return trimesh.Trimesh(v, f, process=True).is_watertight, len(f)


rows = []
for r in range(ROUNDS):
    load = os.getloadavg()[0]
    ours = json.loads(subprocess.run([EXE, str(RUNS)], check=True, capture_output=True, text=True).stdout)
    dw, dc, mesh = timed(dfe, RUNS)
    sw, sc, smoothed = timed(lambda: sinc(mesh), RUNS)
    kw, kc, (kv, kf) = timed(sk, RUNS)
    row = {
        "load": load,
        "ours_mc_wall": statistics.median(ours["mc_ms"]), "ours_mc_cpu": statistics.median(ours["mc_cpu_ms"]),
        "ours_sinc_wall": statistics.median(ours["sinc_ms"]), "ours_sinc_cpu": statistics.median(ours["sinc_cpu_ms"]),
        "dfe3d_wall": dw, "dfe3d_cpu": dc, "vtk_sinc_wall": sw, "vtk_sinc_cpu": sc, "skimage_wall": kw, "skimage_cpu": kc,
    }
    row["mc_vs_dfe3d_wall"] = row["ours_mc_wall"] / dw
    row["mc_vs_dfe3d_cpu"] = row["ours_mc_cpu"] / dc
    row["mc_vs_skimage_wall"] = row["ours_mc_wall"] / kw
    row["sinc_vs_vtk_wall"] = row["ours_sinc_wall"] / sw
    row["sinc_vs_vtk_cpu"] = row["ours_sinc_cpu"] / sc
    rows.append(row)
    print(json.dumps({k: round(x, 3) for k, x in row.items()}), flush=True)

print("medians over rounds:", json.dumps({k: round(statistics.median(r[k] for r in rows), 3) for k in rows[0]}))
print("ours:", {k: ours[k] for k in ("triangles", "mc_closed_manifold", "sinc_closed_manifold")})
print("vtkDiscreteFlyingEdges3D: watertight, triangles", watertight_vtk(mesh))
print("vtkWindowedSinc: watertight, triangles", watertight_vtk(smoothed))
print("skimage: watertight, triangles", (trimesh.Trimesh(kv, kf, process=True).is_watertight, len(kf)))
