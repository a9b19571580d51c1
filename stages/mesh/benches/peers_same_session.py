# Same-session peer timings (subset of bench_03/bench_05, no quiet-wait): DFE3D label 1, windowed
# sinc 20 / 0.1, fast-simplification and vtkQuadricDecimation to 10 %. Wall and CPU seconds.
import sys, time, json
sys.path.insert(0, "/work/shared/bench/peers")
import numpy as np, nibabel as nib, vtk, fast_simplification
from vtk.util.numpy_support import numpy_to_vtk, vtk_to_numpy
seg = np.asanyarray(nib.load("/tmp/peers/data/nii/seg.nii").dataobj)
def t(fn, runs=3):
    w, c, r = [], [], None
    for _ in range(runs):
        a, b = time.perf_counter(), time.process_time(); r = fn(); w.append(time.perf_counter() - a); c.append(time.process_time() - b)
    return float(np.median(w)), float(np.median(c)), r
img = vtk.vtkImageData(); img.SetDimensions(*seg.shape); img.SetSpacing(0.8, 0.8, 2.5)
img.GetPointData().SetScalars(numpy_to_vtk(seg.ravel(order="F"), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR))
def dfe():
    f = vtk.vtkDiscreteFlyingEdges3D(); f.SetInputData(img); f.SetValue(0, 1); f.ComputeGradientsOff(); f.ComputeNormalsOff(); f.ComputeScalarsOff(); f.Update(); return f.GetOutput()
out = {}
w, c, mc = t(dfe); out["vtk_dfe3d_label1"] = (w, c, mc.GetNumberOfPolys())
def sinc():
    s = vtk.vtkWindowedSincPolyDataFilter(); s.SetInputData(mc); s.SetNumberOfIterations(20); s.SetPassBand(0.1)
    s.BoundarySmoothingOff(); s.FeatureEdgeSmoothingOff(); s.NonManifoldSmoothingOn(); s.NormalizeCoordinatesOn(); s.Update(); return s.GetOutput()
w, c, sm = t(sinc); out["vtk_windowed_sinc_20_0.1"] = (w, c)
pts = vtk_to_numpy(mc.GetPoints().GetData()).astype(np.float64)
faces = vtk_to_numpy(mc.GetPolys().GetConnectivityArray()).reshape(-1, 3)
w, c, r = t(lambda: fast_simplification.simplify(pts, faces, 0.9)); out["fast_simplification_raw_10pct"] = (w, c, len(r[1]))
def qd():
    d = vtk.vtkQuadricDecimation(); d.SetInputData(mc); d.SetTargetReduction(0.9); d.Update(); return d.GetOutput()
w, c, r = t(qd, runs=1); out["vtk_quadric_decimation_raw_10pct"] = (w, c, r.GetNumberOfPolys())
print(json.dumps(out, indent=1))
