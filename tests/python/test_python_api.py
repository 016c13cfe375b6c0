"""The Python API over the same core: equality with the CLI, xarray round trips, errors,
progress and interrupts, threads and fork safety, stubs, the example script."""

import ast
import inspect
import multiprocessing as mp
import pathlib
import signal
import subprocess
import sys
import time

import fpgait
import numpy as np
import pytest
import xarray as xr
from conftest import DATA, ROOT
from fpgait import _core

SWING = DATA / "small_swing.toml"
LINEAR = DATA / "small_linear.toml"


def test_python_solve_equals_cli_bitwise(solve):
    out = solve(SWING)
    cli = xr.open_zarr(out / "solution.zarr").load()
    py = fpgait.solve(SWING).to_xarray()
    xr.testing.assert_identical(py, cli)
    for v in cli.data_vars:
        assert np.array_equal(py[v].values.view(np.uint64), cli[v].values.view(np.uint64)), v


def test_full_density_and_out_dir_match_cli(solve, tmp_path):
    out = solve(LINEAR)
    sol = fpgait.solve(LINEAR, out=tmp_path / "py", threads=1)
    cli = xr.open_zarr(out / "solution.zarr").load()
    again = fpgait.open_solution(tmp_path / "py")
    xr.testing.assert_identical(sol.to_xarray(), cli)
    xr.testing.assert_identical(again.to_xarray().load(), cli)
    assert again.summary["times"] == sol.summary["times"]


def test_dict_and_toml_text_configs(tmp_path):
    import tomllib

    text = SWING.read_text()
    d = tomllib.loads(text)
    a = fpgait.solve(text).to_xarray()
    b = fpgait.solve(d).to_xarray()
    np.testing.assert_array_equal(a.p_theta.values, b.p_theta.values)
    c = fpgait.solve(d, t_end=0.05)
    assert c.to_xarray().time.values[-1] == pytest.approx(0.05)


def test_table_model_from_numpy_arrays():
    th = -np.pi + (np.arange(8) + 0.5) * 2 * np.pi / 8
    w = -3.0 + (np.arange(6) + 0.5)
    TH, TK, WH, WK = np.meshgrid(th, th, w, w, indexing="ij")
    tables = {
        "a3": -2.0 * TH - 0.5 * WH,
        "a4": -TK - 0.3 * WK,
        "d33": np.full(TH.shape, 0.3),
        "d34": np.full(TH.shape, 0.05),
        "d44": np.full(TH.shape, 0.2),
    }
    cfg = {
        "grid": {"n": [8, 8, 6, 6], "omega_h": [-3.0, 3.0], "omega_k": [-3.0, 3.0]},
        "model": {"kind": "table"},
        "initial": {"mean": [0, 0, 0, 0], "std": [0.5, 0.5, 0.6, 0.6]},
        "time": {"t_end": 0.05, "dt": 0.01},
    }
    ds = fpgait.solve(cfg, tables=tables).to_xarray()
    assert ds.attrs["model"] == "table"
    bad = dict(tables, d44=np.full(TH.shape, -1.0))
    with pytest.raises(fpgait.ConfigError, match="d44"):
        fpgait.solve(cfg, tables=bad)
    with pytest.raises(fpgait.ConfigError, match="float64"):
        fpgait.solve(cfg, tables=dict(tables, a3=tables["a3"].astype(np.float32)))
    with pytest.raises(fpgait.ConfigError, match="shape"):
        fpgait.solve(cfg, tables=dict(tables, a4=np.zeros((8, 8, 6))))
    # Non-contiguous input is copied explicitly and accepted.
    nc = dict(tables, a3=np.asfortranarray(tables["a3"]))
    fpgait.solve(cfg, tables=nc)


@pytest.mark.parametrize(
    "edit, exc, needles",
    [
        (lambda t: t.replace("dt = 0.01", "dt = -0.01"), fpgait.ConfigError, ["time.dt", "-0.01", "line 23", "> 0"]),
        (lambda t: t.replace("[time]", "[time]\nbogus = 1"), fpgait.ConfigError, ["unknown field `bogus`", "line 22"]),
        (
            lambda t: t.replace("n = [16, 16, 10, 10]", "n = [900, 900, 900, 900]"),
            fpgait.GridError,
            ["cells", "available"],
        ),
    ],
)
def test_bad_inputs_raise_the_right_class_with_cli_messages(tmp_path, edit, exc, needles):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(edit(SWING.read_text()))
    with pytest.raises(exc) as info:
        fpgait.solve(cfg)
    for n in needles:
        assert n in str(info.value), str(info.value)
    assert issubclass(exc, fpgait.FpError)
    # The same message as the Rust binary prints.
    r = subprocess.run([sys.executable, "-m", "fpgait.cli", "check", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 1
    for n in needles:
        assert n in r.stderr


def test_dict_config_errors():
    with pytest.raises(fpgait.ConfigError, match="unknown field `nope`"):
        fpgait.solve({"grid": {"n": [8, 8], "omega": [-1, 1]}, "nope": 1})
    # Errors of a dict name the key path, never a position in an internal JSON text.
    import tomllib

    base = tomllib.loads(SWING.read_text())
    bad = {**base, "grid": {**base["grid"], "n": "sixteen"}}
    with pytest.raises(fpgait.ConfigError) as e:
        fpgait.solve(bad)
    assert "`grid.n`" in str(e.value) and "line 1" not in str(e.value)
    missing = {k: v for k, v in base.items() if k != "model"}
    with pytest.raises(fpgait.ConfigError) as e:
        fpgait.solve(missing)
    assert "missing field `model`" in str(e.value) and "column" not in str(e.value)
    with pytest.raises(TypeError):
        fpgait.solve(42)
    with pytest.raises(FileNotFoundError):
        fpgait.solve("missing.toml")


def test_progress_callback_and_meter_are_called():
    seen = []
    fpgait.solve(SWING, progress=seen.append)
    assert len(seen) == 10 and seen[-1] == pytest.approx(1.0)
    assert all(b > a for a, b in zip(seen, seen[1:]))

    class Meter:
        def __init__(self):
            self.calls = []

        def init(self):
            self.calls.append("init")

        def step(self, f):
            self.calls.append(f)

        def close(self):
            self.calls.append("close")

    m = Meter()
    fpgait.solve(SWING, progress=m)
    assert m.calls[0] == "init" and m.calls[-1] == "close" and len(m.calls) == 12
    fpgait.solve(SWING, progress=fpgait.TqdmProgress())


def test_an_exception_in_the_callback_stops_the_solve(tmp_path):
    def boom(f):
        if f > 0.3:
            raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        fpgait.solve(SWING, progress=boom, out=tmp_path / "o")
    assert not (tmp_path / "o" / "solution.zarr").exists()
    assert not any(p.name.startswith(".solution") for p in (tmp_path / "o").iterdir())


INTERRUPT = """
import signal, sys, fpgait
# A child started in the background by a non-interactive shell inherits SIGINT ignored,
# and Python then installs no KeyboardInterrupt handler: restore it, Ctrl-C's default.
signal.signal(signal.SIGINT, signal.default_int_handler)
try:
    fpgait.solve(sys.argv[1], out=sys.argv[2], progress=lambda f: print(f, flush=True))
except KeyboardInterrupt:
    print("INTERRUPTED", flush=True)
    sys.exit(3)
"""


def test_ctrl_c_stops_a_solve_promptly_and_leaves_no_output(tmp_path):
    cfg = tmp_path / "long.toml"
    cfg.write_text(SWING.read_text().replace("t_end = 0.1", "t_end = 1000.0"))
    script = tmp_path / "run.py"
    script.write_text(INTERRUPT)
    p = subprocess.Popen(
        [sys.executable, str(script), str(cfg), str(tmp_path / "o")], stdout=subprocess.PIPE, text=True
    )
    p.stdout.readline()  # the solve is running
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    rest = p.communicate(timeout=30)[0]
    assert p.returncode == 3, rest
    assert "INTERRUPTED" in rest
    assert time.monotonic() - t0 < 5
    assert not (tmp_path / "o" / "solution.zarr").exists()
    assert not any(q.name.startswith(".") for q in (tmp_path / "o").iterdir())


def test_threads_give_identical_results_and_env_var(monkeypatch):
    a = fpgait.solve(LINEAR, threads=1).to_xarray()
    b = fpgait.solve(LINEAR, threads=2).to_xarray()
    monkeypatch.setenv("FPGAIT_NUM_THREADS", "3")
    c = fpgait.solve(LINEAR).to_xarray()
    for v in a.data_vars:
        assert np.array_equal(a[v].values, b[v].values) and np.array_equal(a[v].values, c[v].values)
    with pytest.raises(fpgait.ConfigError, match="threads"):
        fpgait.solve(LINEAR, threads=0)


def _child(q):
    q.put(float(fpgait.solve(SWING).to_xarray().p_theta_k.values[-1].sum()))


def test_solves_work_in_forked_children():
    parent = float(fpgait.solve(SWING).to_xarray().p_theta_k.values[-1].sum())
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(60)
    assert p.exitcode == 0
    assert q.get(timeout=5) == parent


def test_check_reports_stability_numbers():
    r = fpgait.check(SWING)
    for k in (
        "cells",
        "memory_bytes",
        "max_courant",
        "max_advection_substeps",
        "max_cross_substeps",
        "peclet_min",
        "peclet_max",
    ):
        assert k in r
    assert r["cells"] == 16 * 16 * 10 * 10


def test_console_script_runs_the_rust_cli(tmp_path):
    exe = pathlib.Path(sys.executable).parent / "fpgait"
    r = subprocess.run([str(exe), "check", str(SWING)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr
    r = subprocess.run(
        [str(exe), "solve", str(SWING), "--out", str(tmp_path / "o"), "--quiet"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "summary.json").exists()


def test_stubs_match_the_compiled_module():
    tree = ast.parse((ROOT / "python" / "fpgait" / "_core.pyi").read_text())
    declared = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    public = {k for k in dir(_core) if not k.startswith("_")}
    assert set(declared) == public, set(declared) ^ public
    for name, node in declared.items():
        obj = getattr(_core, name)
        if isinstance(node, ast.FunctionDef):
            stub = [a.arg for a in node.args.args]
            real = list(inspect.signature(obj).parameters)
            assert stub == real, (name, stub, real)
        elif name == "Problem":
            members = {n.name: n for n in node.body if isinstance(n, ast.FunctionDef)}
            real = {k for k in dir(obj) if not k.startswith("_")}
            assert set(members) == real, set(members) ^ real
            for m, fn in members.items():
                attr = getattr(obj, m)
                if callable(attr) and not isinstance(attr, property):
                    stub = [a.arg for a in fn.args.args if a.arg != "self"]
                    real_params = [p for p in inspect.signature(attr).parameters if p != "self"]
                    assert stub == real_params, (m, stub, real_params)
    assert (ROOT / "python" / "fpgait" / "py.typed").exists()


def test_example_script_plots_the_knee_marginal(tmp_path):
    png = tmp_path / "knee.png"
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "swing_knee_marginal.py"), "--coarse", "--out", str(png)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 20_000
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.std() > 0.05  # not blank


def test_typed_config_builders_match_the_toml_config():
    import tomllib

    from fpgait.config import Config, Gaussian, Grid, Knee, LimitState, Time, TorqueNoise, TwoLink

    cfg = Config(
        grid=Grid(n=(16, 16, 10, 10), omega_h=(-6.0, 10.0), omega_k=(-12.0, 12.0)),
        model=TwoLink(preset="adult", knee=Knee(valve=0.5)),
        noise=TorqueNoise(torque_std=(0.5, 0.25)),
        initial=Gaussian(mean=(-0.17, 0.70, 3.5, 6.0), std=(0.1, 0.1, 0.5, 0.5)),
        time=Time(t_end=0.1, dt=0.01),
        limit_state=LimitState(),
    )
    a = fpgait.solve(cfg).to_xarray()
    b = fpgait.solve(tomllib.loads(SWING.read_text())).to_xarray()
    np.testing.assert_array_equal(a.p_theta.values, b.p_theta.values)
    with pytest.raises(fpgait.ConfigError, match="model.knee.valve"):
        fpgait.check(
            Config(
                grid=cfg.grid, model=TwoLink(knee=Knee(valve=2.0)), noise=cfg.noise, initial=cfg.initial, time=cfg.time
            )
        )


def test_colored_noise_from_python():
    from fpgait.config import Config, Diffusion, Gaussian, Grid1D, Linear, Time

    cfg = Config(
        grid=Grid1D(n=(8, 200), omega=(-4.0, 4.0)),
        model=Linear(stiffness=(0.0,), damping=(0.0,)),
        noise=Diffusion(diffusion=0.5, tau_c=0.25),
        initial=Gaussian(mean=(0.0, 0.0), std=(1.0, 0.15)),
        time=Time(t_end=0.5, dt=0.001),
    )
    sol = fpgait.solve(cfg)
    tel = sol.summary["telegraph"]
    assert tel["tau_c"] == 0.25
    assert tel["front_speed_bound"][0] == pytest.approx(np.sqrt(0.5 / 0.25))
    # The front speed the solution shows does not exceed the equation's bound by more than
    # the level-set measure's cell-width jitter.
    assert tel["front_speed_measured"][0] <= tel["front_speed_bound"][0] * 1.25
    assert sol.to_xarray().attrs["equation"]["name"] == "telegraph"
