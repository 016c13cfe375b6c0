"""The moving (density-following) grid seen by a user: lab-frame outputs with the fixed
dims and names, the frame's path as variables, moments from the frame's own density, and
the same numbers from the CLI and the Python API."""

import json

import fpgait
import numpy as np
import pytest
import xarray as xr
from conftest import DATA

MOVING = DATA / "small_swing_moving.toml"


def test_store_keeps_lab_dims_and_adds_the_frame_path(solve):
    out = solve(MOVING)
    ds = xr.open_zarr(out / "solution.zarr").load()
    summary = json.loads((out / "summary.json").read_text())
    assert ds["p_theta"].dims == ("time", "theta_h", "theta_k")
    assert ds["p_omega"].dims == ("time", "omega_h", "omega_k")
    # Lab axes: the configured windows with grid.n cells.
    assert ds.sizes["theta_k"] == 12
    assert float(ds.theta_k[0]) == pytest.approx(0.0 + 1.6 / 24)
    for axis in ("theta_h", "theta_k", "omega_h", "omega_k"):
        lo, hi = ds[f"frame_lo_{axis}"].values, ds[f"frame_hi_{axis}"].values
        assert lo.shape == (ds.sizes["time"],) and np.all(hi > lo)
    np.testing.assert_array_equal(ds.frame_lo_theta_k.values, np.asarray(summary["frame"]["lo"])[:, 1])
    # The knee box is much narrower than the lab window (that is the point).
    assert np.all(ds.frame_hi_theta_k - ds.frame_lo_theta_k < 1.6)
    frame = summary["frame"]
    assert frame["kind"] == "moving" and frame["updates"] > 0
    # 12 cells on +- 5 std plus the first step's motion: about one cell per std (printed
    # by `fpgait check`: 1.11, 1.08, 1.14, 0.99), where the fixed 12-cell velocity axes
    # give 0.38 and 0.25.
    cps = frame["cells_per_std_initial"]
    assert all(c > 0.9 for c in cps)
    assert cps[2] > 2.5 * 0.5 / (16.0 / 12) and cps[3] > 2.5 * 0.5 / (24.0 / 12)
    assert summary["min_density"] >= 0.0
    # The lab marginals hold what has not left through the windows.
    dth = float(ds.theta_h[1] - ds.theta_h[0])
    dtk = float(ds.theta_k[1] - ds.theta_k[0])
    mass = ds.p_theta.sum(("theta_h", "theta_k")).values * dth * dtk
    np.testing.assert_allclose(mass, summary["exit"]["survival"], rtol=0, atol=1e-9)


def test_python_solve_matches_the_cli_and_carries_the_frame(solve):
    out = solve(MOVING)
    cli = json.loads((out / "summary.json").read_text())
    sol = fpgait.solve(MOVING, threads=1)
    ds = sol.to_xarray()
    assert "frame_kshear" in ds and "frame_lo_omega_k" in ds
    for key in ("p05", "p50", "p95"):
        np.testing.assert_array_equal(
            sol.summary["quantiles"]["theta_k_deg"][key], cli["quantiles"]["theta_k_deg"][key]
        )
    assert sol.limit_state["probability_outside"] == cli["limit_state"]["probability_outside"]
    store = xr.open_zarr(out / "solution.zarr").load()
    np.testing.assert_array_equal(ds.p_theta_k.values, store.p_theta_k.values)
    # The frame's path: the store's variables, values and attributes.
    frame_vars = sorted(v for v in store.data_vars if v.startswith("frame_"))
    assert frame_vars == sorted(v for v in ds.data_vars if v.startswith("frame_"))
    for v in frame_vars:
        np.testing.assert_array_equal(ds[v].values, store[v].values)
        assert ds[v].attrs == store[v].attrs, v


def test_frame_keys_need_the_moving_frame():
    text = MOVING.read_text().replace('frame = "moving"', 'frame = "fixed"\nframe_span = 4.0')
    with pytest.raises(fpgait.ConfigError, match="grid.frame_span"):
        fpgait.check(text)
    bad = MOVING.read_text().replace('frame = "moving"', 'frame = "moving"\nframe_span = 0.5')
    with pytest.raises(fpgait.ConfigError, match=r"grid\.frame_span.*\[2, 20\]"):
        fpgait.check(bad)


def test_monte_carlo_of_a_moving_frame_config_is_on_the_lab_output_axes():
    # The histograms are on the lab axes of `grid.frame_output_n`, not on `grid.n`.
    text = MOVING.read_text().replace('frame = "moving"', 'frame = "moving"\nframe_output_n = [16, 20, 12, 14]')
    mc = fpgait.monte_carlo(text, paths=500, seed=1, threads=1)
    ds = mc.to_xarray()
    assert dict(ds.sizes) == {
        "time": ds.sizes["time"],
        "theta_h": 16,
        "theta_k": 20,
        "omega_h": 12,
        "omega_k": 14,
        "path": 500,
    }
    sol = fpgait.solve(text, threads=1).to_xarray()
    for axis in ("theta_h", "theta_k", "omega_h", "omega_k"):
        np.testing.assert_array_equal(ds[axis].values, sol[axis].values)
