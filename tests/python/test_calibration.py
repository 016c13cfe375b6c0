"""Calibrated uncertainty from telemetry without gyroscopes: coloured noise identified
(correlation time and intensity against the known truth), white noise kept when it is
white, the predicted peak-knee band against 200 held-out strides, the calibration
record, the written solve configs (fp-core reads the fitted gains; `fpgait mc`
simulates the same coloured SDE), and the trainer's messages."""

import json
import math
import pathlib
import tomllib

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import fpgait  # noqa: E402
from fpgait import identify  # noqa: E402
from fpgait._core import Problem  # noqa: E402
from fpgait.identify import kalman, neural_sde, synth, telemetry  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
TAU = 0.02
STRIDES = 200


@pytest.fixture(scope="module")
def colored_run(trainings):
    """Synthetic gyro-less telemetry of one walking condition (1.2 m/s, valve 0.5) with
    coloured noise (tau_c = 20 ms, seed 11), and `fpgait train` of the shipped
    examples/train.toml on it (conftest.TRAININGS)."""
    return trainings.get("colored")


@pytest.fixture(scope="module")
def white_run(trainings):
    """As `colored_run` with white noise (seed 12)."""
    return trainings.get("white")


def _true_intensity(rec):
    d = rec["recovery"]["diffusion_mean_true"]  # D33, D34, D44 over the held-out swings
    return [d[0], d[2]]


def test_colored_noise_is_identified_from_angles(colored_run):
    """tau_c and the intensity of both joints within 20 % of the truth (velocities
    differentiated from the angles). Measured: tau_c 17.8 ms, intensity -8 % / -17 %."""
    out, rec = colored_run
    assert rec["velocity_source"] == "savgol" and rec["transition"] == "angles"
    n = rec["noise"]
    assert n["kind"] == "colored", n["verdict"]
    assert n["noise_strides"] == STRIDES
    tau = n["colored"]["tau_c"]
    print("tau_c", tau, "intensity", n["colored"]["diffusion"], "truth", _true_intensity(rec))
    assert abs(tau - TAU) < 0.2 * TAU, tau
    for got, want in zip(n["colored"]["diffusion"], _true_intensity(rec)):
        assert abs(got - want) < 0.2 * want, (got, want)
    # Both likelihoods are reported; the coloured one is the larger by a clear margin.
    assert n["likelihood_ratio"] > 20 and n["p_value"] < 1e-5
    assert n["colored"]["loglik"] > n["white"]["loglik"]
    # The angle sensor's noise (0.2 deg in the synthetic telemetry) is estimated.
    for s in n["colored"]["sensor_std"]:
        assert abs(math.degrees(s) - 0.2) < 0.02


def test_written_configs_carry_the_fitted_noise(colored_run):
    out, rec = colored_run
    d = out / "model"
    cfg = tomllib.loads((d / "solve.toml").read_text())
    assert cfg["noise"] == {"kind": "colored", "tau_c": pytest.approx(rec["noise"]["colored"]["tau_c"])}
    assert cfg["model"]["description"] == "model_colored.json" and cfg["grid"]["frame"] == "moving"
    assert tomllib.loads((d / "solve_white.toml").read_text())["model"]["description"] == "model.json"
    desc = json.loads((d / "model_colored.json").read_text())
    assert desc["diffusion_gain"] == pytest.approx(rec["noise"]["gains"]["colored"])
    # fp-core applies the gains: its diffusion is the PyTorch model's with them.
    model = neural_sde.load(d / "model.safetensors", d / "model_colored.json")
    prob = Problem.from_toml((d / "solve.toml").read_text(), str(d / "solve.toml"))
    x = np.array([[-0.1, 0.7, 3.0, 5.0], [0.2, 1.0, 1.0, -2.0]])
    u = torch.full((2,), 0.5, dtype=torch.float64)
    with torch.no_grad():
        want = model.diffusion_matrix(torch.as_tensor(x), u).numpy()
    np.testing.assert_allclose(prob.evaluate(x)["diffusion"], want, rtol=1e-12)
    # The lab domain holds the predicted reach with margins: the velocity walls and the
    # angle windows lie outside every simulated path.
    reach = rec["calibration"]["population"]["reach"]
    for i, k in enumerate(("theta_h", "theta_k", "omega_h", "omega_k")):
        lo, hi = cfg["grid"][k]
        assert lo < reach["lo"][i] and hi > reach["hi"][i]
    # `fpgait mc` of the written config simulates the same coloured SDE as the trainer's
    # PyTorch paths: the peak-knee band agrees within the sampling error (~0.3 deg).
    mc = fpgait.monte_carlo(d / "solve.toml", paths=3000, substeps=10, seed=1)
    mk = mc.summary["max_knee"]
    lo, hi = rec["calibration"]["population"]["peak_knee_band_deg"]
    assert abs(mk["p05_deg"] - lo) < 0.8 and abs(mk["p95_deg"] - hi) < 0.8, (mk, lo, hi)


def test_white_noise_is_kept(white_run):
    out, rec = white_run
    n = rec["noise"]
    assert n["kind"] == "white", n["verdict"]
    print("white intensity", n["white"]["diffusion"], "truth", _true_intensity(rec), n["verdict"])
    for got, want in zip(n["white"]["diffusion"], _true_intensity(rec)):
        assert abs(got - want) < 0.2 * want, (got, want)
    cfg = tomllib.loads((out / "model" / "solve.toml").read_text())
    assert cfg.get("noise", {}).get("kind", "white") == "white"
    assert cfg["model"]["description"] == "model.json"


def test_peak_knee_band_covers_held_out_strides(white_run):
    """The predicted 5-95 % band of the peak knee flexion (paths from the solve config's
    toe-off distribution through the identified SDE) covers 85-95 % of 200 strides it
    never saw, and its width is within 20 % of the true SDE's."""
    out, rec = white_run
    pop = rec["calibration"]["population"]
    lo, hi = pop["peak_knee_band_deg"]
    held = synth.synthesize(strides=200, speeds=(1.2,), valves=(0.5,), seed=99)
    peaks = np.array([np.degrees(held.theta_k[idx].max()) for idx in held.segments()])
    covered = float(np.mean((peaks >= lo) & (peaks <= hi)))
    # The truth's band: the true SDE from the true toe-off distribution.
    truth = held.metadata["truth"]
    prior = neural_sde.TwoLinkPrior(truth["model"])
    rng = np.random.default_rng(5)
    x0 = synth.toe_off_mean(1.2) + synth.TOE_OFF_STD * rng.standard_normal((8000, 4))
    paths = neural_sde.simulate(
        prior,
        neural_sde.prior_cholesky(prior, truth["torque_std"]),
        torch.as_tensor(x0),
        torch.full((8000,), 0.5, dtype=torch.float64),
        0.44,
        0.005,
        5,
        torch.Generator().manual_seed(5),
    ).numpy()
    t_lo, t_hi = np.percentile(np.degrees(paths[:, :, 1].max(axis=0)), [5, 95])
    print(f"predicted [{lo:.2f}, {hi:.2f}] covers {covered:.3f}; truth [{t_lo:.2f}, {t_hi:.2f}]")
    assert 0.85 <= covered <= 0.95, covered
    assert abs((hi - lo) - (t_hi - t_lo)) < 0.2 * (t_hi - t_lo)


def test_calibration_record_and_figure(colored_run):
    out, rec = colored_run
    cal = rec["calibration"]
    assert cal["strides"] == STRIDES // 5
    for name in ("knee", "hip"):
        assert len(cal["coverage_by_phase"][name]) == 10
        assert 0.8 <= cal["coverage"][name] <= 1.0
    pk = cal["peak_knee_deg"]
    assert sum(pk["pit_histogram"]) == cal["strides"] and 0 < pk["crps_deg"] < 2
    assert cal["verdict"].startswith(("calibrated", "NOT CALIBRATED"))
    assert (out / "model" / "calibration.png").stat().st_size > 10_000
    head = (out / "model" / "solve.toml").read_text().split("[grid]")[0]
    assert "Calibration:" in head and "coloured noise" in head


def test_flags_name_what_is_off():
    from fpgait.identify.calibration import flags, verdict

    cal = {
        "strides": 30,
        "coverage": {"knee": 0.6, "hip": 0.9},
        "coverage_by_phase": {"knee": [0.9] * 5 + [0.4] + [0.9] * 4, "hip": [0.9] * 10},
        "peak_knee_deg": {"observed_std": 2.0},
        "population": {"peak_knee_std_deg": 5.0, "observed_std_deg": 2.0, "observed_strides": 30},
    }
    f = flags(cal)
    assert any("knee's 5-95 % band covers only 40%" in s and "50%-60%" in s for s in f)
    assert any("2.50x the observed" in s for s in f)
    cal["flags"] = f
    assert verdict(cal).startswith("NOT CALIBRATED")


def test_kalman_filter_recovers_the_noise_with_the_true_drift(colored_run):
    """The estimator alone: with the true drift and the true diffusion shape, the noise
    parameters of the coloured telemetry's 160 training strides (measured: tau_c 19.5 ms,
    gains 1.010 / 1.031; on other subsets of 80-200 strides tau_c 18.2-21.6 ms and gains
    within 8 %: the sampling error)."""
    out, rec = colored_run
    tel = telemetry.read_telemetry(out / "tel" / "telemetry.csv")
    truth = tel.metadata["truth"]
    prior = neural_sde.TwoLinkPrior(truth["model"])

    class Truth(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.drift = torch.nn.Linear(1, 1)  # no drift parameters are fitted here
            self.diffusion_gain = [1.0, 1.0]
            self.chol = neural_sde.prior_cholesky(prior, truth["torque_std"])

        def accel(self, x, u):
            return prior(x, u)

        def cholesky(self, x, u):
            return self.chol(x, u)

    st = kalman.strides_of(tel, rec["split"]["train_strides"])
    _, p = kalman.fit(
        Truth(),
        st,
        colored=True,
        steps=40,
        train_drift=False,
        start=kalman.NoiseParams([0.8, 0.8], [0.003, 0.003], 0.01),
    )
    assert abs(p.tau_c - TAU) < 0.1 * TAU, p
    for g in p.gain:
        assert abs(g - 1.0) < 0.05, p
    for s in p.sensor_std:
        assert abs(math.degrees(s) - 0.2) < 0.005, p


def test_solve_section_errors_name_what_is_missing(tmp_path):
    import pandas as pd

    synth.write(tmp_path / "tel", strides=3, speeds=(1.2,), valves=(0.5,), seed=1)
    df = pd.read_csv(tmp_path / "tel" / "telemetry.csv", comment="#").drop(columns=["speed"])
    df.to_csv(tmp_path / "nospeed.csv", index=False)
    cfg = (ROOT / "examples" / "train.toml").read_text()
    with pytest.raises(identify.IdentifyError) as e:
        identify.train_from_config(ROOT / "examples" / "train.toml", tmp_path / "m", telemetry=tmp_path / "nospeed.csv")
    msg = str(e.value)
    assert "[solve] speed = 1.2: the telemetry has no `speed` column" in msg and "np." not in msg
    bad = tmp_path / "train.toml"
    bad.write_text(cfg.replace("valve = 0.5\nspeed = 1.2", "valve = 0.3"))
    with pytest.raises(identify.IdentifyError) as e:
        identify.train_from_config(bad, tmp_path / "m", telemetry=tmp_path / "tel" / "telemetry.csv")
    msg = str(e.value)
    assert "[solve] valve = 0.3: only 0 strides" in msg and "valves present: 0.5" in msg and "np." not in msg
