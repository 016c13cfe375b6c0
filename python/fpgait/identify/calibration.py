"""Is the identified uncertainty the uncertainty the leg shows? Calibration of an
identified swing-leg SDE on held-out strides (docs/identification.md, "Calibration").

For each held-out stride, ``paths`` sample paths of the identified SDE (the noise the
trainer chose: white, or coloured with its ``tau_c``) start from that stride's toe-off
state, as measured: ``start_std`` is the measurement error of that state (the angle
sensor's noise, and the error of the rates: the gyroscope's noise, or that of rates
differentiated from the angles), and run for the stride's duration at the data's
sampling times. What is compared with the telemetry is a predicted *measurement*: the
angle sensor's noise ``sensor_std`` is added to the predicted angles. Then:

* **coverage** of the predicted 5–95 % band of the knee and the hip angle at each sample,
  grouped by phase of the swing (tenths of the stride's duration): a calibrated model
  covers 90 %; less is overconfident, more is too wide;
* **peak knee flexion**: the probability integral transform (PIT) of each stride's
  observed peak under its predicted distribution (uniform when calibrated; a U shape is
  overconfident, a hump too wide) and the continuous ranked probability score
  ``CRPS = E|X - y| - 1/2 E|X - X'|`` (deg; T. Gneiting, A. E. Raftery, J. Am. Stat. Assoc.
  102 (2007) 359–378), estimated from the sample paths;
* **population spread**: paths from the Gaussian toe-off distribution the solve config
  uses, their peak-knee 5–95 % band, its width against the observed strides' and the
  fraction of observed peaks it covers.

A band more than :data:`FLAG_FACTOR` too wide or too narrow (the predicted peak-knee
standard deviation over the observed, population and per stride) or a per-phase coverage
below :data:`MIN_COVERAGE` is flagged in the verdict.
"""

from __future__ import annotations

import math

import numpy as np

#: A predicted spread off by more than this factor (either way) is flagged.
FLAG_FACTOR = 1.5
#: A per-phase coverage of the nominal 90 % band below this is flagged.
MIN_COVERAGE = 0.75
PHASES = 10


def _paths(
    model, x0: np.ndarray, u: float, t_end: float, dt: float, tau_c, paths: int, seed: int, start_std=None
) -> np.ndarray:
    """``(steps + 1, len(x0) * paths, 4)`` sample paths, ``paths`` per start state
    (perturbed by ``start_std`` when given)."""
    import torch

    from .neural_sde import DTYPE, simulate

    gen = torch.Generator().manual_seed(seed)
    x = np.repeat(np.asarray(x0, float), paths, axis=0)
    if start_std is not None:
        x = x + np.asarray(start_std, float) * np.random.default_rng(seed).standard_normal(x.shape)
    start = torch.as_tensor(x, dtype=DTYPE)
    uu = torch.full((len(start),), float(u), dtype=DTYPE)
    # Sub-steps: at most 1 ms, and a tenth of the correlation time of coloured noise.
    h_max = min(1e-3, tau_c / 10) if tau_c else 1e-3
    sub = max(1, math.ceil(dt / h_max))
    with torch.no_grad():
        return simulate(model.accel, model.cholesky, start, uu, t_end, dt, sub, gen, tau_c=tau_c).numpy()


def _crps(samples: np.ndarray, y: float) -> float:
    s = np.sort(samples)
    n = len(s)
    # E|X - X'| from the order statistics: 2 / n^2 sum_i (2 i - n - 1) s_i.
    spread = 2.0 * np.sum((2 * np.arange(1, n + 1) - n - 1) * s) / (n * n)
    return float(np.mean(np.abs(s - y)) - 0.5 * spread)


def calibrate(
    model,
    tel,
    strides,
    *,
    tau_c: float | None,
    sensor_std=(0.0, 0.0),
    start_std=None,
    initial: tuple | None = None,
    population_strides=None,
    paths: int = 200,
    population_paths: int = 4000,
    seed: int = 0,
) -> dict:
    """The calibration record (module doc) of ``model`` (:class:`NeuralSDE`, gains set)
    on the swing of ``strides`` of ``tel``. ``sensor_std``: the angle sensor's noise
    (rad; hip, knee); ``start_std``: the measurement error of the toe-off state (4
    values); ``initial = (mean, std)``: the Gaussian toe-off state of the solve config,
    for the population spread, compared with the held-out ``population_strides`` (those
    of the solve's valve and speed; default all of ``strides``)."""
    rng = np.random.default_rng(seed + 1)
    s_obs = np.asarray(sensor_std, float)
    strides = [int(s) for s in strides]
    inside = {"knee": np.zeros(PHASES), "hip": np.zeros(PHASES)}
    count = np.zeros(PHASES)
    pit, crps, obs_peak, pred_std = [], [], [], []
    peak_of = {}
    for k, s in enumerate(strides):
        idx = np.flatnonzero(tel.stride == s)
        if len(idx) < 5:
            continue
        t = tel.time[idx]
        dt = float(np.median(np.diff(t)))
        steps = len(idx) - 1
        x = _paths(model, tel.states[idx[:1]], tel.valve[idx[0]], steps * dt, dt, tau_c, paths, seed + k, start_std)
        x = x[: len(idx)].copy()
        x[:, :, :2] += s_obs * rng.standard_normal(x[:, :, :2].shape)
        phase = np.minimum((np.arange(len(idx)) / len(idx) * PHASES).astype(int), PHASES - 1)
        for name, j in (("hip", 0), ("knee", 1)):
            lo, hi = np.percentile(x[:, :, j], [5, 95], axis=1)
            obs = tel.states[idx, j]
            np.add.at(inside[name], phase, (obs >= lo) & (obs <= hi))
        np.add.at(count, phase, 1)
        peaks = np.degrees(x[:, :, 1].max(axis=0))
        y = float(np.degrees(tel.states[idx, 1].max()))
        pit.append(float(np.mean(peaks < y)))
        crps.append(_crps(peaks, y))
        obs_peak.append(y)
        peak_of[s] = y
        pred_std.append(float(np.std(peaks)))
    if not obs_peak:
        raise ValueError("no held-out stride with at least 5 swing samples")
    cov = {name: (inside[name] / np.maximum(count, 1)).tolist() for name in inside}
    out = {
        "strides": len(obs_peak),
        "paths_per_stride": paths,
        "sensor_std": s_obs.tolist(),
        "start_std": None if start_std is None else [float(v) for v in start_std],
        "band": [5, 95],
        "coverage_by_phase": cov,
        "coverage": {name: float(inside[name].sum() / count.sum()) for name in inside},
        "peak_knee_deg": {
            "observed": obs_peak,
            "observed_mean": float(np.mean(obs_peak)),
            "observed_std": float(np.std(obs_peak, ddof=1)) if len(obs_peak) > 1 else math.nan,
            "pit": pit,
            "pit_histogram": np.histogram(pit, bins=10, range=(0, 1))[0].tolist(),
            "crps_deg": float(np.mean(crps)),
            "predicted_std_given_toe_off": float(np.mean(pred_std)),
        },
    }
    if initial is not None:
        mean, std = (np.asarray(v, float) for v in initial)
        pop_ids = [s for s in (strides if population_strides is None else population_strides) if s in peak_of]
        rng = np.random.default_rng(seed)
        x0 = mean + std * rng.standard_normal((population_paths, 4))
        ids = pop_ids or strides
        durations = [np.ptp(tel.time[tel.stride == s]) for s in ids]
        dt = float(np.median(np.diff(tel.time[tel.stride == ids[0]])))
        t_end = float(np.median(durations))
        u = float(tel.valve[tel.stride == ids[0]][0])
        x = _paths(model, x0, u, t_end, dt, tau_c, 1, seed + 10_000)
        peaks = np.degrees(x[:, :, 1].max(axis=0))
        lo, hi = np.percentile(peaks, [5, 95])
        obs = np.asarray([peak_of[s] for s in pop_ids])
        q_obs = np.percentile(obs, [5, 95]) if len(obs) >= 20 else [math.nan, math.nan]
        out["population"] = {
            "paths": population_paths,
            "peak_knee_band_deg": [float(lo), float(hi)],
            "peak_knee_std_deg": float(np.std(peaks)),
            "observed_strides": len(obs),
            "observed_std_deg": float(np.std(obs, ddof=1)) if len(obs) > 2 else math.nan,
            "observed_band_deg": [float(q_obs[0]), float(q_obs[1])],
            "covered": float(np.mean((obs >= lo) & (obs <= hi))) if len(obs) else math.nan,
            "reach": {"lo": x.min(axis=(0, 1)).tolist(), "hi": x.max(axis=(0, 1)).tolist()},
        }
    out["flags"] = flags(out)
    out["verdict"] = verdict(out)
    return out


def flags(cal: dict) -> list[str]:
    """What is off, in words (empty when the bands are calibrated within the limits)."""
    f = []
    for name, c in cal["coverage_by_phase"].items():
        worst = min(c)
        if worst < MIN_COVERAGE:
            f.append(
                f"the {name}'s 5-95 % band covers only {worst:.0%} of the held-out strides at phase "
                f"{c.index(worst) / PHASES:.0%}-{(c.index(worst) + 1) / PHASES:.0%} of the swing (nominal 90 %)"
            )
    pop = cal.get("population")
    obs_std = pop.get("observed_std_deg", math.nan) if pop is not None else math.nan
    if pop is not None and math.isfinite(obs_std) and obs_std > 0:
        ratio = pop["peak_knee_std_deg"] / obs_std
        if not (1 / FLAG_FACTOR <= ratio <= FLAG_FACTOR):
            f.append(
                f"the predicted peak-knee spread is {ratio:.2f}x the observed strides' "
                f"({pop['peak_knee_std_deg']:.2f} vs {obs_std:.2f} deg standard deviation over "
                f"{pop['observed_strides']} held-out strides of the solve's condition; limit {FLAG_FACTOR:g}x either way)"
            )
    return f


def verdict(cal: dict) -> str:
    cov = cal["coverage"]
    head = (
        f"on {cal['strides']} held-out strides the 5-95 % bands cover {cov['knee']:.0%} (knee) and "
        f"{cov['hip']:.0%} (hip) of the observed angles (nominal 90 %)"
    )
    if cal["flags"]:
        return "NOT CALIBRATED: " + head + "; " + "; ".join(cal["flags"])
    return "calibrated: " + head
