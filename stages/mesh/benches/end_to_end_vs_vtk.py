"""`pipeline mesh`'s work end to end (read the .nii.gz label map, reorient, mesh label 1 with the
default parameters: marching cubes, cleanup, windowed sinc 20 / 0.1, decimation to 10 %, normals, QA,
write the PLY) against the VTK pipeline a user would write for the same result (nibabel load,
vtkDiscreteFlyingEdges3D, vtkWindowedSincPolyDataFilter 20 / 0.1, vtkQuadricDecimation to 10 %,
vtkPolyDataNormals, vtkPLYWriter), on the peers' 512x512x256 kidney, alternating, in one session.

    PEERS_DIR=/tmp/peers /tmp/peers-venv/bin/python stages/mesh/benches/end_to_end_vs_vtk.py [--rounds 5]

Ours: the release `mesh_organ_steps` example with `--labels --out` (what `pipeline mesh` does, in
process: cargo build --release -p surgforge-mesh --example mesh_organ_steps), one run per round; VTK:
one run per round in this process. Prints JSON: medians, ours / VTK, per-step medians of ours, load.
"""
import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

import nibabel as nib
import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", "..", ".."))


def vtk_pipeline(path, out):
    t = time.perf_counter()
    img = nib.load(path)
    seg = np.asanyarray(img.dataobj)
    zooms = img.header.get_zooms()[:3]
    data = vtk.vtkImageData()
    data.SetDimensions(*seg.shape)
    data.SetSpacing(*[float(z) for z in zooms])
    data.GetPointData().SetScalars(numpy_to_vtk(seg.ravel(order="F"), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR))
    read = time.perf_counter() - t
    fe = vtk.vtkDiscreteFlyingEdges3D()
    fe.SetInputData(data)
    fe.SetValue(0, 1)
    fe.ComputeGradientsOff()
    fe.ComputeNormalsOff()
    fe.ComputeScalarsOff()
    sinc = vtk.vtkWindowedSincPolyDataFilter()
    sinc.SetInputConnection(fe.GetOutputPort())
    sinc.SetNumberOfIterations(20)
    sinc.SetPassBand(0.1)
    sinc.BoundarySmoothingOff()
    sinc.FeatureEdgeSmoothingOff()
    sinc.NonManifoldSmoothingOn()
    sinc.NormalizeCoordinatesOn()
    dec = vtk.vtkQuadricDecimation()
    dec.SetInputConnection(sinc.GetOutputPort())
    dec.SetTargetReduction(0.9)
    normals = vtk.vtkPolyDataNormals()
    normals.SetInputConnection(dec.GetOutputPort())
    normals.SplittingOff()
    writer = vtk.vtkPLYWriter()
    writer.SetInputConnection(normals.GetOutputPort())
    writer.SetFileName(out)
    writer.SetFileTypeToBinary()
    writer.Write()
    tris = normals.GetOutput().GetNumberOfPolys()
    return time.perf_counter() - t, read, tris


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    peers = os.environ.get("PEERS_DIR", "/tmp/peers")
    seg = os.path.join(peers, "data", "gz", "seg.nii.gz")
    target = os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target"))
    exe = os.path.join(target, "release", "examples", "mesh_organ_steps")
    tmp = tempfile.mkdtemp()
    ours_out, vtk_out = os.path.join(tmp, "ours.ply"), os.path.join(tmp, "vtk.ply")

    def ours():
        r = subprocess.run([exe, "1", "--labels", seg, "--out", ours_out], capture_output=True, text=True, check=True)
        return json.loads(r.stdout)

    load = [open("/proc/loadavg").read().split()[:3]]
    vtk_pipeline(seg, vtk_out)
    ours()  # warm
    v_total, v_read, o_total, o_steps = [], [], [], []
    tris = None
    for _ in range(args.rounds):
        total, read, tris = vtk_pipeline(seg, vtk_out)
        v_total.append(total)
        v_read.append(read)
        r = ours()
        o_total.append(r["end_to_end_s"])
        o_steps.append(r)
    load.append(open("/proc/loadavg").read().split()[:3])
    med = lambda xs: statistics.median(xs)
    steps = {k: med([s[k] for s in o_steps]) for k in o_steps[0]}
    print(json.dumps({
        "rounds": args.rounds,
        "vtk_end_to_end_s": med(v_total), "vtk_read_s": med(v_read), "vtk_triangles": tris,
        "ours_end_to_end_s": med(o_total), "ours_over_vtk": med(o_total) / med(v_total),
        "per_round_ours_over_vtk": [o / v for o, v in zip(o_total, v_total)],
        "ours_steps_s": steps, "loadavg_start_end": load,
    }, indent=1))


if __name__ == "__main__":
    main()
