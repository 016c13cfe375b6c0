"""``fpgait identify``: the 1-DOF hip by local-linear kernel regression with a pendulum
prior (fp-core), checked against a Kramers–Moyal drift estimate."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np

from ..exceptions import IdentifyError
from .configs import write_config


def hip_samples(tel):
    """``(theta_h, omega_h)`` states and hip accelerations of the swing samples, the
    acceleration by a Savitzky–Golay derivative of the recorded (or estimated) rate."""
    from scipy.signal import savgol_filter

    acc = np.full(len(tel), np.nan)
    for idx in tel.segments():
        if len(idx) < 9:
            continue
        dt = float(np.median(np.diff(tel.time[idx])))
        acc[idx] = savgol_filter(tel.omega_h[idx], 7, 2, deriv=1, delta=dt, mode="interp")
    sel = tel.swing & np.isfinite(acc)
    return np.stack([tel.theta_h[sel], tel.omega_h[sel]], 1), acc[sel]


def kramers_moyal_drift(series: list[np.ndarray], dt: float, edges):
    """First Kramers–Moyal coefficient of ``omega`` on the bins ``edges`` by the
    ``kramersmoyal`` package (its Epanechnikov kernel estimator, Silverman bandwidth of
    the pooled data). Its kernel is isotropic, so the states are standardized per axis
    (angle and rate differ ~7x in scale) and the coefficient scaled back. ``km`` takes one
    continuous series; each stride is one, and the strides are pooled with the package's
    own kernel-count weights (``kmc[0]``), which is the estimate over all within-stride
    increments (concatenating strides would add the jumps between them)."""
    from kramersmoyal import km
    from kramersmoyal.kmc import silvermans_rule

    allx = np.concatenate(series)
    sd = allx.std(0)
    zedges = [e / s for e, s in zip(edges, sd)]
    bw = silvermans_rule(allx / sd)
    powers = np.array([[0, 0], [0, 1]])
    num = 0.0
    den = 0.0
    for x in series:
        if len(x) < 4:
            continue
        kmc, _ = km(x / sd, bins=zedges, powers=powers, bw=bw)
        num = num + kmc[0] * kmc[1]
        den = den + kmc[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 1e-10, num / den, np.nan) * sd[1] / dt, den


def identify_hip(
    tel, prior_toml: str, out: str | Path, *, n=(48, 48), omega=(-3.0, 7.0), n0: float = 5.0, figures: bool = True
) -> dict:
    """``fpgait identify``: local-linear kernel regression of the hip acceleration on a
    1-DOF grid, blended into the ``single_link`` prior (``prior_toml``: ``[model]`` +
    ``[noise]``), written as a ``table`` model with a solve config; compared with the
    Kramers–Moyal estimate on the same data."""
    from .. import _api

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    states, acc = hip_samples(tel)
    segs = tel.segments()
    x0 = np.array([[tel.theta_h[i[0]], tel.omega_h[i[0]]] for i in segs])
    t_end = float(np.median([tel.time[i[-1]] - tel.time[i[0]] for i in segs]))
    try:
        prior = tomllib.loads(prior_toml)
    except tomllib.TOMLDecodeError as e:
        raise IdentifyError(f"--prior: {e}") from None
    if set(prior) - {"model", "noise"} or "model" not in prior:
        raise IdentifyError(
            f'--prior: expected a [model] (kind = "single_link") and a [noise] table, got {sorted(prior)}'
        )
    base = {
        "grid": {"n": list(n), "omega": list(omega)},
        "initial": {
            "kind": "gaussian",
            "mean": x0.mean(0).tolist(),
            "std": np.maximum(x0.std(0), [0.02, 0.1]).tolist(),
        },
        "time": {"t_end": round(t_end / 0.005) * 0.005, "dt": 0.005, "save_every": 0.025, "scheme": "high_order"},
    }
    prior_cfg = write_config(
        out / "prior_1dof.toml",
        {**base, **prior},
        "Written by `fpgait identify`: the 1-DOF hip approximation, pendulum prior.",
    )
    res = _api.kernel_regression(str(prior_cfg), states, acc, n0=n0, table=out / "hip_table.npz")
    write_config(
        out / "solve.toml",
        {**base, "model": {"kind": "table", "file": "hip_table.npz"}},
        "Written by `fpgait identify`: the 1-DOF hip approximation, kernel-regressed table.",
    )
    # Kramers–Moyal on the same data and the same grid nodes.
    nth, nw = n
    th_edges = np.linspace(-math.pi, math.pi, nth + 1)
    w_edges = np.linspace(omega[0], omega[1], nw + 1)
    sel_states = [np.stack([tel.theta_h[i], tel.omega_h[i]], 1) for i in segs]
    dt = float(np.median(np.diff(tel.time)))
    km_drift, _ = kramers_moyal_drift(sel_states, dt, [th_edges, w_edges])
    if km_drift.shape != (nth, nw):
        raise RuntimeError(f"kramersmoyal returned shape {km_drift.shape} for a {nth} x {nw} grid")
    dense = res["n_eff"] > 50.0
    a_kr = res["a3"]
    hold = {}
    if dense.any():
        # Both estimates vs the held-in local mean of the samples in each dense cell.
        ih = np.clip(np.searchsorted(th_edges, states[:, 0]) - 1, 0, nth - 1)
        iw = np.clip(np.searchsorted(w_edges, states[:, 1]) - 1, 0, nw - 1)
        cnt = np.zeros((nth, nw))
        sm = np.zeros((nth, nw))
        np.add.at(cnt, (ih, iw), 1)
        np.add.at(sm, (ih, iw), acc)
        cell_mean = np.where(cnt > 0, sm / np.maximum(cnt, 1), np.nan)
        m = dense & (cnt >= 20) & np.isfinite(km_drift)
        ref = cell_mean[m]
        hold = {
            "cells": int(m.sum()),
            "kernel_rmse_vs_cell_means": float(np.sqrt(np.mean((a_kr[m] - ref) ** 2))),
            "kramers_moyal_rmse_vs_cell_means": float(np.sqrt(np.mean((km_drift[m] - ref) ** 2))),
            "kernel_vs_kramers_moyal_rmse": float(np.sqrt(np.mean((a_kr[m] - km_drift[m]) ** 2))),
            "rms_acceleration": float(np.sqrt(np.mean(ref**2))),
        }
    record = {
        "samples": int(len(acc)),
        "bandwidth": list(map(float, res["bandwidth"])),
        "comparison": hold,
        "grid": list(n),
        "prior": str(prior_cfg.name),
    }
    (out / "identify.json").write_text(json.dumps(record, indent=1))
    if figures:
        from ..report.identification import acceleration_surface

        acceleration_surface(n, omega, res, states, acc, out / "fig2_acceleration")
    return record
