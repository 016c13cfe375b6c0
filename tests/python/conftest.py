"""Shared fixtures: the fpgait binary built by `make test` and small configs."""

import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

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


# The trainings the identification and calibration tests share. Each is a full
# `fpgait train` run of the shipped examples/train.toml on synthetic telemetry; the
# extended-Kalman noise fit makes each one minutes long, so they run at once, each in
# its own process with one torch thread, started once the tests are collected.
TRAININGS = {
    # 3 speeds x 3 valves x 8 strides with gyroscopes (test_identification.py).
    "nsde": {"gyro": True, "strides": 8, "seed": 3},
    # 200 strides of one condition without gyroscopes, coloured and white noise
    # (test_calibration.py).
    "colored": {"gyro": False, "strides": 200, "speeds": [1.2], "valves": [0.5], "seed": 11, "tau_c": 0.02},
    "white": {"gyro": False, "strides": 200, "speeds": [1.2], "valves": [0.5], "seed": 12, "tau_c": None},
}

_TRAIN = """
import json, pathlib, sys
import torch
torch.set_num_threads(1)
from fpgait import identify
from fpgait.identify import synth
job, out, cfg = json.loads(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.argv[3]
for k in ("speeds", "valves"):
    if k in job:
        job[k] = tuple(job[k])
synth.write(out / "tel", **job)
identify.train_from_config(cfg, out / "model", telemetry=out / "tel" / "telemetry.csv", figures=True, progress=False)
"""


class Trainings:
    """The runs of :data:`TRAININGS`; :meth:`get` waits for one and returns
    ``(dir, record)`` (``dir/tel`` the telemetry, ``dir/model`` what `fpgait train` wrote,
    the record as in ``training.json``)."""

    def __init__(self, root: pathlib.Path) -> None:
        self.root, self.dirs, self.procs = root, {}, {}
        cfg = str(ROOT / "examples" / "train.toml")
        for name, job in TRAININGS.items():
            out = root / name
            out.mkdir(parents=True)
            self.dirs[name] = out
            log = open(out / "train.log", "w")
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-c", _TRAIN, json.dumps(job), str(out), cfg], stdout=log, stderr=subprocess.STDOUT
            )

    def get(self, name: str):
        out, proc = self.dirs[name], self.procs[name]
        if proc.wait() != 0:
            pytest.fail(f"training {name} failed:\n{(out / 'train.log').read_text()[-3000:]}")
        return out, json.loads((out / "model" / "training.json").read_text())

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


# The trainings take most of the Python suite's time, in background processes. They are
# started once the session's tests are known (after -k / -m deselection, hence trylast),
# when any of them needs the trainings, and the tests that wait for them run last, so
# that the other tests run while they train.
_TRAININGS: "Trainings | None" = None


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(session, config, items):
    global _TRAININGS
    waiting = [i for i in items if "trainings" in getattr(i, "fixturenames", ())]
    if waiting and not config.option.collectonly:
        ids = {id(i) for i in waiting}
        items[:] = [i for i in items if id(i) not in ids] + waiting
        _TRAININGS = Trainings(pathlib.Path(tempfile.mkdtemp(prefix="fpgait-trainings-")))


def pytest_sessionfinish(session, exitstatus):
    if _TRAININGS is not None:
        _TRAININGS.close()
        shutil.rmtree(_TRAININGS.root, ignore_errors=True)


@pytest.fixture(scope="session")
def trainings():
    return _TRAININGS
