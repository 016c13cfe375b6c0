"""Table models from .npz/.npy files through the real CLI (validation messages name the
field and index), and 1-DOF problems (dims `theta, omega`)."""

import subprocess

import numpy as np
import pytest
import xarray as xr

GRID = [8, 8, 6, 6]

TABLE_CONFIG = """
[grid]
n = [8, 8, 6, 6]
omega_h = [-3.0, 3.0]
omega_k = [-3.0, 3.0]
[model]
kind = "table"
{source}
[initial]
mean = [0.0, 0.0, 0.0, 0.0]
std = [0.5, 0.5, 0.6, 0.6]
[time]
t_end = 0.05
dt = 0.01
"""


def fields():
    th = -np.pi + (np.arange(8) + 0.5) * 2 * np.pi / 8
    w = -3.0 + (np.arange(6) + 0.5) * 1.0
    TH, TK, WH, WK = np.meshgrid(th, th, w, w, indexing="ij")
    return {
        "a3": -2.0 * TH - 0.5 * WH,
        "a4": -1.0 * TK - 0.3 * WK,
        "d33": np.full(GRID, 0.3),
        "d34": np.full(GRID, 0.05),
        "d44": np.full(GRID, 0.2),
    }


def run(fpgait_bin, tmp_path, f, use_npy=False):
    if use_npy:
        for k, v in f.items():
            np.save(tmp_path / f"{k}.npy", v)
        source = "files = { " + ", ".join(f'{k} = "{k}.npy"' for k in f) + " }"
    else:
        np.savez(tmp_path / "fields.npz", **f)
        source = 'file = "fields.npz"'
    cfg = tmp_path / "table.toml"
    cfg.write_text(TABLE_CONFIG.format(source=source))
    return subprocess.run(
        [fpgait_bin, "solve", str(cfg), "--out", str(tmp_path / "out"), "--quiet"],
        capture_output=True,
        text=True,
        env={"NO_COLOR": "1"},
    )


@pytest.mark.parametrize("use_npy", [False, True])
def test_valid_table_solves(fpgait_bin, tmp_path, use_npy):
    r = run(fpgait_bin, tmp_path, fields(), use_npy)
    assert r.returncode == 0, r.stderr
    ds = xr.open_zarr(tmp_path / "out" / "solution.zarr")
    assert ds.attrs["model"] == "table"


@pytest.mark.parametrize(
    "edit, needles",
    [
        (lambda f: f["a3"].__setitem__((1, 2, 3, 4), np.nan), ["a3", "non-finite", "[1, 2, 3, 4]"]),
        (lambda f: f["d33"].__setitem__((0, 0, 1, 1), -0.1), ["d33", "[0, 0, 1, 1]", ">= 0"]),
        (lambda f: f["d34"].__setitem__((2, 2, 2, 2), 1.0), ["d34", "positive semi-definite"]),
        (lambda f: f.__setitem__("d44", np.ones((8, 8, 6))), ["d44", "shape [8, 8, 6]", "[8, 8, 6, 6]"]),
        (lambda f: f.pop("a4"), ["a4"]),
    ],
)
def test_bad_tables_are_refused_with_field_and_index(fpgait_bin, tmp_path, edit, needles):
    f = fields()
    edit(f)
    r = run(fpgait_bin, tmp_path, f)
    assert r.returncode != 0
    for n in needles:
        assert n in r.stderr, r.stderr
    assert not (tmp_path / "out" / "solution.zarr").exists()


SINGLE_LINK = """
[grid]
n = [48, 40]
omega = [-8.0, 8.0]
[model]
kind = "single_link"
preset = "adult"
hip = { damping = 0.5 }
[noise]
torque_std = [0.8]
[initial]
mean = [0.3, 0.0]
std = [0.1, 0.5]
[time]
t_end = 0.2
dt = 0.01
"""


def test_single_link_1dof_outputs(fpgait_bin, tmp_path):
    cfg = tmp_path / "sl.toml"
    cfg.write_text(SINGLE_LINK)
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(tmp_path / "o"), "--quiet"], check=True)
    ds = xr.open_zarr(tmp_path / "o" / "solution.zarr").load()
    assert ds["p"].dims == ("time", "theta", "omega")
    assert ds["p_theta"].dims == ("time", "theta")
    assert ds["p_omega"].dims == ("time", "omega")
    dth = float(ds.theta[1] - ds.theta[0])
    dw = float(ds.omega[1] - ds.omega[0])
    np.testing.assert_allclose(ds.p.sum(("theta", "omega")) * dth * dw, 1.0, atol=1e-12)
    np.testing.assert_allclose(ds.p.sum("omega") * dw, ds.p_theta, rtol=1e-12, atol=1e-14)
