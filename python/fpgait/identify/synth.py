"""Synthetic gait telemetry with a known truth — **synthetic, not measured data**.

Strides at several walking speeds and valve settings. Each swing phase is an
Euler–Maruyama path (1 kHz) of the two-link SDE with known parameters
(:data:`TRUTH_TOML`: Winter adult segments, hydraulic knee with valve-dependent flexion
and extension damping, generalized-torque noise); each stance phase is a smooth
prescribed pattern (the swing ends at heel strike, when the knee is back at 3 deg
extension, or at the speed's swing duration; then a cubic Hermite between the swing's end state and the next toe-off
state, plus a 15 deg stance knee-flexion bump), so angles and rates are continuous.
Toe-off states vary with speed and from stride to stride. Recorded at ``rate_hz`` with
encoder noise on the angles (0.2 deg) and gyroscope noise on the rates (0.005 rad/s, a
MEMS gyro's noise density over a 100 Hz band). Every file written says
``"synthetic": true`` and carries the truth in its metadata line.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np

from .telemetry import Telemetry, _stride_ids, write_csv

TRUTH_TOML = """\
# Truth of the synthetic telemetry (fpgait.identify.synth): SYNTHETIC, not measured.
[model]
kind = "two_link"
preset = "adult"
hip  = { damping = 0.5 }
knee = { valve = 0.5, flexion_damping = [0.05, 1.5], extension_damping = [0.5, 4.0] }

[noise]
kind = "white"
torque_std = [0.5, 0.25]
"""


def colored_truth(tau_c: float, truth_toml: str = TRUTH_TOML) -> str:
    """``truth_toml`` with its torque noise coloured: an Ornstein–Uhlenbeck force of
    correlation time ``tau_c`` (s) and the same intensity."""
    if 'kind = "white"' not in truth_toml:
        raise ValueError("the truth's [noise] must be white to be coloured")
    return truth_toml.replace('kind = "white"', f'kind = "colored"\ntau_c = {float(tau_c)!r}')


#: A "textbook" prior for identification: the same segments, generic joint damping, no
#: valve dependence. The network learns the difference.
PRIOR_TOML = """\
[model]
kind = "two_link"
preset = "adult"
hip  = { damping = 0.2 }
knee = { valve = 0.5, flexion_damping = [0.3, 0.3], extension_damping = [0.3, 0.3] }
"""


def resolve_two_link(model_toml: str) -> dict:
    """Resolved two-link parameters (``{"model", "torque_std"}``) of a ``[model]`` (+
    ``[noise]``) TOML snippet, by fp-core (presets and validation in one place)."""
    from .configs import lookup_problem

    d = tomllib.loads(model_toml)
    return lookup_problem(d["model"], d.get("noise")).two_link_parameters()


def toe_off_mean(speed: float) -> np.ndarray:
    """Mean toe-off state ``(theta_h, theta_k, omega_h, omega_k)`` at a walking speed."""
    return np.array([-0.17, 0.70, 3.5 + 1.5 * (speed - 1.2), 6.0 + 2.5 * (speed - 1.2)])


TOE_OFF_STD = np.array([0.04, 0.04, 0.25, 0.3])


def swing_duration(speed: float) -> float:
    """Longest swing at a speed (s); most end earlier, at heel strike."""
    return 0.45 - 0.10 * (speed - 1.2)


def stance_duration(speed: float) -> float:
    return 0.65 - 0.25 * (speed - 1.2)


def _hermite(t, T, p0, v0, p1, v1):
    s = t / T
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = (6 * s**2 - 6 * s) / T, (3 * s**2 - 4 * s + 1), (-6 * s**2 + 6 * s) / T, (3 * s**2 - 2 * s)
    return h00 * p0 + h10 * T * v0 + h01 * p1 + h11 * T * v1, d00 * p0 + d10 * v0 + d01 * p1 + d11 * v1


def synthesize(
    *,
    speeds=(0.9, 1.2, 1.5),
    valves=(0.2, 0.5, 0.8),
    strides=12,
    rate_hz=200.0,
    substeps=5,
    angle_noise_deg=0.2,
    velocity_noise_std=0.005,
    seed=0,
    truth_toml: str = TRUTH_TOML,
    tau_c: float | None = None,
    toe_off_std=None,
) -> Telemetry:
    """Generate the telemetry (one trial per speed x valve condition). ``tau_c``: the
    torque noise is coloured with that correlation time (:func:`colored_truth`);
    ``toe_off_std``: the stride-to-stride spread of the toe-off state (default
    :data:`TOE_OFF_STD`)."""
    import torch

    from .neural_sde import DTYPE, TwoLinkPrior, prior_cholesky, simulate

    if tau_c is not None:
        truth_toml = colored_truth(tau_c, truth_toml)
    spread = TOE_OFF_STD if toe_off_std is None else np.asarray(toe_off_std, dtype=float)
    truth = resolve_two_link(truth_toml)
    truth_tau = tomllib.loads(truth_toml).get("noise", {}).get("tau_c")
    if truth_tau is not None:
        truth["tau_c"] = float(truth_tau)
    prior = TwoLinkPrior(truth["model"])
    chol = prior_cholesky(prior, truth["torque_std"])
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    dt = 1.0 / rate_hz
    cols = {k: [] for k in ("time", "theta_h", "theta_k", "omega_h", "omega_k", "valve", "speed", "swing", "trial")}
    trial = 0
    for v in speeds:
        for u in valves:
            n_sw = int(round(swing_duration(v) / dt))
            n_st = int(round(stance_duration(v) / dt))
            x0 = toe_off_mean(v) + spread * rng.standard_normal((strides + 1, 4))
            paths = simulate(
                prior,
                chol,
                torch.as_tensor(x0[:strides], dtype=DTYPE),
                torch.full((strides,), float(u), dtype=DTYPE),
                n_sw * dt,
                dt,
                substeps,
                gen,
                tau_c=truth.get("tau_c"),
            ).numpy()
            t = 0.0
            for s in range(strides):
                sw = paths[:, s, :]  # (n_sw + 1, 4): toe-off .. the longest swing
                # Heel strike: the knee back to 3 deg extension after its peak (the swing
                # ends there; at stiff valves it ends by time, still flexed).
                pk = int(np.argmax(sw[:, 1]))
                ext = np.flatnonzero(sw[pk:, 1] < math.radians(3.0))
                if ext.size:
                    sw = sw[: pk + ext[0] + 1]
                n_sw_s = len(sw) - 1
                # Swing samples 0..n_sw-1, then stance from heel strike to the next toe-off.
                end = sw[-1]
                nxt = x0[s + 1]
                ts = np.arange(n_st) * dt
                st = np.zeros((n_st, 4))
                for j in range(2):
                    pos, vel = _hermite(ts, n_st * dt, end[j], end[2 + j], nxt[j], nxt[2 + j])
                    st[:, j], st[:, 2 + j] = pos, vel
                # Stance knee flexion bump over the first 60 % of stance.
                tb = 0.6 * n_st * dt
                inb = ts < tb
                amp = math.radians(15.0)
                st[inb, 1] += amp * np.sin(math.pi * ts[inb] / tb) ** 2
                st[inb, 3] += amp * math.pi / tb * np.sin(2 * math.pi * ts[inb] / tb)
                block = np.concatenate([sw[:-1], st])
                n = len(block)
                cols["time"].append(t + np.arange(n) * dt)
                for j, name in enumerate(("theta_h", "theta_k", "omega_h", "omega_k")):
                    cols[name].append(block[:, j])
                cols["valve"].append(np.full(n, u))
                cols["speed"].append(np.full(n, v))
                cols["swing"].append(np.r_[np.ones(n_sw_s, bool), np.zeros(n_st, bool)])
                cols["trial"].append(np.full(n, trial))
                t += n * dt
            trial += 1
    c = {k: np.concatenate(v) for k, v in cols.items()}
    n = len(c["time"])
    c["theta_h"] = c["theta_h"] + math.radians(angle_noise_deg) * rng.standard_normal(n)
    c["theta_k"] = c["theta_k"] + math.radians(angle_noise_deg) * rng.standard_normal(n)
    c["omega_h"] = c["omega_h"] + velocity_noise_std * rng.standard_normal(n)
    c["omega_k"] = c["omega_k"] + velocity_noise_std * rng.standard_normal(n)
    meta = {
        "synthetic": True,
        "generator": "fpgait.identify.synth",
        "truth": truth,
        "truth_toml": truth_toml,
        "rate_hz": rate_hz,
        "em_substeps": substeps,
        "angle_noise_deg": angle_noise_deg,
        "velocity_noise_std": velocity_noise_std,
        "speeds": list(speeds),
        "valves": list(valves),
        "strides_per_condition": strides,
        "seed": seed,
        "toe_off_std": [float(v) for v in spread],
    }
    trial_arr = c["trial"].astype(np.int64)
    return Telemetry(
        time=c["time"],
        theta_h=c["theta_h"],
        theta_k=c["theta_k"],
        omega_h=c["omega_h"],
        omega_k=c["omega_k"],
        valve=c["valve"],
        speed=c["speed"],
        trial=trial_arr,
        swing=c["swing"],
        stride=_stride_ids(c["swing"], trial_arr),
        velocity_source="recorded",
        metadata=meta,
    )


def write(out: str | Path, *, gyro: bool = True, **kwargs) -> Path:
    """Synthesize and write ``out/telemetry.csv`` (+ ``truth.toml``, ``prior.toml``).
    ``gyro=False`` leaves the rate columns out, as from a motion-capture lab: readers then
    differentiate the angles."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tel = synthesize(**kwargs)
    if not gyro:
        tel.metadata["velocity_noise_std"] = None
    path = out / "telemetry.csv"
    write_csv(tel, path, rates=gyro)
    (out / "truth.toml").write_text(tel.metadata["truth_toml"])
    (out / "prior.toml").write_text(PRIOR_TOML)
    (out / "prior_1dof.toml").write_text(PRIOR_1DOF_TOML)
    (out / "README.txt").write_text(
        "SYNTHETIC gait telemetry written by fpgait.identify.synth (not measured data).\n"
        "telemetry.csv: fpgait telemetry schema; first line = JSON metadata with the truth.\n"
        "truth.toml: the two-link SDE the swing phases were simulated from.\n"
        "prior.toml: a textbook two-link prior for `fpgait train`; prior_1dof.toml: the\n"
        "single-link hip prior for `fpgait identify`.\n"
        + json.dumps({k: v for k, v in tel.metadata.items() if k != "truth_toml"}, indent=1)
        + "\n"
    )
    return path


#: 1-DOF hip prior for ``fpgait identify`` (single-link pendulum, Winter thigh).
PRIOR_1DOF_TOML = """\
[model]
kind = "single_link"
preset = "adult"
hip = { damping = 0.2 }

[noise]
kind = "white"
torque_std = [0.5]
"""
