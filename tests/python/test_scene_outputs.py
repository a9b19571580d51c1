"""The scene stage on every sample patient: scene.json valid against its schema, the tumour side the
phantom generator chose, the chosen kidney at the origin, and a SOFA scene whose files exist."""

import json
import xml.etree.ElementTree as ET

import jsonschema
import numpy as np
import pytest
import trimesh

from conftest import CASES, REPO

SCHEMA = json.loads((REPO / "schemas/scene.schema.json").read_text())


def scenes(scene_dir):
    yield scene_dir
    yield from sorted(p for p in (scene_dir / "variants").iterdir() if p.is_dir())


@pytest.mark.parametrize("case", CASES)
def test_scene_matches_the_phantom_and_the_schema(built, case):
    scene_dir = built / "build/sample/work" / case / "scene"
    truth = json.loads((REPO / "sample-data/kits23" / case / "phantom.json").read_text())["truth"]
    all_scenes = list(scenes(scene_dir))
    assert len(all_scenes) == 4, "the sample manifest asks for a moved, a grown and a reshaped tumour"
    ids = set()
    for d in all_scenes:
        scene = json.loads((d / "scene.json").read_text())
        jsonschema.validate(scene, SCHEMA)
        ids.add(scene["scene_id"])
        assert scene["kidney"]["side"] == truth["tumour_side"]
        kidney = trimesh.load(d / "kidney_target.ply", process=False)
        assert kidney.is_watertight
        # The origin is the chosen kidney's solid centroid (float32 files: micrometre agreement).
        assert np.abs(kidney.center_mass).max() < 1e-3
        assert scene["cutting_path"]["closed"]
        root = ET.parse(d / "scene.scn").getroot()
        for node in root.iter():
            name = node.get("filename")
            if name:
                assert (d / name).exists(), f"{d.name}: SOFA references missing {name}"
    assert len(ids) == 4, "each variant has its own id"
