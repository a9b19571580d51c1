"""The ct stage's canonical volumes, opened with nibabel: RAS+ orientation, the world position of every
voxel kept, labels preserved, and the record agreeing with what nibabel sees."""

import json

import nibabel as nib
import numpy as np
import pytest

from conftest import CASES, REPO


@pytest.mark.parametrize("case", CASES)
def test_canonical_ct_is_ras_and_world_positions_are_kept(built, case):
    src = nib.load(REPO / "sample-data/kits23" / case / "imaging.nii.gz")
    out = nib.load(built / "build/sample/work" / case / "ct/ct.nii.gz")
    assert nib.aff2axcodes(out.affine) == ("R", "A", "S")
    # nibabel's own reorientation to RAS must give the same voxels and affine.
    ref = nib.as_closest_canonical(src)
    np.testing.assert_allclose(out.affine, ref.affine, atol=1e-4)
    a = np.asanyarray(out.dataobj)
    b = np.asanyarray(ref.dataobj)
    assert a.dtype == np.int16
    lo, hi = (-1000, 2000) if case == "case_00003" else (-1024, 3071)
    np.testing.assert_array_equal(a, np.clip(b, lo, hi))
    assert out.header["qform_code"] == 1 and out.header["sform_code"] == 1
    np.testing.assert_allclose(out.get_qform(), out.get_sform(), atol=1e-4)


@pytest.mark.parametrize("case", CASES)
def test_labels_follow_the_ct_and_record_counts_match(built, case):
    seg = nib.load(REPO / "sample-data/kits23" / case / "segmentation.nii.gz")
    out = nib.load(built / "build/sample/work" / case / "ct/labels.nii.gz")
    ref = nib.as_closest_canonical(seg)
    np.testing.assert_array_equal(np.asanyarray(out.dataobj), np.asanyarray(ref.dataobj))
    record = json.loads((built / "build/sample/work" / case / "ct/record.json").read_text())
    labels = np.asanyarray(out.dataobj)
    voxel_ml = abs(np.linalg.det(out.affine[:3, :3])) / 1000.0
    for value, entry in record["metrics"]["labels"].items():
        count = int((labels == int(value)).sum())
        assert entry["voxels"] == count
        assert entry["volume_ml"] == pytest.approx(count * voxel_ml, rel=1e-9)
    assert record["metrics"]["labels"]["1"]["name"] == "kidney"
    assert record["metrics"]["shape"] == list(labels.shape)


def test_segment_writes_what_the_name_says(pipeline_bin, tmp_path):
    """`pipeline segment --out` gzips a .nii.gz, writes a .nii raw (nibabel opens both, same labels)
    and refuses any other name without leaving a file."""
    import subprocess

    ct = REPO / "sample-data/kits23/case_00001/imaging.nii.gz"
    model = REPO / "sample-data/models/phantom-v2"
    outs = {}
    for name in ["pred.nii.gz", "pred.nii"]:
        out = tmp_path / name
        r = subprocess.run([pipeline_bin, "segment", "--ct", ct, "--model", model, "--out", out], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
        assert (out.read_bytes()[:2] == b"\x1f\x8b") == name.endswith(".gz")
        img = nib.load(out)
        outs[name] = np.asarray(img.dataobj)
    assert np.array_equal(outs["pred.nii.gz"], outs["pred.nii"]) and outs["pred.nii"].max() >= 1
    bad = tmp_path / "pred.bin"
    r = subprocess.run([pipeline_bin, "segment", "--ct", ct, "--model", model, "--out", bad], capture_output=True, text=True)
    assert r.returncode != 0 and ".nii or .nii.gz" in r.stderr, r.stderr
    assert not bad.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["pred.nii", "pred.nii.gz"]
