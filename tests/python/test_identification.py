"""Identification: telemetry readers and their errors, the Neural SDE trained on
labelled synthetic telemetry (recovery of drift and diffusion against the known truth,
FP knee marginal with the learned vs the true model), Rust/PyTorch MLP parity, and the
1-DOF kernel-regression driver with the Kramers–Moyal comparison."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import fpgait  # noqa: E402
from fpgait import identify  # noqa: E402
from fpgait._core import Problem  # noqa: E402
from fpgait.identify import neural_sde, telemetry  # noqa: E402

# ---------------------------------------------------------------------------------------
# Telemetry in


def _gait(n_strides=4, rate=200.0):
    """A smooth gait-like trace: hip sinusoid, knee with a stance bump and a 60 deg swing peak."""
    t = np.arange(int(n_strides * 1.1 * rate)) / rate
    ph = (t / 1.1) % 1.0
    hip = 20 * np.sin(2 * np.pi * ph)
    knee = 15 * np.exp(-(((ph - 0.15) / 0.06) ** 2)) + 60 * np.exp(-(((ph - 0.72) / 0.09) ** 2)) + 3
    return t, hip, knee


def test_csv_and_parquet_round_trip_with_mapping_flip_and_savgol(tmp_path):
    import pandas as pd

    t, hip, knee = _gait()
    df = pd.DataFrame({"t_s": t, "HipFlex": hip, "KneeExt": -knee, "valve": 0.4})
    df.to_csv(tmp_path / "g.csv", index=False)
    df.to_parquet(tmp_path / "g.parquet")
    mapping = {"time": "t_s", "theta_h_deg": "HipFlex", "theta_k_deg": "KneeExt"}
    a = telemetry.read_telemetry(tmp_path / "g.csv", columns=mapping, flip=["theta_k"])
    b = telemetry.read_telemetry(tmp_path / "g.parquet", columns=mapping, flip=["theta_k"])
    np.testing.assert_allclose(a.theta_k, np.radians(knee), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.theta_h, b.theta_h)
    assert a.velocity_source == "savgol"
    # The Savitzky-Golay rate against the analytic derivative of the hip sinusoid, away
    # from the ends: cubic fit over 50 ms of a 1.1 s period, error ~1e-3 relative.
    exact = np.radians(20 * 2 * np.pi / 1.1 * np.cos(2 * np.pi * ((t / 1.1) % 1.0)))
    inner = slice(20, -20)
    assert np.max(np.abs(a.omega_h[inner] - exact[inner])) < 2e-3 * np.max(np.abs(exact))
    # Swing detected from the knee trace: one segment per complete stride, around the big peak.
    segs = a.segments()
    assert 3 <= len(segs) <= 4
    for idx in segs:
        assert np.degrees(a.theta_k[idx]).max() > 55
        assert np.degrees(a.theta_k[idx[0]]) < 40  # starts on the rise (toe-off)


def test_bad_telemetry_errors_name_the_problem(tmp_path):
    import pandas as pd

    t, hip, knee = _gait(2)
    base = pd.DataFrame({"time": t, "theta_h_deg": hip, "theta_k_deg": knee})

    def err(df, **kw):
        p = tmp_path / "bad.csv"
        df.to_csv(p, index=False)
        with pytest.raises(telemetry.TelemetryError) as e:
            telemetry.read_telemetry(p, **kw)
        return str(e.value)

    assert "missing column `theta_k_deg`" in err(base.drop(columns=["theta_k_deg"]))
    back = base.copy()
    back.loc[50, "time"] = back.loc[48, "time"]
    assert "not strictly increasing at row 50" in err(back)
    nan = base.copy()
    nan.loc[100:105, "theta_h_deg"] = np.nan
    msg = err(nan)
    assert "theta_h" in msg and "6" in msg and "100..105" in msg
    short = base.copy()
    short.loc[100, "theta_h_deg"] = np.nan  # one sample: interpolated, not an error
    p = tmp_path / "ok.csv"
    short.to_csv(p, index=False)
    assert np.isfinite(telemetry.read_telemetry(p).theta_h).all()
    rad = base.rename(columns={"theta_k_deg": "theta_k"})  # degrees in a radian column
    assert "is it in degrees" in err(rad)
    ph = base.assign(phase="flying")
    assert "`phase` row 0" in err(ph)
    assert "flip=['theta_x']: can flip only" in err(base, flip=["theta_x"])
    assert "column `valve` must be finite and in [0, 1]" in err(base.assign(valve=1.5))


def test_opensim_mot_reader(tmp_path):
    t, hip, knee = _gait(3)
    lines = [
        "Coordinates",
        "version=1",
        f"nRows={len(t)}",
        "nColumns=4",
        "inDegrees=yes",
        "endheader",
        "time\thip_flexion_r\tknee_angle_r\tankle_angle_r",
    ]
    # gait2392 convention: knee flexion negative.
    lines += [f"{a:.5f}\t{b:.6f}\t{-c:.6f}\t0.0" for a, b, c in zip(t, hip, knee)]
    p = tmp_path / "walk.mot"
    p.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match="flip"):
        telemetry.read_telemetry(p)
    tel = telemetry.read_telemetry(p, flip=["theta_k"])
    np.testing.assert_allclose(tel.theta_k, np.radians(knee), atol=1e-6)
    np.testing.assert_allclose(tel.theta_h, np.radians(hip), atol=1e-6)
    assert tel.metadata["source"] == "opensim" and len(tel.segments()) >= 2
    # inDegrees=no: radians as they are.
    rad = [ln.replace("inDegrees=yes", "inDegrees=no") for ln in lines[:7]]
    rad += [f"{a:.5f}\t{math.radians(b):.8f}\t{math.radians(c):.8f}\t0.0" for a, b, c in zip(t, hip, knee)]
    p2 = tmp_path / "walk_rad.sto"
    p2.write_text("\n".join(rad) + "\n")
    np.testing.assert_allclose(telemetry.read_telemetry(p2).theta_k, np.radians(knee), atol=1e-7)
    # No unit in the header, or a missing coordinate: errors.
    p3 = tmp_path / "nounit.mot"
    p3.write_text("\n".join([ln for ln in lines if not ln.startswith("inDegrees")]) + "\n")
    with pytest.raises(telemetry.TelemetryError, match="inDegrees"):
        telemetry.read_telemetry(p3)
    with pytest.raises(telemetry.TelemetryError, match="no column `hip_flexion_l`"):
        telemetry.read_telemetry(p, hip="hip_flexion_l")


# ---------------------------------------------------------------------------------------
# Neural SDE on synthetic telemetry with a known truth


@pytest.fixture(scope="module")
def trained(trainings):
    """Synthetic telemetry (3 speeds x 3 valves x 8 strides) and a Neural SDE trained on
    it through `fpgait train`'s config path (the shipped examples/train.toml;
    conftest.TRAININGS)."""
    return trainings.get("nsde")


def fpgait_root():
    import pathlib

    return pathlib.Path(__file__).resolve().parents[2]


def test_synthetic_telemetry_is_labelled_and_reads_back(trained):
    out, _ = trained
    tel = telemetry.read_telemetry(out / "tel" / "telemetry.csv")
    assert tel.metadata["synthetic"] is True and "truth" in tel.metadata
    assert len(tel.segments()) == 72 and tel.velocity_source == "recorded"
    assert sorted(set(tel.valve)) == [0.2, 0.5, 0.8]
    assert "SYNTHETIC" in (out / "tel" / "README.txt").read_text()


def test_neural_sde_recovers_drift_and_diffusion(trained):
    """Relative RMSE on the held-out strides' states (the data-dense region). Bounds:
    measured 0.11/0.09 (drift) and 0.05-0.07 (diffusion) with 108 strides; with 72 strides
    the sampling error of the diffusion (one 2x2 covariance per ~1500 increments, a
    smooth 3-output net) is ~5 %, and the drift error is set by the increment noise
    (sqrt(2 D / dt) ~ 25 rad/s^2 per sample vs |a| ~ 100-200 rad/s^2). The prior alone
    is 83-96 % off: the network learned the valve-dependent damping."""
    _, rec = trained
    r = rec["recovery"]
    assert min(r["prior_drift_relative_rmse"]) > 0.7
    assert max(r["drift_relative_rmse"]) < 0.2, r
    assert max(r["diffusion_relative_rmse"]) < 0.12, r
    # The diffusion is not shrunk (the trajectory-MSE failure mode): mean within 5 %.
    for got, want in zip(r["diffusion_mean_learned"], r["diffusion_mean_true"]):
        assert abs(got - want) < 0.05 * abs(want)
    assert set(rec["whiteness"]) == {"hip", "knee"}


def test_residuals_of_the_true_drift_are_white(trained):
    """The residual definition and the synthetic data are consistent: subtracting the
    true drift leaves white residuals (both joints, level 0.01). (The learned model's
    residuals keep its ~10-15 % drift error, which the periodogram test can detect.)"""
    out, rec = trained
    tel = telemetry.read_telemetry(out / "tel" / "telemetry.csv")
    truth = tel.metadata["truth"]
    prior = neural_sde.TwoLinkPrior(truth["model"])

    class Truth:
        accel = staticmethod(lambda x, u: prior(x, u))

    strides = rec["split"]["validation_strides"] + rec["split"]["train_strides"][:20]
    for name, w in identify.residual_whiteness(Truth(), tel, strides).items():
        assert w.white, (name, w.verdict)


def test_rust_mlp_matches_pytorch(trained):
    out, _ = trained
    model = neural_sde.load(out / "model" / "model.safetensors")
    prob = Problem.from_toml((out / "model" / "solve.toml").read_text(), str(out / "model" / "solve.toml"))
    rng = np.random.default_rng(0)
    X = np.column_stack(
        [rng.uniform(-0.4, 0.7, 400), rng.uniform(0.0, 1.3, 400), rng.uniform(-1, 5, 400), rng.uniform(-6, 8, 400)]
    )
    ev = prob.evaluate(X)
    u = torch.full((400,), 0.5, dtype=torch.float64)
    with torch.no_grad():
        a = model.accel(torch.as_tensor(X), u).numpy()
        d = model.diffusion_matrix(torch.as_tensor(X), u).numpy()
    # The issue asks 1e-6 relative; exported float64 and the same operations give
    # agreement to rounding (measured ~1e-15), which is what is asserted.
    assert np.max(np.abs(ev["accel"] - a) / np.maximum(np.abs(a), 1.0)) < 1e-12
    assert np.max(np.abs(ev["diffusion"] - d) / np.maximum(np.abs(d), 1e-3)) < 1e-12
    # Far from the data the learned drift is the pendulum prior.
    far = np.array([[2.8, 0.5, 0.0, 0.0]])
    with torch.no_grad():
        prior = model.prior(torch.as_tensor(far), u[:1]).numpy()
    np.testing.assert_allclose(prob.evaluate(far)["accel"], prior, rtol=1e-8)


def test_fp_knee_marginal_learned_vs_true(trained):
    """The FP knee marginal at the time of the maximum median knee angle, learned vs true
    model, same grid (reduced from the written configs to keep CI short)."""
    import tomllib

    out, _ = trained

    def shrink(path):
        cfg = tomllib.loads(path.read_text())
        cfg["grid"]["n"] = [24, 24, 16, 16]
        for key in ("file", "description"):
            if key in cfg["model"]:
                cfg["model"][key] = str(path.parent / cfg["model"][key])
        return cfg

    true = fpgait.solve(shrink(out / "model" / "solve_truth.toml"))
    learned = fpgait.solve(shrink(out / "model" / "solve.toml"))
    med = np.array(true.summary["quantiles"]["theta_k_deg"]["p50"])
    k = int(np.argmax(med))
    ds = true.to_xarray()
    pt = ds["p_theta_k"].isel(time=k).values
    pl = learned.to_xarray()["p_theta_k"].isel(time=k).values
    dth = float(np.diff(ds["theta_k"].values)[0])
    assert abs(np.sum(pt) * dth - 1.0) < 0.05  # (window exits aside) a density
    l1 = float(np.sum(np.abs(pt - pl)) * dth)
    print(f"knee marginal L1 at t = {true.summary['times'][k]:.3f} s: {l1:.4f}")
    assert l1 < 0.13, l1  # measured 0.095 (72 strides); grid and training noise both in it
    # And the median knee peak agrees within 2 degrees.
    med_l = np.array(learned.summary["quantiles"]["theta_k_deg"]["p50"])
    assert abs(med_l.max() - med.max()) < 2.0


def test_tabulated_network_runs_the_same_monte_carlo(trained):
    """`model.tabulate` on the trained network: the Monte Carlo (same seed, so the same
    random numbers) gives the exact network's knee quantiles and limit-state probability
    to within the tabulation's effect, and the summary reports the measured error."""
    import tomllib

    out, _ = trained
    path = out / "model" / "solve.toml"
    cfg = tomllib.loads(path.read_text())
    for key in ("file", "description"):
        if key in cfg["model"]:
            cfg["model"][key] = str(path.parent / cfg["model"][key])
    tab = {**cfg, "model": {**cfg["model"], "tabulate": [24, 24, 24, 24]}}
    runs = [fpgait.monte_carlo(c, paths=2048, seed=3, substeps=2, threads=2) for c in (cfg, tab)]
    exact, tabulated = (r.summary for r in runs)
    assert "model_tabulation" not in exact
    rep = tabulated["model_tabulation"]
    assert rep["nodes"] == [24, 24, 24, 24] and rep["samples"] == 4096
    print(
        f"tabulation error: drift {rep['max_accel_error']:.3g} of {rep['accel_scale']:.3g} rad/s^2, D {rep['max_diffusion_error']:.3g} of {rep['diffusion_scale']:.3g}"
    )
    # Measured: 0.76 of 59.6 rad/s^2 (1.3 %) in the drift, 0.014 of 4.3 (0.33 %) in D.
    assert rep["max_accel_error"] < 0.025 * rep["accel_scale"]
    assert rep["max_diffusion_error"] < 0.007 * rep["diffusion_scale"]
    med = [np.array(s["quantiles"]["theta_k_deg"]["p50"]) for s in (exact, tabulated)]
    gap = float(np.max(np.abs(med[0] - med[1])))
    print(f"knee median gap {gap:.4f} deg")
    assert gap < 0.25, gap  # measured 0.12 deg (drift error 1.3 % of its scale, D 0.3 %)
    # The largest knee angle over the swing: measured 0.013 deg apart at most in its
    # quantiles, and the same paths outside the band (7 of 2048).
    mk = [s["max_knee"] for s in (exact, tabulated)]
    for q in ("p05_deg", "p50_deg", "p95_deg"):
        assert abs(mk[0][q] - mk[1][q]) < 0.05, (q, mk)
    outside = [round(m["probability_outside"] * 2048) for m in mk]
    assert abs(outside[0] - outside[1]) <= 2, outside


def test_export_round_trip_and_description(trained):
    out, _ = trained
    desc = json.loads((out / "model" / "model.json").read_text())
    assert desc["format"] == "fpgait-neural-sde" and desc["inputs"][-1] == "u"
    assert desc["prior"]["kind"] == "two_link" and desc["drift"]["layers"] == ["drift.0", "drift.2", "drift.4"]
    for name in ("fig3_forecast.png", "residual_acf.png", "training.json", "solve.toml"):
        assert (out / "model" / name).stat().st_size > 0


def test_train_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "t.toml"
    bad.write_text('[data]\ntelemetry = "x.csv"\n[prior]\nkind = "two_link"\n[training]\nepoch = 3\n')
    with pytest.raises(identify.IdentifyError, match="training.epoch"):
        identify.train_from_config(bad, tmp_path / "o")
    bad.write_text('[data]\ntelemetry = "x.csv"\n')
    with pytest.raises(identify.IdentifyError, match=r"missing \[prior\]"):
        identify.train_from_config(bad, tmp_path / "o")
    bad.write_text('[data]\ntelemetry = "x.csv"\n[prior]\nkind = "two_link"\nthigh = { mass = -1 }\n')
    with pytest.raises(identify.IdentifyError, match="model.thigh"):
        identify.train_from_config(bad, tmp_path / "o")


# ---------------------------------------------------------------------------------------
# Kernel regression driver (1-DOF hip) and the Kramers–Moyal comparison


def test_identify_cli_writes_a_table_model_that_solves(trained, tmp_path):
    out, _ = trained
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "fpgait.cli",
            "identify",
            str(out / "tel" / "telemetry.csv"),
            "--prior",
            str(out / "tel" / "prior_1dof.toml"),
            "--out",
            str(tmp_path / "hip"),
            "--n",
            "48",
            "32",
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    rec = json.loads((tmp_path / "hip" / "identify.json").read_text())
    c = rec["comparison"]
    # Both estimators see the same within-stride samples. Measured: kernel regression 0.90,
    # Kramers-Moyal 0.88 rad/s^2 from the cell means, 1.28 between them, rms acceleration
    # 10.5 rad/s^2 (with the strides concatenated for `km`, the stride jumps made it 17).
    assert c["cells"] > 10
    assert c["kernel_rmse_vs_cell_means"] < 0.15 * c["rms_acceleration"]
    assert c["kramers_moyal_rmse_vs_cell_means"] < 0.15 * c["rms_acceleration"]
    assert c["kernel_vs_kramers_moyal_rmse"] < 0.2 * c["rms_acceleration"]
    sol = fpgait.solve(tmp_path / "hip" / "solve.toml")
    assert sol.summary["model"] == "table"
    assert (tmp_path / "hip" / "fig2_acceleration.png").stat().st_size > 0


def test_torch_threads_stay_within_a_cgroup_cpu_quota(tmp_path):
    """A container's CPU quota caps PyTorch's threads (its default is the machine's
    cores, which oversubscribes the quota); no quota, or an unreadable one, leaves the
    affinity mask."""
    import os

    cores = len(os.sched_getaffinity(0))
    (tmp_path / "v2").mkdir()
    (tmp_path / "v2" / "cpu.max").write_text("50000 100000\n")
    assert fpgait._extras.cpu_budget(tmp_path / "v2") == 1
    (tmp_path / "v2" / "cpu.max").write_text("max 100000\n")
    assert fpgait._extras.cpu_budget(tmp_path / "v2") == cores
    (tmp_path / "v1" / "cpu").mkdir(parents=True)
    (tmp_path / "v1" / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (tmp_path / "v1" / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert fpgait._extras.cpu_budget(tmp_path / "v1") == 1
    assert fpgait._extras.cpu_budget(tmp_path / "none") == cores
    assert torch.get_num_threads() <= fpgait._extras.cpu_budget()
