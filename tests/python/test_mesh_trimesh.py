"""trimesh reads the mesh stage's PLY, STL, OBJ and GLB and agrees on watertightness and volume.

Runs the `export_analytic` example of surgforge-mesh (sphere and torus, smoothed and decimated
with the default parameters), built in the dev profile (dependencies optimised there; no second
release build in CI), into a temporary directory, then loads each file with trimesh 5.2.4.
GLB positions are in metres (glTF's unit), so its volume is compared in m³ × 1e9.
"""
import json
import subprocess
from pathlib import Path

import pytest
from conftest import cargo_built

trimesh = pytest.importorskip("trimesh")

REL = 1e-4


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("mesh_export")
    exe = cargo_built("surgforge-mesh", "export_analytic", example=True)
    subprocess.run([exe, str(out)], check=True)
    summary = json.loads((out / "meshes.json").read_text())
    return out, summary


def _load(path: Path):
    if path.suffix == ".glb":
        return trimesh.load(str(path), force="mesh")
    return trimesh.load(str(path))


@pytest.mark.parametrize("name", ["sphere", "torus"])
@pytest.mark.parametrize("ext", ["ply", "stl", "obj", "glb"])
def test_trimesh_agrees(exported, name, ext):
    out, summary = exported
    ours = summary[name]
    assert ours["watertight"] is True
    mesh = _load(out / ours["files"][ext])
    assert mesh.is_watertight, f"{name}.{ext} is not watertight for trimesh"
    assert mesh.is_winding_consistent
    volume = mesh.volume * (1e9 if ext == "glb" else 1.0)
    expected = ours["volume_mm3"]
    assert volume > 0, f"{name}.{ext}: trimesh sees inward normals"
    assert abs(volume - expected) <= REL * abs(expected), f"{name}.{ext}: {volume} vs {expected}"
    if ext != "stl":
        assert len(mesh.faces) == ours["triangles"]
    expected_euler = 2 - 2 * ours["genus"]
    assert mesh.euler_number == expected_euler


def test_ply_header_is_binary_little_endian(exported):
    out, summary = exported
    head = (out / summary["sphere"]["files"]["ply"]).read_bytes()[:400]
    assert head.startswith(b"ply\nformat binary_little_endian 1.0\n")
    assert b"property list uchar uint vertex_indices" in head


@pytest.fixture(scope="module")
def written_by_trimesh(tmp_path_factory):
    """An icosphere and a torus written by trimesh in each format (PLY binary and ASCII)."""
    out = tmp_path_factory.mktemp("trimesh_export")
    shapes = {
        "sphere": trimesh.creation.icosphere(subdivisions=3, radius=10.0),
        "torus": trimesh.creation.torus(major_radius=14.0, minor_radius=6.0),
    }
    files = {}
    for name, mesh in shapes.items():
        assert mesh.is_watertight
        for ext, kwargs in [("ply", {}), ("ascii.ply", {"encoding": "ascii"}), ("stl", {}), ("obj", {}), ("glb", {})]:
            path = out / f"{name}.{ext}"
            data = mesh.export(file_type=ext.split(".")[-1], **kwargs)
            path.write_bytes(data.encode() if isinstance(data, str) else data)
            files[path] = mesh
    return files


def test_our_reader_agrees_with_trimesh(written_by_trimesh):
    exe = cargo_built("surgforge-mesh", "mesh_inspect", example=True)
    r = subprocess.run([exe, *map(str, written_by_trimesh)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ours = json.loads(r.stdout)
    for path, mesh in written_by_trimesh.items():
        info = ours[str(path)]
        # GLB is in metres for glTF, and our reader turns metres into millimetres.
        scale = 1e3 if path.suffix == ".glb" else 1.0
        assert info["watertight"] and info["manifold"], f"{path.name}: {info}"
        assert info["triangles"] == len(mesh.faces), path.name
        assert info["genus"] == mesh_genus(mesh), path.name
        volume_mm3 = info["volume_ml"] * 1e3
        assert abs(volume_mm3 - mesh.volume * scale**3) <= REL * mesh.volume * scale**3, path.name
        lo, hi = info["bounds"]
        assert max(abs(a - b * scale) for a, b in zip(lo + hi, [*mesh.bounds[0], *mesh.bounds[1]])) < 1e-4 * scale


def mesh_genus(mesh):
    return (2 - mesh.euler_number) // 2


def _fmt_number(x, k):
    """The number forms other writers use: exponent, explicit plus with a bare trailing point, short."""
    x = float(x)
    return ["%e" % x, ("+%r" % x) if x >= 0 else "%r" % x, "%.9g" % x][k % 3]


@pytest.fixture(scope="module")
def written_by_other_tools(tmp_path_factory):
    """What 3D Slicer, CAD tools and Windows editors write: ASCII STL (one and several solids), PLY with
    comments, obj_info and extra elements, OBJ with every number form, negative indices, CRLF and
    statements we do not use, and UTF-16 text. Each with the text trimesh reads for reference."""
    out = tmp_path_factory.mktemp("other_tools")
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    torus = trimesh.creation.torus(major_radius=14.0, minor_radius=6.0)
    moved = torus.copy()
    moved.apply_translation([60.0, 0.0, 0.0])
    files = {}
    stl = trimesh.exchange.stl.export_stl_ascii(sphere)
    files["slicer.stl"] = stl
    files["parts.stl"] = stl + "\n" + trimesh.exchange.stl.export_stl_ascii(moved).upper()
    v, f = torus.vertices, torus.faces
    header = ["ply", "format ascii 1.0", "comment written by hand", "obj_info a torus", f"element vertex {len(v)}",
              "property float x", "property float y", "property float z", "property uchar intensity",
              f"element face {len(f)}", "property list uchar int vertex_indices", "element edge 2",
              "property int vertex1", "property int vertex2", "comment last words", "end_header"]
    body = [" ".join(_fmt_number(c, i) for c in p) + " 7" for i, p in enumerate(v)]
    files["extra.ply"] = "\n".join(header + body + ["3 %d %d %d" % tuple(t) for t in f] + ["0 1", "1 2"]) + "\n"
    lines = ["# exported", "mtllib scene.mtl", "o torus", "g part", "s 1", "usemtl tissue"]
    lines += ["v " + " ".join(_fmt_number(c, i) for c in p) for i, p in enumerate(v)]
    lines += ["vt .5 .5", "vn 0 0 +1."]
    n = len(v)
    lines += ["f " + " ".join(f"{int(a) - n}/1/1" for a in t) for t in f]  # negative (relative) indices
    lines += ["l 1 2", "p 3"]
    files["forms.obj"] = "\r\n".join(lines) + "\r\n"
    written = {}
    for name, text in files.items():
        path = out / name
        path.write_bytes(text.encode())
        written[path] = path
    for name in ["forms.obj", "slicer.stl"]:
        path = out / name.replace(".", "-utf16.")
        path.write_bytes(("\ufeff" + files[name]).encode("utf-16-le"))
        written[path] = out / name  # trimesh reads the UTF-8 text
    return written


def test_other_tools_files_agree_with_trimesh(written_by_other_tools):
    exe = cargo_built("surgforge-mesh", "mesh_inspect", example=True)
    r = subprocess.run([exe, *map(str, written_by_other_tools)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ours = json.loads(r.stdout)
    for path, reference in written_by_other_tools.items():
        mesh = trimesh.load(str(reference), force="mesh")
        info = ours[str(path)]
        assert info["triangles"] == len(mesh.faces), path.name
        assert info["vertices"] == len(mesh.vertices), path.name
        assert info["watertight"] and info["manifold"], f"{path.name}: {info}"
        assert info["components"] == len(mesh.split(only_watertight=False)), path.name
        assert abs(info["volume_ml"] * 1e3 - mesh.volume) <= REL * mesh.volume, path.name
        lo, hi = info["bounds"]
        assert max(abs(a - b) for a, b in zip(lo + hi, [*mesh.bounds[0], *mesh.bounds[1]])) < 1e-5, path.name
