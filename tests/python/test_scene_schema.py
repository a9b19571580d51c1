"""The scene stage's outputs, opened with the tools users have: scene.json against
schemas/scene.schema.json (jsonschema), the meshes with trimesh, the SOFA scene with an XML parser."""

import json
import subprocess
import xml.etree.ElementTree as ET

import jsonschema
import numpy as np
import pytest
import trimesh

from conftest import REPO, cargo_built

# Component names from SOFA's documentation (sofa-framework/doc, components/*).
SOFA_COMPONENTS = {
    "Node", "RequiredPlugin", "DefaultAnimationLoop", "CollisionPipeline", "BruteForceBroadPhase",
    "BVHNarrowPhase", "MinProximityIntersection", "CollisionResponse", "InteractiveCamera",
    "EulerImplicitSolver", "CGLinearSolver", "MeshOBJLoader", "MeshSTLLoader", "SparseGridTopology",
    "MeshTopology", "MechanicalObject", "UniformMass", "HexahedronFEMForceField", "BoxROI",
    "FixedProjectiveConstraint", "OglModel", "BarycentricMapping", "TriangleCollisionModel",
    "LineCollisionModel", "PointCollisionModel", "SphereCollisionModel", "RigidMapping",
}


@pytest.fixture(scope="module")
def demo():
    return cargo_built("surgforge-scene", "scene_demo", example=True)


@pytest.fixture(scope="module")
def schema():
    s = json.loads((REPO / "schemas/scene.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(s)
    return s


def run_demo(demo, out, *args):
    r = subprocess.run([demo, out, *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout)


def scene_dirs(out):
    base = json.loads((out / "scene.json").read_text())
    return [out] + [out / v["dir"] for v in base["variants"]]


@pytest.mark.parametrize("seed,units", [(1, "mm"), (2, "mm"), (5, "m")])
def test_scene_json_validates_and_matches_the_meshes(demo, schema, tmp_path, seed, units):
    out = tmp_path / "scene"
    metrics = run_demo(demo, out, "--seed", seed, "--variants", 1, "--units", units)
    truth = json.loads((out / "phantom_truth.json").read_text())
    assert metrics["side"] == truth["tumour_side"]
    dirs = scene_dirs(out)
    assert len(dirs) == 2
    for d in dirs:
        rec = json.loads((d / "scene.json").read_text())
        jsonschema.validate(rec, schema, cls=jsonschema.Draft202012Validator)
        assert rec["units"] == units
        assert rec["kidney"]["side"] == truth["tumour_side"]
        # The chosen kidney's centroid is the origin (float32 files: to a micrometre).
        k = trimesh.load(d / "kidney_target.ply", process=False)
        assert k.is_watertight and k.volume > 0
        tol = 1e-3 if units == "mm" else 1e-6
        assert np.linalg.norm(k.center_mass) < tol
        t = trimesh.load(d / "tumor_target.stl")
        assert np.linalg.norm(t.center_mass - rec["tumour"]["centroid"]) < tol * 10
        # The transform maps the recorded CT-world centroid to the origin.
        T = np.array(rec["frame"]["ct_world_to_scene"])
        c = np.append(rec["frame"]["kidney_centroid_ct_mm"], 1.0)
        assert np.allclose(T @ c, [0, 0, 0, 1], atol=1e-9)
        # Unit quaternions; K consistent with the field of view.
        cam = rec["camera"]
        for q in [cam["orientation_xyzw"], rec["tools"]["cauter"]["orientation_xyzw"], rec["tools"]["grasper"]["orientation_xyzw"]]:
            assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        K = np.array(cam["K"])
        assert K[1][1] == pytest.approx(cam["height"] / 2 / np.tan(np.radians(cam["fov_y_deg"]) / 2))
        # The path's pixels run clockwise on screen (v down) from the leftmost one.
        px = np.array(rec["cutting_path"]["pixels"])
        area2 = np.sum(px[:, 0] * np.roll(px[:, 1], -1) - np.roll(px[:, 0], -1) * px[:, 1])
        assert area2 > 0
        assert px[0, 0] == px[:, 0].min()
        assert rec["tools"]["cauter"]["pixel"][0] < cam["width"] / 2 < rec["tools"]["grasper"]["pixel"][0]
        # Every file listed exists.
        for names in rec["files"].values():
            for n in names:
                assert (d / n).is_file(), n


def test_sofa_scene_is_well_formed_and_references_existing_files(demo, tmp_path):
    out = tmp_path / "scene"
    run_demo(demo, out, "--seed", 3, "--variants", 1)
    for d in scene_dirs(out):
        root = ET.parse(d / "scene.scn").getroot()
        assert root.tag == "Node"
        tags = {e.tag for e in root.iter()}
        assert tags <= SOFA_COMPONENTS, tags - SOFA_COMPONENTS
        for needed in ["MeshOBJLoader", "MeshSTLLoader", "SparseGridTopology", "HexahedronFEMForceField",
                       "EulerImplicitSolver", "CGLinearSolver", "UniformMass", "OglModel", "InteractiveCamera",
                       "TriangleCollisionModel"]:
            assert needed in tags, needed
        for e in root.iter():
            for attr in ("filename", "fileTopology"):
                if attr in e.attrib:
                    assert (d / e.attrib[attr]).is_file(), e.attrib[attr]
        fems = [e.attrib for e in root.iter("HexahedronFEMForceField")]
        assert {(f["youngModulus"], f["poissonRatio"]) for f in fems} == {("180.32", "-0.057"), ("5", "-0.8")}
        tools = [n.attrib["name"] for n in root.findall("Node")]
        assert "cauter" in tools and "grasper" in tools


def test_same_inputs_same_bytes(demo, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_demo(demo, a, "--seed", 4, "--variants", 1)
    run_demo(demo, b, "--seed", 4, "--variants", 1)
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert fa == fb
    for p in fa:
        assert (a / p).read_bytes() == (b / p).read_bytes(), p
