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


_BUILT = False


def cargo_built(package: str, binary: str, example: bool = False) -> pathlib.Path:
    """The path of a binary (or example) of `package` in the dev profile, after making sure the
    workspace's test build is up to date. That build is `cargo test --workspace --no-run`: exactly
    what `cargo test --workspace` compiles (every binary and example included, with the features it
    unifies), so after `scripts/test`'s cargo step it is a no-op instead of a second build of the
    dependencies under other features. `package` only documents where the binary comes from."""
    global _BUILT
    if not _BUILT:
        cargo = os.environ.get("CARGO", "cargo")
        subprocess.run([cargo, "test", "--workspace", "--no-run", "-q"], cwd=REPO, check=True)
        _BUILT = True
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "debug"
    path = target / "examples" / binary if example else target / binary
    assert path.exists(), f"{path} (from {package}) was not built by cargo test --workspace --no-run"
    return path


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
