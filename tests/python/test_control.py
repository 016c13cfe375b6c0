"""Risk-optimal valve control from the binary and from Python: the policy store, the
closed-loop Monte Carlo through `--policy`, the figure, and bad input."""

import json
import pathlib
import subprocess

import fpgait
import numpy as np
import xarray as xr

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"
CFG = DATA / "control_knee.toml"
CELLS = [3, 40, 3, 32]


def test_cli_and_python_control_agree_and_the_closed_loop_runs(fpgait_bin, tmp_path):
    out = tmp_path / "control"
    r = subprocess.run(
        [fpgait_bin, "control", str(CFG), "--out", str(out), "--cells", ",".join(map(str, CELLS))],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "best constant valve u =" in r.stderr and "optimal feedback" in r.stderr
    rep = json.loads((out / "control.json").read_text())
    assert set(rep) >= {"optimal", "constant", "improvement", "policy"}
    assert rep["optimal"]["probability"] < rep["constant"]["probability"]
    ds = xr.open_zarr(out / "policy.zarr")
    assert ds["valve_index"].dims == ("time", "mode", "theta_h", "theta_k", "omega_h", "omega_k")
    assert ds.sizes["time"] == 60 and ds.sizes["mode"] == 2
    assert int(ds["valve_index"].max()) < ds.sizes["setting"]
    # The comparison principle, over the whole grid and both modes.
    assert (ds["risk_optimal"].values <= ds["risk_constant"].values + 1e-12).all()
    assert 0.0 <= float(ds["risk_optimal"].min()) and float(ds["risk_optimal"].max()) <= 1.0
    fractions = []
    py = fpgait.control(CFG, cells=CELLS, threads=1, progress=fractions.append)
    assert np.array_equal(py.to_xarray()["valve_index"].values, ds["valve_index"].values)
    # Progress after every backward step (each constant setting, the minimization, the
    # policy's evaluation, 60 intervals each), rising to 1 at the last.
    assert len(fractions) > 3 * 60 and fractions[-1] == 1.0 and fractions[-2] < 1.0
    assert all(0.0 < a < b for a, b in zip(fractions, fractions[1:]))
    assert py.report["optimal"] == rep["optimal"] and py.report["constant"] == rep["constant"]

    # The closed loop: the binary and Python give the same ensemble, and it is far safer
    # than the best constant valve's.
    mc_dir = tmp_path / "mc"
    r = subprocess.run(
        # A fixed step: this compares the closed loop with the constant valve and the binary
        # with Python; the step control has its own tests (test_mc_schemes.py).
        [fpgait_bin, "mc", str(CFG), "--policy", str(out), "--paths", "20000", "--substeps", "2", "--out", str(mc_dir)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "closed loop" in r.stderr
    closed = json.loads((mc_dir / "summary.json").read_text())
    assert closed["policy"] == str(out)
    py_mc = fpgait.monte_carlo(CFG, paths=20000, substeps=2, policy=out, threads=1)
    assert py_mc.summary["max_knee"] == closed["max_knee"]
    const_cfg = _dict()
    const_cfg["model"]["knee"]["valve"] = rep["constant"]["valve"]
    const = fpgait.monte_carlo(const_cfg, paths=20000, substeps=2)
    p_closed = closed["max_knee"]["probability_outside"]
    p_const = const.summary["max_knee"]["probability_outside"]
    assert p_closed < p_const - 0.2, (p_closed, p_const)

    figs = fpgait.report(out, formats=("png",))["figures"]
    assert [pathlib.Path(f).name for f in figs] == ["valve_policy.png"]
    import matplotlib.image as mpimg

    assert mpimg.imread(figs[0]).std() > 0.05


def test_schedule_from_a_dict_config(tmp_path):
    cfg = _dict()
    cfg["control"] = {"kind": "schedule", "values": [0.0, 0.5, 1.0], "phases": 4, "rate": 0.01}
    fractions = []
    c = fpgait.control(cfg, cells=CELLS, out=tmp_path / "sched", progress=fractions.append)
    # A schedule's sweeps end when no phase changes: no fraction before its end.
    assert fractions == [1.0]
    s = c.report["schedule"]
    assert len(s["index"]) == 4 and s["edges_s"][0] == 0.0 and abs(s["edges_s"][-1] - 1.2) < 1e-12
    assert c.report["optimal"]["cost"] <= c.report["constant"]["cost"] + 1e-12
    ds = c.to_xarray()
    assert "valve_schedule" in ds and "valve_index" not in ds
    # The schedule runs as a policy too.
    mc = fpgait.monte_carlo(cfg, paths=2000, substeps=2, policy=tmp_path / "sched")
    assert mc.summary["policy"] == str(tmp_path / "sched")


def test_control_refuses_bad_input_with_one_line(fpgait_bin, tmp_path):
    def run(*args):
        r = subprocess.run([fpgait_bin, *args], capture_output=True, text=True)
        assert r.returncode != 0
        assert "Traceback" not in r.stderr and "panicked" not in r.stderr
        return r.stderr

    bad = tmp_path / "bad.toml"
    bad.write_text(CFG.read_text().replace('kind = "feedback"', 'kind = "bang_bang"'))
    assert "control.kind" in run("control", str(bad), "--out", str(tmp_path / "o"))
    bad.write_text(CFG.read_text().replace("values = [0.0, 0.25, 0.5, 0.75, 1.0]", "values = [0.0, 1.5]"))
    assert "control.values" in run("control", str(bad), "--out", str(tmp_path / "o"))
    no_valve = CFG.read_text().replace("[model.knee]\nvalve = 0.5\ndamping = [0.2, 3.0]\n", "")
    bad.write_text(no_valve)
    assert "knee valve" in run("control", str(bad), "--out", str(tmp_path / "o"))
    err = run("mc", str(CFG), "--policy", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m"))
    assert "--policy" in err and "fpgait control" in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "m" / "mc.zarr").exists()
    try:
        fpgait.control({**_dict(), "control": {"interval": [0.2, 0.1]}}, cells=CELLS)
    except fpgait.ConfigError as e:
        assert "control.interval" in str(e)
    else:
        raise AssertionError("a reversed interval was accepted")


def _dict():
    import tomllib

    return tomllib.loads(CFG.read_text())
