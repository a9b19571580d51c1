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
