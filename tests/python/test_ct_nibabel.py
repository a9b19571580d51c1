"""Our NIfTI reader against nibabel: files written by nibabel and SimpleITK in every datatype, both byte
orders, NIfTI-1 and -2, single files and .hdr/.img pairs, with scaling and every qform/sform combination.
For each, `ct_inspect`'s report must give nibabel's shape, affine (to 1e-5), scaling, codes and the sum of
the finite scaled voxels, and `--hu-nifti` the HU volume that nibabel's values round to."""

import gzip
import json
import math
import subprocess

import nibabel as nib
import numpy as np
import pytest

from conftest import cargo_built

DTYPES = ["uint8", "int8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "float32", "float64"]


@pytest.fixture(scope="session")
def ct_inspect():
    return cargo_built("surgforge-ct", "ct_inspect", example=True)


def rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def affine(rot=np.eye(3), zooms=(0.8, 0.9, 2.5), offset=(-100.0, 20.0, 33.0), flip_k=False):
    a = np.eye(4)
    z = np.array(zooms, dtype=float)
    if flip_k:
        z[2] = -z[2]
    a[:3, :3] = rot @ np.diag(z)
    a[:3, 3] = offset
    return a


LPS = affine(np.diag([-1.0, -1.0, 1.0]))
OBLIQUE = affine(rotation(0.2, -0.3, 0.5), offset=(10.0, -5.5, 7.25))
LEFT = affine(rotation(0.1, 0.0, -0.4), flip_k=True)
KITS19 = np.array([[0, 0, -0.78, 0], [0, -0.78, 0, 0], [-5.0, 0, 0, 0], [0, 0, 0, 1]])


def volume(dtype, shape=(5, 4, 3), seed=0):
    rng = np.random.default_rng(seed)
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return rng.normal(0, 300, shape).astype(dt)
    lo = max(np.iinfo(dt).min, -1000)
    hi = min(np.iinfo(dt).max, 3000)
    return rng.integers(lo, hi, shape).astype(dt)


def patch_header(path, version=1, **fields):
    """Sets header fields in a written file (gzipped or not) without nibabel recomputing anything."""
    raw = path.read_bytes()
    gz = raw[:2] == b"\x1f\x8b"
    data = bytearray(gzip.decompress(raw) if gz else raw)
    klass = nib.Nifti1Header if version == 1 else nib.Nifti2Header
    size = 348 if version == 1 else 540
    hdr = klass.from_fileobj(__import__("io").BytesIO(bytes(data[:size])), check=False)
    for k, v in fields.items():
        hdr._structarr[k] = v
    data[:size] = hdr.binaryblock
    path.write_bytes(gzip.compress(bytes(data), mtime=0) if gz else bytes(data))


def save(img, path):
    nib.save(img, str(path))
    return path


def make_cases(d):
    """(name, path) of every file to compare."""
    cases = []
    for dt in DTYPES:
        for endian in "<>":
            hdr = nib.Nifti1Header(endianness=endian)
            img = nib.Nifti1Image(volume(dt), LPS, header=hdr, dtype=dt)
            p = save(img, d / f"{dt}{'be' if endian == '>' else 'le'}.nii.gz")
            cases.append((p.name, p))
    # Scaling as nibabel writes it (float data into int16), and set by hand: slope 0 and NaN mean none.
    img = nib.Nifti1Image(volume("float64") * 3.7 + 11.0, LPS, dtype=np.int16)
    cases.append(("autoscaled", save(img, d / "autoscaled.nii")))
    for name, slope, inter in [("slope", 2.5, -1024.0), ("slope0", 0.0, 7.0), ("slopenan", np.nan, 7.0), ("inter", 1.0, -5.0)]:
        p = save(nib.Nifti1Image(volume("int16"), LPS, dtype=np.int16), d / f"{name}.nii.gz")
        patch_header(p, scl_slope=slope, scl_inter=inter)
        cases.append((name, p))
    # Geometry: qform only (sform code 0 with junk rows), sform only, both disagreeing, invalid codes,
    # neither (the base affine), oblique and left-handed qforms.
    def geom(name, qform, qcode, sform, scode, junk_sform=False, **extra):
        img = nib.Nifti1Image(volume("int16"), None, dtype=np.int16)
        img.header.set_qform(qform, code=1)
        img.header.set_sform(sform, code=1)
        p = save(img, d / f"{name}.nii.gz")
        fields = {"qform_code": qcode, "sform_code": scode, **extra}
        if junk_sform:
            fields.update(srow_x=[9, 9, 9, 9], srow_y=[8, 8, 8, 8], srow_z=[7, 7, 7, 7])
        patch_header(p, **fields)
        cases.append((name, p))

    geom("qform_only", OBLIQUE, 1, OBLIQUE, 0, junk_sform=True)
    geom("sform_only", LPS, 0, OBLIQUE, 2)
    geom("disagree", LEFT, 1, OBLIQUE, 1)
    geom("left_qform", LEFT, 1, LEFT, 0)
    geom("oblique_sform", LPS, 1, OBLIQUE, 4)
    geom("bad_sform_code", LEFT, 1, OBLIQUE, 9)
    geom("neither", LEFT, 0, OBLIQUE, 0)
    geom("qfac_zero", LEFT, 1, LEFT, 0, pixdim=[0, 0.8, 0.9, 2.5, 1, 1, 1, 1])
    geom("kits19", KITS19, 0, KITS19, 1)
    # NIfTI-2, both byte orders; pairs (.hdr/.img, gzipped too); extensions; singleton time; NaNs.
    for endian in "<>":
        img = nib.Nifti2Image(volume("float32"), OBLIQUE, header=nib.Nifti2Header(endianness=endian))
        p = save(img, d / f"nifti2{'be' if endian == '>' else 'le'}.nii")
        cases.append((p.name, p))
    cases.append(("nifti2gz", save(nib.Nifti2Image(volume("int16"), LEFT), d / "n2.nii.gz")))
    pair = nib.Nifti1Pair(volume("int16"), OBLIQUE)
    cases.append(("pair_hdr", save(pair, d / "pair.hdr")))
    cases.append(("pair_img", d / "pair.img"))
    cases.append(("pair_gz", save(nib.Nifti1Pair(volume("uint16"), LEFT), d / "pairgz.img.gz")))
    cases.append(("pair2", save(nib.Nifti2Pair(volume("float64"), LPS), d / "pair2.hdr")))
    img = nib.Nifti1Image(volume("int16"), LPS)
    img.header.extensions.append(nib.nifti1.Nifti1Extension("comment", b"a comment that takes some room" * 3))
    cases.append(("extension", save(img, d / "ext.nii.gz")))
    cases.append(("time1", save(nib.Nifti1Image(volume("int16", shape=(5, 4, 3, 1)), LPS), d / "t1.nii.gz")))
    nan = volume("float32")
    nan[0, 0, 0] = np.nan
    nan[1, 2, 0] = np.inf
    cases.append(("nan", save(nib.Nifti1Image(nan, LPS), d / "nan.nii")))
    # Several gzip members.
    raw = gzip.decompress((d / "int16le.nii.gz").read_bytes())
    (d / "members.nii.gz").write_bytes(b"".join(gzip.compress(raw[i : i + 97]) for i in range(0, len(raw), 97)))
    cases.append(("members", d / "members.nii.gz"))
    # SimpleITK's writer: its own qform/sform choices, LPS direction cosines converted to RAS.
    import SimpleITK as sitk

    for n, (pixel, dt) in enumerate([(sitk.sitkInt16, "int16"), (sitk.sitkFloat32, "float32"), (sitk.sitkUInt8, "uint8")]):
        im = sitk.GetImageFromArray(volume(dt, shape=(3, 4, 5), seed=n))  # (z, y, x) → x=5, y=4, z=3
        im = sitk.Cast(im, pixel)
        im.SetSpacing((0.7, 0.8, 2.0))
        im.SetOrigin((-12.5, 40.0, 3.0))
        im.SetDirection(tuple(rotation(0.1 * n, 0.2, -0.3).flatten()))
        p = d / f"sitk_{dt}.nii.gz"
        sitk.WriteImage(im, str(p))
        cases.append((p.name, p))
    return cases


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return make_cases(tmp_path_factory.mktemp("nifti"))


def inspect(ct_inspect, path, hu_out=None):
    args = [ct_inspect, path] + (["--hu-nifti", hu_out] if hu_out else [])
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def round_half_away(x):
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def test_every_case_agrees_with_nibabel(ct_inspect, cases, tmp_path):
    assert len(cases) > 45
    for name, path in cases:
        img = nib.load(str(path))
        hu_out = tmp_path / f"{name}.hu.nii"
        ours = inspect(ct_inspect, path, hu_out)
        assert ours["shape"] == list(img.shape), name
        np.testing.assert_allclose(np.array(ours["affine"]), img.affine, atol=1e-5, err_msg=name)
        assert ours["datatype"] == str(img.get_data_dtype().newbyteorder("=")), name
        assert ours["sform_code"] == int(img.header["sform_code"]), name
        assert ours["qform_code"] == int(img.header["qform_code"]), name
        # nibabel moves the scaling into dataobj on load and blanks img.header's: read the stored header.
        with nib.openers.ImageOpener((img.file_map.get("header") or img.file_map["image"]).filename) as f:
            stored = type(img.header).from_fileobj(f)
        slope, inter = stored.get_slope_inter()
        assert ours["scl_slope"] == (None if slope is None else pytest.approx(slope)), name
        assert ours["scl_inter"] == (None if inter is None else pytest.approx(inter)), name
        data = img.get_fdata(dtype=np.float64)
        finite = data[np.isfinite(data)]
        v = ours["values"]
        assert v["finite"] == finite.size and v["nan"] == int(np.isnan(data).sum()), name
        assert v["sum"] == pytest.approx(float(finite.sum(dtype=np.float64)), rel=1e-10, abs=1e-6), name
        assert v["min"] == pytest.approx(float(finite.min())), name
        assert v["max"] == pytest.approx(float(finite.max())), name
        # The HU volume: nibabel's values rounded (half away from zero), clamped, NaN as -1024.
        hu = np.asanyarray(nib.load(str(hu_out)).dataobj)
        want = np.where(np.isnan(data), -1024, np.clip(round_half_away(np.nan_to_num(data, posinf=1e9, neginf=-1e9)), -32768, 32767))
        np.testing.assert_array_equal(hu, want.reshape(hu.shape), err_msg=name)


def test_byte_orders_really_differ(cases):
    paths = dict(cases)
    le = gzip.decompress(paths["int16le.nii.gz"].read_bytes())[:4]
    be = gzip.decompress(paths["int16be.nii.gz"].read_bytes())[:4]
    assert le == (348).to_bytes(4, "little") and be == (348).to_bytes(4, "big")
    assert paths["nifti2be.nii"].read_bytes()[:4] == (540).to_bytes(4, "big")


def test_kits19_layout_reorients_by_its_affine(ct_inspect, cases):
    # KiTS19 stores the axial axis first with an affine that says so: aff2axcodes gives I, P, L.
    ours = inspect(ct_inspect, dict(cases)["kits19"])
    assert ours["axcodes"] == "".join(nib.aff2axcodes(KITS19)) == "IPL"


BROKEN = [
    ("empty.nii", b"", "file is empty"),
    ("plain.nii.gz", b"not gzip at all", "named .gz but is not gzip data"),
    ("junk.nii", b"\x00" * 400, "sizeof_hdr is 0"),
]


@pytest.mark.parametrize("name,content,message", BROKEN)
def test_broken_files_give_one_line(ct_inspect, tmp_path, name, content, message):
    p = tmp_path / name
    p.write_bytes(content)
    r = subprocess.run([ct_inspect, p], capture_output=True, text=True)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(str(p)) and message in lines[0], r.stderr
