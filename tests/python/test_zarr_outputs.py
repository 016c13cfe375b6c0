"""`solution.zarr` opens with xarray.open_zarr with the dims, variables, coordinates and
attrs of docs/outputs.md, and agrees with summary.json."""

import json

import numpy as np
import pytest
import xarray as xr
from conftest import DATA

FOUR_D_VARS = {
    "p_theta": ("time", "theta_h", "theta_k"),
    "p_theta_h": ("time", "theta_h"),
    "p_theta_k": ("time", "theta_k"),
    "p_omega": ("time", "omega_h", "omega_k"),
}


def test_two_link_store_has_design_layout(solve):
    out = solve(DATA / "small_swing.toml")
    ds = xr.open_zarr(out / "solution.zarr")
    for name, dims in FOUR_D_VARS.items():
        assert ds[name].dims == dims, name
    assert "p" not in ds  # full_density is off in this config
    for c in ("theta_h", "theta_k", "omega_h", "omega_k"):
        assert c in ds.coords and f"{c}_deg" in ds.coords
        np.testing.assert_allclose(np.degrees(ds[c].values), ds[f"{c}_deg"].values, rtol=1e-14)
    assert ds.attrs["fpgait_version"]
    assert ds.attrs["config"]["model"]["kind"] == "two_link"
    assert "[grid]" in ds.attrs["config_toml"]
    # Cell-centred full circle.
    th = ds["theta_h"].values
    assert th[0] == pytest.approx(-np.pi + np.pi / len(th))


def test_marginals_are_normalized_and_consistent(solve):
    out = solve(DATA / "small_swing.toml")
    ds = xr.open_zarr(out / "solution.zarr").load()
    dth = float(ds.theta_h[1] - ds.theta_h[0])
    dtk = float(ds.theta_k[1] - ds.theta_k[0])
    dwh = float(ds.omega_h[1] - ds.omega_h[0])
    dwk = float(ds.omega_k[1] - ds.omega_k[0])
    mass_theta = ds.p_theta.sum(("theta_h", "theta_k")) * dth * dtk
    mass_omega = ds.p_omega.sum(("omega_h", "omega_k")) * dwh * dwk
    np.testing.assert_allclose(mass_theta, 1.0, atol=1e-12)
    np.testing.assert_allclose(mass_omega, 1.0, atol=1e-12)
    np.testing.assert_allclose(ds.p_theta.sum("theta_k") * dtk, ds.p_theta_h, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(ds.p_theta.sum("theta_h") * dth, ds.p_theta_k, rtol=1e-12, atol=1e-14)
    summary = json.loads((out / "summary.json").read_text())
    np.testing.assert_allclose(ds.time.values, summary["times"], rtol=0, atol=1e-15)
    # The knee median in summary.json is the 0.5 quantile of p_theta_k.
    pk = ds.p_theta_k.values[-1]
    median = np.degrees(_median_linear_reconstruction(pk, float(ds.theta_k[0]) - dtk / 2, dtk))
    assert median == pytest.approx(summary["quantiles"]["theta_k_deg"]["p50"][-1], abs=1e-9)


def test_full_density_and_its_marginals(solve):
    out = solve(DATA / "small_linear.toml")
    ds = xr.open_zarr(out / "solution.zarr").load()
    assert ds["p"].dims == ("time", "theta_h", "theta_k", "omega_h", "omega_k")
    dwh = float(ds.omega_h[1] - ds.omega_h[0])
    dwk = float(ds.omega_k[1] - ds.omega_k[0])
    np.testing.assert_allclose(ds.p.sum(("omega_h", "omega_k")) * dwh * dwk, ds.p_theta, rtol=1e-12, atol=1e-14)
    summary = json.loads((out / "summary.json").read_text())
    # Mean of theta_h from the full density equals summary.json's moment.
    dth = float(ds.theta_h[1] - ds.theta_h[0])
    mean_th = float((ds.p_theta_h[-1] * ds.theta_h).sum() * dth)
    assert mean_th == pytest.approx(summary["moments"]["mean"][-1][0], abs=1e-12)
    assert summary["mass"]["max_abs_error_before_renorm"] < 1e-3


def _median_linear_reconstruction(m: np.ndarray, lo: float, d: float) -> float:
    """Median of a marginal under the documented piecewise-linear reconstruction (central
    slopes, one-sided at the ends, limited to keep the cell's density >= 0), written
    independently of the Rust code."""
    n = len(m)
    s = np.empty(n)
    for j in range(n):
        a = m[j - 1] if j > 0 else m[j]
        b = m[j + 1] if j + 1 < n else m[j]
        den = 2 * d if 0 < j < n - 1 else d
        lim = 2 * max(m[j], 0.0) / d
        s[j] = np.clip((b - a) / den, -lim, lim)
    cdf = np.concatenate([[0.0], np.cumsum(m) * d])
    target = 0.5 * cdf[-1]
    j = int(np.searchsorted(cdf, target) - 1)
    x0, c = lo + j * d, lo + (j + 0.5) * d
    want = target - cdf[j]
    # Mass left of x in cell j: m (x - x0) + s/2 ((x - c)^2 - (x0 - c)^2): a quadratic.
    coeffs = [s[j] / 2, m[j] - s[j] * c, -m[j] * x0 + s[j] / 2 * (c**2 - (x0 - c) ** 2) - want]
    if abs(coeffs[0]) < 1e-300:
        return x0 + want / m[j]
    roots = np.roots(coeffs)
    roots = roots[np.abs(roots.imag) < 1e-12].real
    return float(roots[(roots >= x0 - 1e-12) & (roots <= x0 + d + 1e-12)][0])
