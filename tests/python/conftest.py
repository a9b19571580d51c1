"""Shared fixtures for the interoperability tests: the built `pipeline` binary and the repository root."""

import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def pipeline_bin() -> pathlib.Path:
    """The `pipeline` binary of the dev profile (what `cargo test` just built; dependencies are optimised
    in that profile), built once per session."""
    return cargo_built("pipeline", "pipeline")


def cargo_built(package: str, binary: str, example: bool = False) -> pathlib.Path:
    """Builds a binary (or example) of `package` in the dev profile and returns its path."""
    cargo = os.environ.get("CARGO", "cargo")
    kind = "--example" if example else "--bin"
    subprocess.run([cargo, "build", "-q", "-p", package, kind, binary], cwd=REPO, check=True)
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "debug"
    return target / "examples" / binary if example else target / binary


@pytest.fixture(scope="session")
def repo() -> pathlib.Path:
    return REPO


CASES = ["case_00000", "case_00001", "case_00002", "case_00003"]


@pytest.fixture(scope="session")
def built(tmp_path_factory, pipeline_bin) -> pathlib.Path:
    """A copy of manifests/sample.toml run to completion; results under build/sample/ in the copy."""
    import shutil

    root = tmp_path_factory.mktemp("sample")
    (root / "manifests").mkdir()
    shutil.copy(REPO / "manifests/sample.toml", root / "manifests/sample.toml")
    (root / "sample-data").symlink_to(REPO / "sample-data")
    r = subprocess.run(
        [pipeline_bin, "run", "--manifest", root / "manifests/sample.toml"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return root
