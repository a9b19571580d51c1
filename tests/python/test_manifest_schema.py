"""schemas/manifest.schema.json describes what the parser accepts: every shipped manifest validates, and
what the parser rejects, the schema rejects too."""

import json
import subprocess
import tomllib

import jsonschema
import pytest

from conftest import REPO

SCHEMA = json.loads((REPO / "schemas/manifest.schema.json").read_text())
MANIFESTS = sorted((REPO / "manifests").glob("*.toml"))


def test_there_are_manifests():
    assert {p.name for p in MANIFESTS} >= {"sample.toml", "kits23.toml"}


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: p.name)
def test_every_manifest_validates(path):
    jsonschema.validate(tomllib.loads(path.read_text()), SCHEMA)


BAD = {
    "unknown top-level key": '[dataset]\nname = "t"\nversion = "0.1.0"\nextra = 1\n',
    "unknown stage key": '[dataset]\nname = "t"\nversion = "0.1.0"\n[stages.ct]\nspacingg = [1.0, 1.0, 1.0]\n',
    "unknown stage": '[dataset]\nname = "t"\nversion = "0.1.0"\n[stages.nope]\n',
    "bad version": '[dataset]\nname = "t"\nversion = "1.0"\n',
    "patient without ct": '[dataset]\nname = "t"\nversion = "0.1.0"\n[[patients]]\nid = "a"\n',
    "bad patient id": '[dataset]\nname = "t"\nversion = "0.1.0"\n[[patients]]\nid = "a b"\nct = "x.nii"\n',
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_schema_and_parser_reject_the_same(name, tmp_path, pipeline_bin):
    text = BAD[name]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(tomllib.loads(text), SCHEMA)
    m = tmp_path / "m.toml"
    m.write_text(text)
    r = subprocess.run([pipeline_bin, "validate", "--manifest", m], capture_output=True, text=True)
    assert r.returncode == 2, r.stdout + r.stderr
