"""Our DICOM series reader against dcm2niix (Debian package) and against the volume a series was made
from: pydicom's bundled CT slices and oblique series written here with pydicom, compared in world space
(both NIfTIs brought to the closest canonical orientation by nibabel). Irregular folders must give one
clear line each."""

import json
import shutil
import subprocess

import nibabel as nib
import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file
from pydicom.dataset import FileDataset, FileMetaDataset
from pydicom.uid import ExplicitVRLittleEndian, generate_uid

from conftest import cargo_built
from test_ct_nibabel import rotation

DCM2NIIX = shutil.which("dcm2niix")
needs_dcm2niix = pytest.mark.skipif(DCM2NIIX is None, reason="dcm2niix is not installed (apt-get install dcm2niix)")


@pytest.fixture(scope="session")
def ct_inspect():
    return cargo_built("surgforge-ct", "ct_inspect", example=True)


def ours(ct_inspect, folder, out):
    r = subprocess.run([ct_inspect, folder, "--hu-nifti", out], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def failure(ct_inspect, folder):
    r = subprocess.run([ct_inspect, folder], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(str(folder)), r.stderr
    return lines[0]


def dcm2niix(folder, out_dir):
    out_dir.mkdir()
    r = subprocess.run([DCM2NIIX, "-z", "n", "-b", "n", "-f", "vol", "-o", out_dir, folder], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    files = sorted(out_dir.glob("*.nii"))
    assert len(files) == 1, (files, r.stdout)
    return files[0]


def canonical(path):
    img = nib.as_closest_canonical(nib.load(str(path)))
    data = img.get_fdata(dtype=np.float64)
    if data.ndim == 2:
        data = data[:, :, None]
    return data, img.affine


def assert_same_world(a_path, b_path, atol=1e-4):
    a, a_aff = canonical(a_path)
    b, b_aff = canonical(b_path)
    assert a.shape == b.shape
    np.testing.assert_allclose(a_aff, b_aff, atol=atol)
    np.testing.assert_array_equal(a, b)


def write_series(folder, vol, rot, spacing, origin, slope=1.0, intercept=-1024.0, uid=None, positions=None, names=None):
    """Writes `vol` (x=columns, y=rows, z=slices, stored values) as CT slices. `rot`'s columns are the LPS
    directions of the column index, the row index and the slice normal."""
    folder.mkdir(parents=True, exist_ok=True)
    uid = uid or generate_uid()
    study = generate_uid()
    nx, ny, nz = vol.shape
    rng = np.random.default_rng(7)
    order = rng.permutation(nz)  # file names and InstanceNumbers shuffled: only positions may order slices
    for n, k in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.2"
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(None, {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID = meta.MediaStorageSOPClassUID
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = "CT"
        ds.PatientID = "surgforge"
        ds.StudyInstanceUID = study
        ds.SeriesInstanceUID = uid
        ds.SeriesNumber = 1
        ds.SeriesDescription = "synthetic"
        ds.InstanceNumber = int(n + 1)
        pos = positions[k] if positions is not None else np.asarray(origin) + rot[:, 2] * spacing[2] * k
        ds.ImagePositionPatient = [f"{v:.6f}" for v in pos]
        ds.ImageOrientationPatient = [f"{v:.8f}" for v in np.concatenate([rot[:, 0], rot[:, 1]])]
        ds.PixelSpacing = [f"{spacing[1]:g}", f"{spacing[0]:g}"]  # (between rows, between columns)
        ds.SliceThickness = f"{spacing[2]:g}"
        ds.RescaleSlope = f"{slope:g}"
        ds.RescaleIntercept = f"{intercept:g}"
        ds.Rows, ds.Columns = ny, nx
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1
        ds.PixelData = np.ascontiguousarray(vol[:, :, k].T.astype("<i2")).tobytes()  # rows of columns
        name = names[k] if names is not None else f"IM{n:04d}"
        ds.save_as(folder / name, enforce_file_format=True)
    return uid


def known_volume(shape=(20, 16, 12)):
    rng = np.random.default_rng(3)
    return rng.integers(0, 2000, shape).astype(np.int16)


OBLIQUE = rotation(0.15, -0.1, 0.3)


def test_made_series_matches_its_volume_and_dcm2niix(ct_inspect, tmp_path):
    vol = known_volume()
    spacing = (0.7, 0.8, 2.5)
    origin = (-120.0, -80.5, 33.0)
    write_series(tmp_path / "dcm", vol, OBLIQUE, spacing, origin)
    report = ours(ct_inspect, tmp_path / "dcm", tmp_path / "ours.nii")
    assert report["shape"] == list(vol.shape)
    lps = np.eye(4)
    lps[:3, :3] = OBLIQUE @ np.diag(spacing)
    lps[:3, 3] = origin
    ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ lps
    np.testing.assert_allclose(np.array(report["affine"]), ras, atol=1e-5)
    got = nib.load(str(tmp_path / "ours.nii"))
    np.testing.assert_array_equal(np.asanyarray(got.dataobj), vol.astype(np.int32) - 1024)
    assert report["rescale"] == [[1.0, -1024.0]]
    if DCM2NIIX:
        assert_same_world(tmp_path / "ours.nii", dcm2niix(tmp_path / "dcm", tmp_path / "d2n"))


@needs_dcm2niix
def test_axial_series_with_slope_matches_dcm2niix(ct_inspect, tmp_path):
    vol = known_volume((24, 18, 9))
    write_series(tmp_path / "dcm", vol, np.diag([1.0, 1.0, 1.0]), (0.6, 0.6, 1.25), (-7.2, 3.3, -40.0), slope=2.0, intercept=-1000.0)
    ours(ct_inspect, tmp_path / "dcm", tmp_path / "ours.nii")
    assert_same_world(tmp_path / "ours.nii", dcm2niix(tmp_path / "dcm", tmp_path / "d2n"))


@needs_dcm2niix
def test_pydicom_bundled_ct_slices_match_dcm2niix(ct_inspect, tmp_path):
    ct2 = __import__("pathlib").Path(get_testdata_file("CT_small.dcm")).parent / "dicomdirtests/77654033/CT2"
    # Its four slices leave a 202 mm gap after the first: missing slices, named as such.
    shutil.copytree(ct2, tmp_path / "all")
    assert "missing slices" in failure(ct_inspect, tmp_path / "all")
    # The three contiguous ones form a volume dcm2niix agrees with.
    (tmp_path / "three").mkdir()
    for name in ["17136", "17166", "17196"]:
        shutil.copy(ct2 / name, tmp_path / "three" / name)
    report = ours(ct_inspect, tmp_path / "three", tmp_path / "ours3.nii")
    assert report["shape"] == [16, 16, 3]
    assert_same_world(tmp_path / "ours3.nii", dcm2niix(tmp_path / "three", tmp_path / "d2n3"))
    # A single bundled slice.
    (tmp_path / "one").mkdir()
    shutil.copy(get_testdata_file("CT_small.dcm"), tmp_path / "one" / "CT_small.dcm")
    ours(ct_inspect, tmp_path / "one", tmp_path / "ours1.nii")
    a, a_aff = canonical(tmp_path / "ours1.nii")
    b, b_aff = canonical(dcm2niix(tmp_path / "one", tmp_path / "d2n1"))
    np.testing.assert_array_equal(a, b)
    # In-plane geometry must agree; a single slice's thickness is a convention, so not its third column.
    np.testing.assert_allclose(a_aff[:, [0, 1, 3]], b_aff[:, [0, 1, 3]], atol=1e-3)


def test_irregular_folders_give_one_clear_line(ct_inspect, tmp_path):
    vol = known_volume((8, 6, 6))
    eye = np.eye(3)
    # missing slice
    write_series(tmp_path / "missing", vol, eye, (1, 1, 2), (0, 0, 0), names=[f"k{k}" for k in range(6)])
    (tmp_path / "missing" / "k2").unlink()
    msg = failure(ct_inspect, tmp_path / "missing")
    assert "missing slices: the usual spacing is 2.000 mm" in msg
    # uneven spacing
    pos = [np.array([0, 0, z]) for z in [0, 2, 4, 7, 9, 11]]
    write_series(tmp_path / "uneven", vol, eye, (1, 1, 2), (0, 0, 0), positions=pos)
    assert "uneven slice spacing" in failure(ct_inspect, tmp_path / "uneven")
    # gantry tilt: each slice shifted along y as it steps along z
    pos = [np.array([0, 0.6 * k, 2.0 * k]) for k in range(6)]
    write_series(tmp_path / "tilt", vol, eye, (1, 1, 2), (0, 0, 0), positions=pos)
    assert "gantry tilt" in failure(ct_inspect, tmp_path / "tilt")
    # two series in one folder: both listed; a non-DICOM file is skipped
    a = write_series(tmp_path / "two", vol, eye, (1, 1, 2), (0, 0, 0), names=[f"a{k}" for k in range(6)])
    b = write_series(tmp_path / "two", vol, eye, (1, 1, 2), (0, 0, 50), names=[f"b{k}" for k in range(6)])
    (tmp_path / "two" / "README.txt").write_text("not dicom")
    msg = failure(ct_inspect, tmp_path / "two")
    assert "2 series in one folder, choose one by SeriesInstanceUID" in msg and a in msg and b in msg
    # an empty folder
    (tmp_path / "empty").mkdir()
    assert "no DICOM image slices" in failure(ct_inspect, tmp_path / "empty")


def test_skipped_files_are_counted(ct_inspect, tmp_path):
    write_series(tmp_path / "s", known_volume((4, 4, 3)), np.eye(3), (1, 1, 1), (0, 0, 0))
    (tmp_path / "s" / "notes.txt").write_text("hello")
    report = ours(ct_inspect, tmp_path / "s", tmp_path / "o.nii")
    assert report["skipped_files"] == 1 and len(report["series"]) == 1
    assert pydicom.dcmread(sorted((tmp_path / "s").glob("IM*"))[0]).Modality == "CT"


def write_bare(path, vol, k, uid, implicit=True, position=True, orientation=True, spacing=(0.7, 0.8, 2.5)):
    """One CT slice as old scanners and archives write it: no 128-byte preamble, no "DICM", no file
    meta group, just the data set (implicit VR little endian unless `implicit` is False)."""
    from pydicom.dataset import Dataset

    ds = Dataset()
    ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.2"
    ds.SOPInstanceUID = generate_uid()
    ds.Modality = "CT"
    ds.SeriesInstanceUID = uid
    ds.InstanceNumber = k + 1
    if position:
        ds.ImagePositionPatient = [-30.0, 12.5, -40.0 + spacing[2] * k]
    if orientation:
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
    ds.PixelSpacing = [spacing[1], spacing[0]]
    ds.SliceThickness = spacing[2]
    ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
    nx, ny, _ = vol.shape
    ds.Rows, ds.Columns = ny, nx
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 1
    ds.PixelData = np.ascontiguousarray(vol[:, :, k].T.astype("<i2")).tobytes()
    ds.save_as(path, implicit_vr=implicit, little_endian=True, enforce_file_format=False)
    head = path.read_bytes()[:132]
    assert head[128:132] != b"DICM" and head[:2] == b"\x08\x00"  # really bare


@needs_dcm2niix
@pytest.mark.parametrize("implicit", [True, False])
def test_bare_data_sets_without_preamble_or_meta_match_dcm2niix(ct_inspect, tmp_path, implicit):
    vol = known_volume((20, 16, 6))
    uid = generate_uid()
    (tmp_path / "old").mkdir()
    for k in [3, 0, 5, 1, 4, 2]:
        write_bare(tmp_path / "old" / f"slice{k}", vol, k, uid, implicit=implicit)
    report = ours(ct_inspect, tmp_path / "old", tmp_path / "ours.nii")
    assert report["shape"] == [20, 16, 6]
    syntax = "implicit" if implicit else "explicit"
    assert report["assumptions"] == [f"6 of 6 files have no preamble and no file meta group: read as {syntax} VR little endian"]
    got = nib.load(str(tmp_path / "ours.nii"))
    np.testing.assert_array_equal(np.asanyarray(got.dataobj), vol.astype(np.int32) - 1024)
    assert_same_world(tmp_path / "ours.nii", dcm2niix(tmp_path / "old", tmp_path / "d2n"))


@needs_dcm2niix
def test_one_slice_without_position_or_orientation_is_placed_as_dcm2niix_places_it(ct_inspect, tmp_path):
    vol = known_volume((20, 16, 1))
    (tmp_path / "one").mkdir()
    write_bare(tmp_path / "one" / "ankle.dcm", vol, 0, generate_uid(), position=False, orientation=False)
    report = ours(ct_inspect, tmp_path / "one", tmp_path / "ours.nii")
    said = " | ".join(report["assumptions"])
    assert "no ImagePositionPatient: the slice's centre is assumed at (0, 0, 0) mm" in said, said
    assert "no ImageOrientationPatient: axial slices assumed" in said and "SliceThickness" in said, said
    a, a_aff = canonical(tmp_path / "ours.nii")
    b, b_aff = canonical(dcm2niix(tmp_path / "one", tmp_path / "d2n"))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a_aff, b_aff, atol=1e-4)


def test_slices_without_positions_are_named_or_skipped(ct_inspect, tmp_path):
    vol = known_volume((8, 6, 3))
    uid = generate_uid()
    (tmp_path / "none").mkdir()
    for k in range(3):
        write_bare(tmp_path / "none" / f"s{k}", vol, k, uid, position=False)
    assert "3 image slices and none has ImagePositionPatient: they cannot be ordered" in failure(ct_inspect, tmp_path / "none")
    # Beside a positioned series (a scout or a screen capture without geometry): skipped and counted.
    write_series(tmp_path / "mixed", vol, np.eye(3), (1, 1, 2), (0, 0, 0))
    write_bare(tmp_path / "mixed" / "capture", vol, 0, generate_uid(), position=False)
    report = ours(ct_inspect, tmp_path / "mixed", tmp_path / "m.nii")
    assert report["skipped_files"] == 1 and report["assumptions"] == []
