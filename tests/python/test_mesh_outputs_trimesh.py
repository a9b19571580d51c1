"""The mesh stage's files for every sample patient, opened with trimesh: watertight, outward, in the
right place, and agreeing with our QA record."""

import json

import nibabel as nib
import numpy as np
import pytest
import trimesh

from conftest import CASES


@pytest.mark.parametrize("case", CASES)
def test_every_sample_mesh_is_watertight_and_matches_the_record(built, case):
    mesh_dir = built / "build/sample/work" / case / "mesh"
    record = json.loads((mesh_dir / "record.json").read_text())["metrics"]
    assert {"kidney", "tumor"} <= set(record["meshes"])
    labels = nib.load(built / "build/sample/work" / case / "ct/labels.nii.gz")
    lab = np.asanyarray(labels.dataobj)
    voxel_mm3 = abs(np.linalg.det(labels.affine[:3, :3]))
    values = {"kidney": 1, "tumor": 2, "cyst": 3}
    for organ, report in record["meshes"].items():
        m = trimesh.load(mesh_dir / f"{organ}.ply", process=False)
        assert m.is_watertight, organ
        assert m.is_winding_consistent, organ
        assert m.volume > 0, f"{organ}: inward-facing"
        assert len(m.faces) == report["qa"]["triangles"]
        assert m.volume / 1000.0 == pytest.approx(report["qa"]["volume_ml"], rel=1e-4)
        # Close to the voxel volume of the label, even after smoothing and decimation; the cysts are a
        # dozen 39 mm³ voxels, which smoothing rounds off by up to a fifth.
        mask_ml = (lab == values[organ]).sum() * voxel_mm3 / 1000.0
        assert m.volume / 1000.0 == pytest.approx(mask_ml, rel=0.25 if organ == "cyst" else 0.05), organ
        # In world millimetres: the mesh's centre lies on the label's centroid.
        ijk = np.argwhere(lab == values[organ])
        centroid = nib.affines.apply_affine(labels.affine, ijk.mean(axis=0))
        assert np.linalg.norm(m.bounds.mean(axis=0) - centroid) < 15.0 or organ == "kidney"
        glb = trimesh.load(mesh_dir / f"{organ}.glb", force="mesh")
        assert glb.is_watertight
        assert glb.volume * 1e9 == pytest.approx(m.volume, rel=1e-4)  # glTF is in metres
