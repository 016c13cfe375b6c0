"""Issue 4 from the user's side: Monte Carlo through the CLI and Python (same numbers),
mc.zarr opened by xarray, the report figures (existence and non-blank content), the
verdict line, Péclet maps."""

import json
import subprocess

import fpgait
import numpy as np
import pytest
import xarray as xr
from conftest import DATA

SWING = DATA / "small_swing.toml"


@pytest.fixture(scope="module")
def mc_dir(fpgait_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("mc")
    subprocess.run(
        [fpgait_bin, "mc", str(SWING), "--paths", "4000", "--seed", "3", "--out", str(out), "--quiet"], check=True
    )
    return out


def test_mc_store_opens_with_xarray_and_matches_python(mc_dir):
    ds = xr.open_zarr(mc_dir / "mc.zarr")
    for v in ("p_theta", "p_theta_h", "p_theta_k", "p_omega", "theta_k_max", "theta_k_max_deg", "exit_time"):
        assert v in ds, v
    assert ds["theta_k_max"].dims == ("path",) and ds.sizes["path"] == 4000
    s = json.loads((mc_dir / "summary.json").read_text())
    assert s["paths"] == 4000 and s["seed"] == 3 and s["method"] == "platen_weak2"
    assert s["scheme"] == "weak2" and s["step_control"]["converged"]
    # Histogram densities integrate to the fraction of paths still inside.
    d = np.deg2rad(float(ds["theta_k_deg"][1] - ds["theta_k_deg"][0]))
    mass = ds["p_theta_k"].sum("theta_k").values * d
    np.testing.assert_allclose(mass, 1.0 - np.asarray(s["exit_fraction"]), atol=1e-12)
    # Python on 1 thread: bitwise the same ensemble as the CLI on all cores.
    mc = fpgait.monte_carlo(SWING, paths=4000, seed=3, threads=1)
    np.testing.assert_array_equal(mc.paths["theta_k_max"], ds["theta_k_max"].values)
    path_vars = {v for v in ds.data_vars if ds[v].dims == ("path",)}
    assert set(mc.paths) == path_vars
    for v in path_vars:
        assert mc.to_xarray()[v].attrs == ds[v].attrs, v
    np.testing.assert_array_equal(mc.to_xarray()["p_theta_k"].values, ds["p_theta_k"].values)
    assert mc.max_knee == s["max_knee"]
    assert 0.0 <= mc.max_knee["probability_outside"] <= 1.0


def test_report_writes_nonblank_figures_and_the_verdict(solve, mc_dir, tmp_path, fpgait_bin):
    sol = solve(SWING)
    r = fpgait.report(sol, mc_dir, tmp_path / "fig")
    names = {p.name for p in r["figures"]}
    for stem in (
        "p_theta_times",
        "marginal_evolution",
        "median_band_vs_noiseless",
        "peclet",
        "max_knee_distribution",
        "fp_vs_mc_marginal",
    ):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names, stem
    import matplotlib.image as mpimg

    for p in r["figures"]:
        assert p.stat().st_size > 5000, p
        if p.suffix == ".png":
            img = mpimg.imread(p)
            # Not blank: many distinct colours and real variation.
            assert img.std() > 0.05, p
            assert len(np.unique(img.reshape(-1, img.shape[-1])[:, :3], axis=0)) > 50, p
    assert r["verdict"].startswith("limit state")
    assert "P(max knee angle outside 45-65 deg)" in r["verdict"]
    assert (tmp_path / "fig" / "verdict.txt").read_text().strip() == r["verdict"]
    # The console script dispatches `report` to the same code.
    import sys

    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpgait.cli",
            "report",
            str(sol),
            "--mc",
            str(mc_dir),
            "--out",
            str(tmp_path / "fig2"),
            "--format",
            "png",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "limit state" in out.stdout
    assert (tmp_path / "fig2" / "peclet.png").exists()


def test_peclet_maps_have_the_paper_definition():
    plane = fpgait.peclet_plane(SWING, -0.17, 0.70)
    assert plane["w_h"].shape == plane["w_k"].shape
    assert np.isfinite(plane["w_k"]).mean() > 0.9
    # Along a path: w = a dw / D with the model's a and D; signs follow the drift.
    w = fpgait.peclet_along(SWING, np.array([[-0.17, 0.70, 3.5, 6.0], [0.0, 0.9, 2.7, 2.8]]))
    assert w.shape == (2, 2) and np.all(np.isfinite(w))
    with pytest.raises(fpgait.ConfigError, match=r"shape \(n, 4\)"):
        fpgait.peclet_along(SWING, np.zeros((3, 3)))


def test_mc_rejects_zero_paths(fpgait_bin, tmp_path):
    r = subprocess.run(
        [fpgait_bin, "mc", str(SWING), "--paths", "0", "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert r.returncode == 1 and "--paths" in r.stderr


def test_spectrum_cli_python_and_figures(fpgait_bin, tmp_path):
    cfg = DATA / "small_ou_1dof.toml"
    out = tmp_path / "spec"
    subprocess.run([fpgait_bin, "spectrum", str(cfg), "--modes", "8", "--out", str(out), "--quiet"], check=True)
    rep = json.loads((out / "spectrum.json").read_text())
    assert rep["route"] == "lu" and rep["converged"] >= 8
    ev = np.asarray(rep["eigenvalues"])
    assert ev.shape[1] == 2
    mod = np.hypot(ev[:, 0], ev[:, 1])
    assert np.all(np.diff(mod) >= -1e-12), "sorted by modulus"
    assert abs(ev[0, 0]) < 1e-10 and max(rep["residuals"]) < 1e-6
    # The slowest oscillatory pair is close to mu = -0.4 +- 1.96i (first-order grid error).
    pair = ev[np.argmin(np.abs(ev[:, 0] + 0.4) + np.abs(np.abs(ev[:, 1]) - 1.96))]
    assert abs(pair[0] + 0.4) < 0.02 and abs(abs(pair[1]) - 1.96) < 0.05, pair
    for key in ("spectral_gap", "relaxation_time_s", "weyl", "mode_budget", "stationary", "oscillation_frequencies_hz"):
        assert key in rep, key
    md = xr.open_zarr(out / "modes.zarr")
    assert md.sizes["mode"] == len(ev) + 1
    d = np.deg2rad(float(md["theta_deg"][1] - md["theta_deg"][0])) * float(md["omega"][1] - md["omega"][0])
    assert float(md["p"].isel(mode=0).sum()) * d == pytest.approx(1.0, abs=1e-10)
    # Python gives the same numbers (same code, in process).
    s = fpgait.spectrum(cfg, modes=8)
    np.testing.assert_allclose(s.eigenvalues, ev[:, 0] + 1j * ev[:, 1], rtol=1e-9, atol=1e-9)
    figs = fpgait.report(out)["figures"]
    names = {p.name for p in figs}
    for stem in ("eigenvalues", "weyl_counting", "stationary_measure", "eigenmodes"):
        assert f"{stem}.png" in names, stem
    with pytest.raises(fpgait.ConfigError, match="route"):
        fpgait.spectrum(cfg, route="qr")
    # The second-order generator from Python: the pair within 5e-4 of the exact one
    # (measured 1.9e-4; upwind 9.0e-3).
    s2 = fpgait.spectrum(cfg, modes=8, generator="second_order")
    assert s2.report["generator"] == "second_order"
    exact = -0.4 + 1j * np.sqrt(16 - 0.64) / 2
    ev2 = s2.eigenvalues
    assert np.min(np.abs(ev2 - exact)) < 5e-4, ev2
    with pytest.raises(fpgait.ConfigError, match="generator"):
        fpgait.spectrum(cfg, generator="fourth")
    # The propagator route at a longer step: fewer steps, eigenvalues close to the LU's.
    sp = fpgait.spectrum(cfg, modes=4, route="propagator", propagator_dt=0.05)
    assert sp.report["route"] == "propagator" and sp.report["generator"] == "upwind"
    slow = sp.eigenvalues[np.argmin(np.abs(sp.eigenvalues - pair[0] - 1j * abs(pair[1])))]
    assert abs(slow - (pair[0] + 1j * abs(pair[1]))) < 0.03, (slow, pair)  # measured 0.019
    with pytest.raises(fpgait.ConfigError, match="propagator_dt"):
        fpgait.spectrum(cfg, route="propagator", propagator_dt=-1.0)
    # Krylov-Schur on one propagator step per application (a span of one step): the same
    # eigenvalues as on the default 0.1 s.
    assert sp.report["krylov_steps"] == 2
    sp1 = fpgait.spectrum(cfg, modes=4, route="propagator", propagator_dt=0.05, krylov_span=0.05)
    assert sp1.report["krylov_steps"] == 1
    assert np.max(np.abs(np.sort_complex(sp1.eigenvalues) - np.sort_complex(sp.eigenvalues))) < 2e-9  # 3.5e-10
    with pytest.raises(fpgait.ConfigError, match="krylov_span"):
        fpgait.spectrum(cfg, route="lu", krylov_span=0.2)
