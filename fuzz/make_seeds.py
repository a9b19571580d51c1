"""Writes the fuzz targets' seed corpora into fuzz/seeds/<target>/ (committed; scripts/fuzz reads
them beside the growing corpus in fuzz/corpus/<target>/). Run with the test venv:
    .venv/bin/python fuzz/make_seeds.py
Everything is made by the tools users have (gzip, pydicom, rosbags, mcap, trimesh, nibabel), small;
the `found-*` files are inputs that fuzzing found, kept as regression seeds."""

import gzip
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEEDS = ROOT / "fuzz" / "seeds"
sys.path.insert(0, str(ROOT / "tests" / "python"))


def put(target, name, data: bytes):
    d = SEEDS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)


def nifti_bytes(compress: bool, dtype=np.int16, shape=(6, 5, 4)):
    import nibabel as nib

    data = (np.arange(np.prod(shape)) % 97 - 40).reshape(shape).astype(dtype)
    img = nib.Nifti1Image(data, np.diag([0.8, 0.9, 2.5, 1.0]))
    with tempfile.TemporaryDirectory() as t:
        p = Path(t) / ("x.nii.gz" if compress else "x.nii")
        nib.save(img, str(p))
        return p.read_bytes()


def main():
    # Remade from scratch, except the inputs fuzzing found (`found-*`): they are kept as they are.
    for f in SEEDS.glob("*/*"):
        if f.is_file() and not f.name.startswith("found-"):
            f.unlink()
    # inflate: gzip members of several kinds (stored, fixed, dynamic Huffman; empty).
    put("inflate", "empty.gz", gzip.compress(b"", mtime=0))
    put("inflate", "text-9.gz", gzip.compress(b"surgforge " * 200 + bytes(range(256)), compresslevel=9, mtime=0))
    put("inflate", "stored-0.gz", gzip.compress(bytes(range(256)) * 3, compresslevel=0, mtime=0))
    put("inflate", "nifti-1.gz", gzip.compress(nifti_bytes(False), compresslevel=1, mtime=0))
    # nifti: plain and gzipped images (the header target reads their first bytes).
    for target in ["nifti_header", "nifti_image"]:
        put(target, "int16.nii", nifti_bytes(False))
        put(target, "uint8.nii", nifti_bytes(False, np.uint8))
        put(target, "float32.nii.gz", nifti_bytes(True, np.float32))
    # dicom: a Part 10 slice, the bare implicit and explicit VR data sets old scanners wrote.
    from test_ct_dicom import write_bare, write_series, known_volume  # noqa: E402

    vol = known_volume((8, 6, 1))
    with tempfile.TemporaryDirectory() as t:
        t = Path(t)
        write_series(t / "p10", vol, np.eye(3), (0.7, 0.8, 2.5), (0, 0, 0))
        put("dicom", "part10.dcm", next((t / "p10").iterdir()).read_bytes())
        write_bare(t / "implicit", vol, 0, "1.2.3", implicit=True)
        write_bare(t / "explicit", vol, 0, "1.2.3", implicit=False)
        write_bare(t / "nopos", vol, 0, "1.2.3", position=False, orientation=False)
        for name in ["implicit", "explicit", "nopos"]:
            put("dicom", f"{name}.dcm", (t / name).read_bytes())
    # bags: the rosbags-written recordings the demos tests use (ROS 1 plain/lz4/bz2, MCAP plain/zstd/lz4).
    from mcap.writer import CompressionType  # noqa: E402
    from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
    from rosbags.typesys import Stores, get_typestore  # noqa: E402
    from test_demos_rosbags import messages, write_mcap, write_ros1  # noqa: E402

    with tempfile.TemporaryDirectory() as t:
        t = Path(t)
        for name, fmt in [("plain", None), ("lz4", Ros1Writer.CompressionFormat.LZ4), ("bz2", Ros1Writer.CompressionFormat.BZ2)]:
            put("ros1", f"{name}.bag", write_ros1(t / f"{name}.bag", fmt).read_bytes())
        for name, c in [("plain", CompressionType.NONE), ("zstd", CompressionType.ZSTD), ("lz4", CompressionType.LZ4)]:
            put("mcap", f"{name}.mcap", write_mcap(t / f"{name}.mcap", c).read_bytes())
    # cdr: one message of each kind the decoder knows; the first byte picks kind (index in
    # MsgKind::ALL) and format (bit 7: ROS 1).
    kinds = ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage",
             "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
             "sensor_msgs/msg/JointState", "sensor_msgs/msg/Joy", "std_msgs/msg/Bool", "std_msgs/msg/Float64"]
    for ros1, store in [(False, Stores.ROS2_HUMBLE), (True, Stores.ROS1_NOETIC)]:
        ts = get_typestore(store)
        seen = set()
        for _, ty, _, msg in messages(ts, ros1=ros1):
            if ty in seen:
                continue
            seen.add(ty)
            body = ts.serialize_ros1(msg, ty) if ros1 else ts.serialize_cdr(msg, ty)
            pick = kinds.index(ty) | (0x80 if ros1 else 0)
            put("cdr", f"{'ros1' if ros1 else 'cdr'}-{ty.split('/')[-1]}", bytes([pick]) + bytes(body))
    # mesh: the first byte picks the format (MeshFormat::ALL: ply, obj, stl, glb).
    import trimesh  # noqa: E402

    m = trimesh.creation.icosphere(subdivisions=0, radius=10.0)
    for i, (ext, kw) in enumerate([("ply", {}), ("obj", {}), ("stl", {}), ("glb", {})]):
        data = m.export(file_type=ext, **kw)
        put("mesh", f"{ext}", bytes([i]) + (data.encode() if isinstance(data, str) else data))
    put("mesh", "ascii.ply", bytes([0]) + m.export(file_type="ply", encoding="ascii"))
    put("mesh", "ascii.stl", bytes([2]) + trimesh.exchange.stl.export_stl_ascii(m).encode())
    # mat: the study-layout files scipy.io.savemat wrote for the guidance tests.
    for name in ["study_plain.mat", "study_compressed.mat"]:
        put("mat", name, (ROOT / "stages/guidance/tests/data" / name).read_bytes())
    # manifest: the shipped manifests.
    for name in ["sample.toml", "kits23.toml"]:
        put("manifest", name, (ROOT / "manifests" / name).read_bytes())
    total = sum(f.stat().st_size for f in SEEDS.rglob("*") if f.is_file())
    print(f"seeds written under {SEEDS}: {sum(1 for f in SEEDS.rglob('*') if f.is_file())} files, {total} bytes")


if __name__ == "__main__":
    main()
