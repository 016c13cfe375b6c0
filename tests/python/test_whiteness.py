"""Residual whiteness (paper §4): white residuals are accepted, exponentially
correlated ones are flagged with tau_c recovered; the chi-squared tail against table
values; bad input is refused with a message."""

import math

import numpy as np
import pytest
from fpgait.identify.whiteness import autocorrelation, chi2_sf, cumulative_periodogram_test, whiteness


def test_chi2_tail_matches_tables():
    # Percentage points of chi-squared (Abramowitz & Stegun, Table 26.8).
    assert chi2_sf(18.307, 10) == pytest.approx(0.05, abs=2e-5)
    assert chi2_sf(3.940, 10) == pytest.approx(0.95, abs=2e-4)
    assert chi2_sf(6.635, 1) == pytest.approx(0.01, abs=2e-5)
    assert chi2_sf(37.566, 20) == pytest.approx(0.01, abs=2e-5)


def test_white_residuals_are_accepted():
    rng = np.random.default_rng(11)
    accepted = 0
    for _ in range(20):
        r = rng.standard_normal(4000) * 3.0
        rep = whiteness(r, dt=0.005, lags=20, alpha=0.01)
        accepted += rep.white
    # Two level-0.01 tests: a false rejection rate near 2 %; at most 2 of 20 here.
    assert accepted >= 18
    rep = whiteness(np.random.default_rng(1).standard_normal(4000), dt=0.005)
    assert rep.white and rep.config == {"noise": {"kind": "white"}}
    assert "adequate" in rep.verdict


@pytest.mark.parametrize("tau_c", [0.02, 0.05])
def test_exponentially_correlated_residuals_are_flagged_with_tau_c(tau_c):
    dt, n, d = 0.005, 40_000, 0.4
    rng = np.random.default_rng(5)
    phi = math.exp(-dt / tau_c)
    var = d / tau_c  # C(0) = D / tau_c
    e = rng.standard_normal(n) * math.sqrt(var * (1 - phi * phi))
    x = np.empty(n)
    x[0] = rng.standard_normal() * math.sqrt(var)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    rep = whiteness(x, dt=dt, lags=40)
    assert not rep.white
    assert rep.tau_c == pytest.approx(tau_c, rel=0.10), rep.tau_c
    assert rep.diffusion == pytest.approx(d, rel=0.15), rep.diffusion
    assert rep.config["noise"]["kind"] == "colored"
    assert "telegraph" in rep.verdict


def test_periodogram_test_and_acf_basics():
    x = np.sin(np.arange(2000) * 0.3)
    d, p = cumulative_periodogram_test(x)
    assert p < 1e-6 and d > 0.4
    rho = autocorrelation(np.random.default_rng(0).standard_normal(1000), 5)
    assert rho[0] == pytest.approx(1.0)


def test_bad_residuals_are_refused():
    with pytest.raises(ValueError, match="non-finite value at index 3"):
        whiteness([1.0, 2.0, 0.5, float("nan"), 1.0] * 10, dt=0.01, lags=5)
    with pytest.raises(ValueError, match="dt"):
        whiteness(np.ones(100), dt=0.0)
    with pytest.raises(ValueError, match="max_lag"):
        whiteness(np.random.default_rng(0).standard_normal(10), dt=0.01, lags=20)


def test_whiteness_subcommand(tmp_path):
    import json
    import subprocess
    import sys

    rng = np.random.default_rng(2)
    f = tmp_path / "res.csv"
    np.savetxt(f, np.c_[np.arange(3000) * 0.005, rng.standard_normal(3000)], delimiter=",", header="t,r", comments="")
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpgait.cli",
            "whiteness",
            str(f),
            "--dt",
            "0.005",
            "--column",
            "r",
            "--json",
            str(tmp_path / "w.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "adequate" in out.stdout
    assert json.loads((tmp_path / "w.json").read_text())["white"] is True
    bad = subprocess.run(
        [sys.executable, "-m", "fpgait.cli", "whiteness", str(f), "--dt", "0.005", "--column", "q"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 1 and "columns are t, r" in bad.stdout


def test_kernel_regression_from_python_feeds_a_table_model(tmp_path):
    """Fig. 2 from Python: samples of a damped oscillator (truth: damping 3) in a patch
    of the phase plane, prior damping 0.8; the estimate follows the data there and the
    prior elsewhere, and the written table solves with `model.kind = "table"`."""
    import fpgait

    prior = {
        "grid": {"n": [32, 32], "omega": [-6.0, 6.0]},
        "model": {"kind": "linear", "stiffness": [4.0], "damping": [0.8]},
        "noise": {"kind": "white", "diffusion": 0.4},
        "initial": {"kind": "gaussian", "mean": [0.0, 0.0], "std": [0.2, 0.5]},
        "time": {"t_end": 0.05, "dt": 0.01},
    }
    rng = np.random.default_rng(4)
    th = rng.uniform(-0.6, 0.6, 8000)
    w = rng.uniform(-2.5, 2.5, 8000)
    a = -4.0 * th - 3.0 * w + 0.1 * rng.standard_normal(th.size)
    table = tmp_path / "kr.npz"
    out = fpgait.kernel_regression(prior, np.c_[th, w], a, table=table)
    assert out["a3"].shape == (32, 32) and len(out["bandwidth"]) == 2
    thc = -np.pi + (np.arange(32) + 0.5) * 2 * np.pi / 32
    wc = -6.0 + (np.arange(32) + 0.5) * 12 / 32
    T, W = np.meshgrid(thc, wc, indexing="ij")
    truth, pri = -4 * T - 3 * W, -4 * T - 0.8 * W
    dense = out["weight"] > 0.95
    far = out["n_eff"] < 1e-8
    assert dense.sum() > 10 and far.sum() > 100
    rel = np.sqrt(np.mean((out["a3"][dense] - truth[dense]) ** 2) / np.mean(truth[dense] ** 2))
    assert rel < 0.05, rel
    np.testing.assert_allclose(out["a3"][far], pri[far], atol=1e-9)
    np.testing.assert_allclose(out["d33"], 0.4)
    # The table runs through the solver.
    cfg = {**prior, "model": {"kind": "table", "file": str(table)}}
    cfg["noise"] = {"kind": "white"}
    sol = fpgait.solve(cfg)
    assert sol.summary["mass"]["max_abs_error_before_renorm"] < 1e-12
    with pytest.raises(fpgait.ConfigError, match="shape"):
        fpgait.kernel_regression(prior, np.zeros((5, 3)), np.zeros(5))
