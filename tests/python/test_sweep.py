"""Sweeps on dask.distributed: a LocalCluster of worker processes gives bitwise the
points solved one by one; a killed sweep resumes without recomputing finished points; a
scheduler and workers started as processes run it through the address, and a worker
killed mid-sweep loses no point."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import fpgait
import numpy as np
import pytest
import xarray as xr
from fpgait.sweep import decide, set_key

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"
BASE = DATA / "sweep_swing.toml"
VALVES = [0.0, 0.25, 0.5, 0.75, 1.0]
SPEEDS = {"key": "initial.mean", "values": [[-0.17, 0.70, 3.5, 6.0], [-0.17, 0.70, 4.0, 7.0]], "labels": [1.0, 1.3]}


def _one_by_one(valves, speeds):
    import tomllib

    base = tomllib.loads(BASE.read_text())
    out = np.empty((len(valves), len(speeds["values"])))
    for i, v in enumerate(valves):
        for j, m in enumerate(speeds["values"]):
            cfg = json.loads(json.dumps(base))
            set_key(cfg, "model.knee.valve", v)
            set_key(cfg, "initial.mean", m)
            s = fpgait.solve(cfg, threads=1).summary
            out[i, j] = s["limit_state"]["over_swing"]["probability_outside"]
    return out


def test_local_cluster_sweep_equals_points_solved_one_by_one(tmp_path):
    ds = fpgait.sweep(BASE, {"model.knee.valve": VALVES, "speed": SPEEDS}, out=tmp_path, workers=2, progress=False)
    assert ds["risk"].dims == ("valve", "speed")
    assert (ds["status"].values == 1).all()
    ref = _one_by_one(VALVES, SPEEDS)
    assert np.array_equal(ds["risk"].values, ref), (ds["risk"].values, ref)
    # The store is what xarray opens from disk, with the sweep's coordinates.
    disk = xr.open_zarr(tmp_path / "sweep.zarr", consolidated=False)
    assert list(disk["valve"].values) == VALVES and list(disk["speed"].values) == [1.0, 1.3]
    assert np.array_equal(disk["risk"].values, ref)
    # The decision: least-risk valve per speed, and a threshold between the risks makes an interval.
    r = ds["risk"].sel(speed=1.0).values
    thr = float(np.sort(r)[2])
    dec = decide(ds, thr)
    d0 = next(d for d in dec if d["at"] == {"speed": 1.0})
    assert d0["best_valve"] == VALVES[int(np.argmin(r))]
    assert set(d0["safe"]) == {v for v, x in zip(VALVES, r) if x <= thr}
    lo, hi = d0["safe_interval"]
    assert lo <= d0["best_valve"] <= hi


def _sweep_file(tmp_path, valves):
    f = tmp_path / "sweep.toml"
    f.write_text(f'base = "{BASE}"\n[axes]\n"model.knee.valve" = {valves}\n')
    return f


def test_killed_sweep_resumes_and_recomputes_only_missing_points(tmp_path):
    valves = [round(0.08 * k, 2) for k in range(13)]
    f = _sweep_file(tmp_path, valves)
    full = tmp_path / "full"
    cmd = [sys.executable, "-m", "fpgait.cli", "sweep", str(f), "--workers", "1", "--quiet"]
    subprocess.run([*cmd, "--out", str(full)], check=True, capture_output=True)
    part = tmp_path / "part"
    # The sweep file's sweep, killed with SIGKILL (itself, its LocalCluster's scheduler and
    # worker processes: one process group) when its third point has been written. Killing
    # it from outside when a poll sees three points raced the points on a loaded machine
    # (all 13 were written before the poll saw 3).
    killed = f"""
import os, signal
from fpgait.sweep import load_sweep_file, sweep
d = load_sweep_file({str(f)!r})
written = 0
def kill_at_three(idx, res):
    global written
    written += 1
    if written == 3:
        os.killpg(0, signal.SIGKILL)
sweep(d["base"], d["axes"], out={str(part)!r}, workers=1, progress=False, on_point=kill_at_three)
"""
    proc = subprocess.run([sys.executable, "-c", killed], start_new_session=True, capture_output=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    before = xr.open_zarr(part / "sweep.zarr", consolidated=False).load()
    n_done = int((before["status"].values == 1).sum())
    assert n_done == 3
    subprocess.run([*cmd, "--out", str(part)], check=True, capture_output=True)
    rep = json.loads((part / "sweep.json").read_text())
    assert rep["skipped"] == n_done and rep["computed"] == len(valves) - n_done
    a = xr.open_zarr(part / "sweep.zarr", consolidated=False).load()
    b = xr.open_zarr(full / "sweep.zarr", consolidated=False).load()
    for v in b.data_vars:
        assert np.array_equal(a[v].values, b[v].values, equal_nan=True), v
    # Finished points were not rewritten: their values are those before the kill.
    ok = before["status"].values == 1
    assert np.array_equal(a["risk"].values[ok], before["risk"].values[ok])


def test_failing_point_is_recorded_and_the_others_go_on(tmp_path):
    ds = fpgait.sweep(BASE, {"time.dt": [0.01, -0.01, 0.02]}, out=tmp_path, workers=1, progress=False)
    assert list(ds["status"].values) == [1, 2, 1]
    errors = json.loads(ds.attrs["errors"])
    assert list(errors) == ["dt=-0.01"] and "time.dt" in errors["dt=-0.01"]
    assert np.isfinite(ds["risk"].values[[0, 2]]).all() and np.isnan(ds["risk"].values[1])


@pytest.fixture
def dask_processes(tmp_path):
    """A `dask scheduler` and two `dask worker` processes; yields (address, workers)."""
    bindir = pathlib.Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [
        subprocess.Popen(
            [str(bindir / "dask"), "scheduler", "--scheduler-file", str(sched_file), "--port", "0", "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    ]
    deadline = time.time() + 60
    while not sched_file.exists() and time.time() < deadline:
        time.sleep(0.1)
    addr = json.loads(sched_file.read_text())["address"]
    workers = [
        subprocess.Popen(
            [str(bindir / "dask"), "worker", addr, "--nthreads", "1", "--no-dashboard", "--name", f"w{k}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        for k in range(2)
    ]
    from distributed import Client

    with Client(addr) as c:
        c.wait_for_workers(2, timeout=60)
    yield addr, workers
    for p in workers + procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def test_sweep_through_a_scheduler_address_survives_a_killed_worker(tmp_path, dask_processes):
    addr, workers = dask_processes
    valves = [round(0.1 * k, 1) for k in range(11)]
    killed = []

    def kill_one(idx, res):
        if not killed:
            os.killpg(workers[0].pid, signal.SIGKILL)
            killed.append(idx)

    ds = fpgait.sweep(BASE, {"model.knee.valve": valves}, addr, out=tmp_path / "a", progress=False, on_point=kill_one)
    assert killed and workers[0].wait(timeout=10) is not None
    assert (ds["status"].values == 1).all() and ds.attrs["computed"] == len(valves)
    ref = fpgait.sweep(BASE, {"model.knee.valve": valves}, out=tmp_path / "b", workers=1, progress=False)
    assert np.array_equal(ds["risk"].values, ref["risk"].values)
