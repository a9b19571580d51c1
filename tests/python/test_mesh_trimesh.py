"""trimesh reads the mesh stage's PLY, STL, OBJ and GLB and agrees on watertightness and volume.

Runs the `export_analytic` example of surgforge-mesh (sphere and torus, smoothed and decimated
with the default parameters) into a temporary directory, then loads each file with trimesh 5.2.4.
GLB positions are in metres (glTF's unit), so its volume is compared in m³ × 1e9.
"""
import json
import os
import subprocess
from pathlib import Path

import pytest

trimesh = pytest.importorskip("trimesh")

ROOT = Path(__file__).resolve().parents[2]
REL = 1e-4


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("mesh_export")
    cargo = os.environ.get("CARGO", "cargo")
    subprocess.run(
        [cargo, "run", "-q", "--release", "-p", "surgforge-mesh", "--example", "export_analytic", "--", str(out)],
        cwd=ROOT,
        check=True,
    )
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
