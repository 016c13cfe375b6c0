"""Shared fixtures: the fpgait binary built by `make test` and small configs."""

import os
import pathlib
import subprocess

import pytest

try:  # property-based tests: a bounded run in `make test`, a long one in `make fuzz`
    from hypothesis import settings

    settings.register_profile("ci", max_examples=60, database=None)
    settings.register_profile("fuzz", max_examples=5000, database=None)
    settings.load_profile("ci")
except ImportError:
    pass

ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"


@pytest.fixture(scope="session")
def fpgait_bin() -> str:
    path = os.environ.get("FPGAIT_BIN", str(ROOT / "target" / "release" / "fpgait"))
    if not pathlib.Path(path).exists():
        pytest.fail(f"fpgait binary not found at {path}; run `make build` first")
    return path


@pytest.fixture(scope="session")
def solve(fpgait_bin, tmp_path_factory):
    """Run `fpgait solve CONFIG --out DIR` once per config and return DIR."""
    cache = {}

    def run(config: pathlib.Path, *extra: str) -> pathlib.Path:
        key = (str(config), extra)
        if key not in cache:
            out = tmp_path_factory.mktemp(config.stem)
            subprocess.run([fpgait_bin, "solve", str(config), "--out", str(out), "--quiet", *extra], check=True)
            cache[key] = out
        return cache[key]

    return run
