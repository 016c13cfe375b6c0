"""Identification drivers: ``fpgait train`` (Neural SDE), ``fpgait identify`` (kernel
regression, 1-DOF hip), recovery checks against a known truth, and the written solve
configs.

``fpgait train CONFIG.toml --out DIR`` reads a training config::

    [data]
    telemetry = "telemetry.csv"     # relative to the config; or --telemetry PATH
    flip = []                       # e.g. ["theta_k"]
    columns = {}                    # schema name -> file column
    velocity_noise_std = 0.02       # rad/s, gyro noise; default: the file's metadata, else 0

    [prior]                         # a two_link [model] table (preset + overrides)
    kind = "two_link"
    preset = "adult"

    [network]                       # drift_hidden, diffusion_hidden, gate_radius
    [training]                      # any field of fpgait.neural_sde.TrainConfig
    [solve]                         # the FP problem written to DIR/solve.toml
    valve = 0.5                     # the valve to solve for
    speed = 1.2                     # optional: toe-off states of this speed only
    n = [40, 40, 24, 24]
    theta_h = [-0.5, 0.8]
    theta_k = [-0.3, 1.5]
    omega_h = [-1.5, 6.0]
    omega_k = [-7.0, 9.0]
    dt = 0.005

and writes ``DIR/model.safetensors`` + ``DIR/model.json`` (weights and description),
``DIR/solve.toml`` (``model.kind = "mlp"``; ``fpgait solve DIR/solve.toml`` runs it),
``DIR/training.json`` (losses, split, timing, and — for synthetic telemetry — drift and
diffusion recovery errors against the truth), and with ``--figures`` Fig. 3 (telemetry vs
forecast) and the residual autocorrelation.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np

from . import telemetry as _tel

#: The grid of the written solve config when ``[solve]`` does not give one: the shipped
#: swing example's windows, a little coarser.
SOLVE_DEFAULTS = {
    "n": [40, 40, 24, 24],
    "theta_h": [-0.5, 0.8],
    "theta_k": [-0.3, 1.5],
    "omega_h": [-1.5, 6.0],
    "omega_k": [-7.0, 9.0],
    "dt": 0.005,
    "save_every": 0.025,
    "band_deg": [45.0, 65.0],
    "threshold": 0.05,
}

#: Grid, initial state and time of a throw-away problem, for resolving and evaluating a
#: model through fp-core (presets, validation and the fields in one place).
_LOOKUP = {
    "grid": {"n": [4, 4, 4, 4], "omega_h": [-1.0, 1.0], "omega_k": [-1.0, 1.0]},
    "initial": {"kind": "gaussian", "mean": [0.0] * 4, "std": [0.1] * 4},
    "time": {"t_end": 0.01, "dt": 0.01},
}


class IdentifyError(ValueError):
    """A bad training/identification config: names the key and what is valid."""


def core_problem(config: dict, base_dir: str | Path = "."):
    """``fpgait._core.Problem`` of a config dict (the TOML schema); relative model files
    resolve against ``base_dir``."""
    from . import _core

    return _core.Problem.from_json(json.dumps(config), str(base_dir))


def lookup_problem(model: dict, noise: dict | None = None):
    """A tiny problem around ``[model]`` (and ``[noise]``), to resolve or evaluate it."""
    return core_problem({**_LOOKUP, "model": model, **({"noise": noise} if noise else {})})


def write_config(path: Path, config: dict, header: str) -> Path:
    """Validate ``config`` by building it in fp-core (relative files against the
    config's directory), then write the core's TOML of it under a comment header."""
    text = core_problem(config, path.parent).config_toml
    path.write_text("".join(f"# {ln}\n" for ln in header.splitlines()) + "\n" + text)
    return path


def resolve_prior(prior: dict) -> dict:
    """Resolved two-link parameters (fp-core's presets and validation) of a ``[prior]``."""
    if prior.get("kind", "two_link") != "two_link":
        raise IdentifyError(f"`prior.kind` = {prior.get('kind')!r}: the Neural SDE prior is \"two_link\"")
    try:
        return lookup_problem({**prior, "kind": "two_link"}).two_link_parameters()["model"]
    except Exception as e:
        raise IdentifyError(f"[prior]: {e}") from None


def _with_valve(model: dict, valve: float) -> dict:
    return {**model, "knee": {**model.get("knee", {}), "valve": float(valve)}}


def truth_fields(truth: dict, states: np.ndarray, valve: np.ndarray):
    """Drift ``(n, 2)`` and diffusion ``(n, 3)`` of a known two-link truth (``{"model",
    "torque_std"}``) at states and valves, evaluated by fp-core."""
    A = np.zeros((len(states), 2))
    D = np.zeros((len(states), 3))
    noise = {"kind": "white", "torque_std": list(truth["torque_std"])}
    for u in np.unique(valve):
        sel = valve == u
        ev = lookup_problem(_with_valve(truth["model"], u), noise).evaluate(np.ascontiguousarray(states[sel]))
        A[sel], D[sel] = ev["accel"], ev["diffusion"]
    return A, D


def relative_rmse(est: np.ndarray, true: np.ndarray) -> list[float]:
    """Per column ``sqrt(mean (est - true)^2) / sqrt(mean true^2)``."""
    return (np.sqrt(np.mean((est - true) ** 2, 0)) / np.sqrt(np.mean(true**2, 0))).tolist()


def recovery(model, tel, truth: dict, strides) -> dict:
    """Drift and diffusion relative RMSE of a trained model vs the truth on the swing
    samples of ``strides`` (the data-dense region: where the strides went)."""
    import torch

    sel = np.isin(tel.stride, strides)
    X, U = tel.states[sel], tel.valve[sel]
    A, D = truth_fields(truth, X, U)
    with torch.no_grad():
        a = model.accel(torch.as_tensor(X), torch.as_tensor(U)).numpy()
        d = model.diffusion_matrix(torch.as_tensor(X), torch.as_tensor(U)).numpy()
        a0 = model.prior(torch.as_tensor(X), torch.as_tensor(U)).numpy()
    return {
        "samples": int(sel.sum()),
        "drift_relative_rmse": relative_rmse(a, A),
        "prior_drift_relative_rmse": relative_rmse(a0, A),
        "diffusion_relative_rmse": relative_rmse(d, D),
        "diffusion_mean_true": D.mean(0).tolist(),
        "diffusion_mean_learned": d.mean(0).tolist(),
    }


def toe_off_states(tel, valve: float, speed: float | None = None) -> np.ndarray:
    """First swing sample of each stride at ``valve`` (and ``speed``)."""
    segs = tel.segments()
    rows = []
    for idx in segs:
        i = idx[0]
        if abs(tel.valve[i] - valve) > 1e-9:
            continue
        if speed is not None and not (abs(tel.speed[i] - speed) < 1e-9):
            continue
        rows.append(tel.states[i])
    return np.array(rows)


def solve_config(model: dict, noise: dict | None, init_mean, init_std, t_end: float, s: dict) -> dict:
    """The FP problem written by ``fpgait train``: the ``[solve]`` grid and time step,
    a Gaussian initial state, ``high_order``, the 45-65 deg limit state by default."""
    s = {**SOLVE_DEFAULTS, **s}
    cfg = {
        "grid": {"n": [int(v) for v in s["n"]], **{k: list(s[k]) for k in ("theta_h", "theta_k", "omega_h", "omega_k")}},
        "model": model,
        "initial": {"kind": "gaussian", "mean": [float(v) for v in init_mean], "std": [float(v) for v in init_std]},
        "time": {"t_end": float(t_end), "dt": float(s["dt"]), "save_every": float(s["save_every"]), "scheme": "high_order"},
        "analysis": {"limit_state": {"band_deg": list(s["band_deg"]), "threshold": float(s["threshold"])}},
    }
    if noise:
        cfg["noise"] = noise
    return cfg


KNOWN = {
    "data": {"telemetry", "flip", "columns", "velocity_noise_std", "window_s"},
    "prior": None,
    "network": {"drift_hidden", "diffusion_hidden", "gate_radius"},
    "training": None,
    "solve": {"valve", "speed", "n", "theta_h", "theta_k", "omega_h", "omega_k", "dt", "save_every",
              "band_deg", "threshold", "t_end"},
}


def load_train_config(path: Path) -> dict:
    from .neural_sde import TrainConfig

    try:
        cfg = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise IdentifyError(f"{path}: {e}") from None
    for sec, v in cfg.items():
        if sec not in KNOWN:
            raise IdentifyError(f"{path}: unknown section [{sec}]; expected one of {sorted(KNOWN)}")
        allowed = KNOWN[sec] if sec != "training" else set(TrainConfig.__dataclass_fields__)
        if allowed is not None:
            bad = set(v) - allowed
            if bad:
                raise IdentifyError(f"{path}: unknown key(s) {sorted(f'{sec}.{k}' for k in bad)}; valid: {sorted(allowed)}")
    if "prior" not in cfg:
        raise IdentifyError(f"{path}: missing [prior] (a two_link [model] table, e.g. kind = \"two_link\", preset = \"adult\")")
    return cfg


def train_from_config(config: str | Path, out: str | Path, *, telemetry: str | Path | None = None,
                      figures: bool = True, progress: bool = True, epochs: int | None = None) -> dict:
    """``fpgait train``: telemetry -> trained Neural SDE -> ``DIR/solve.toml``."""
    from . import neural_sde as ns

    config = Path(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_train_config(config)
    data = cfg.get("data", {})
    prior = resolve_prior(cfg["prior"])  # config errors before any data are read
    tpath = Path(telemetry) if telemetry is not None else None
    if tpath is None:
        if "telemetry" not in data:
            raise IdentifyError(f"{config}: missing `data.telemetry` (or pass --telemetry PATH)")
        tpath = config.parent / data["telemetry"]
    tel = _tel.read_telemetry(tpath, flip=data.get("flip", []), columns=data.get("columns") or None,
                              **({"window_s": data["window_s"]} if "window_s" in data else {}))
    if tel.velocity_source != "recorded":
        import warnings

        warnings.warn("velocities were differentiated from angles (Savitzky–Golay): the smoothing biases "
                      "the identified diffusion low; record angular rates (gyroscopes) where possible", stacklevel=2)
    tc_fields = dict(cfg.get("training", {}))
    net = cfg.get("network", {})
    for k in ("drift_hidden", "diffusion_hidden"):
        if k in net:
            tc_fields[k] = tuple(net[k])
    if "gate_radius" in net:
        tc_fields["gate_radius"] = float(net["gate_radius"])
    vn = data.get("velocity_noise_std", tel.metadata.get("velocity_noise_std", 0.0))
    tc_fields["velocity_noise_std"] = float(vn)
    if epochs is not None:
        tc_fields["epochs"] = int(epochs)
    tcfg = ns.TrainConfig(**tc_fields)
    res = ns.train(tel, prior, tcfg, progress=progress)
    solve = {**SOLVE_DEFAULTS, **cfg.get("solve", {})}
    valve = float(solve.get("valve", float(np.median(tel.valve))))
    speed = solve.get("speed")
    x0 = toe_off_states(tel, valve, speed)
    if len(x0) < 3:
        raise IdentifyError(f"[solve] valve = {valve}, speed = {speed}: only {len(x0)} strides in the telemetry "
                            f"(valves present: {sorted(set(np.round(tel.valve, 6)))})")
    durations = [tel.time[idx[-1]] - tel.time[idx[0]] for idx in tel.segments()
                 if abs(tel.valve[idx[0]] - valve) < 1e-9]
    t_end = float(solve.get("t_end", round(float(np.median(durations)) / solve["dt"]) * solve["dt"]))
    record = {
        "telemetry": str(tpath),
        "synthetic": bool(tel.metadata.get("synthetic", False)),
        "samples": len(tel),
        "swing_samples": int(tel.swing.sum()),
        "strides": len(tel.segments()),
        "velocity_source": tel.velocity_source,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(tcfg).items()},
        "best_epoch": res.best_epoch,
        "stopped_early": res.stopped_early,
        "wall_s": res.wall_s,
        "history": res.history,
        "split": res.split,
    }
    strides = res.split["validation_strides"]
    if "truth" in tel.metadata:
        record["recovery"] = recovery(res.model, tel, tel.metadata["truth"], strides)
    whiteness = residual_whiteness(res.model, tel, strides)
    record["whiteness"] = {
        name: {k: getattr(w, k) for k in ("white", "ljung_box_p", "periodogram_p", "tau_c", "verdict")}
        for name, w in whiteness.items()
    }
    wpath, _ = ns.export(res.model, out / "model.safetensors", valve=valve,
                         training={k: record[k] for k in ("telemetry", "synthetic", "best_epoch", "wall_s")})
    init_mean = x0.mean(0)
    init_std = np.maximum(x0.std(0), [0.02, 0.02, 0.1, 0.1])
    synthetic = " (SYNTHETIC)" if record["synthetic"] else ""
    write_config(
        out / "solve.toml",
        solve_config({"kind": "mlp", "file": wpath.name, "knee": {"valve": valve}}, None, init_mean, init_std, t_end, solve),
        f"Written by `fpgait train {config.name}`: the trained Neural SDE at valve {valve}, initial state\n"
        f"= mean/std of {len(x0)} toe-off states of the telemetry{synthetic}.",
    )
    if "truth" in tel.metadata:
        truth = tel.metadata["truth"]
        write_config(
            out / "solve_truth.toml",
            solve_config(_with_valve(truth["model"], valve), {"kind": "white", "torque_std": list(truth["torque_std"])},
                         init_mean, init_std, t_end, solve),
            "The SYNTHETIC telemetry's true two-link SDE, same grid and initial state as solve.toml.",
        )
    (out / "training.json").write_text(json.dumps(record, indent=1))
    if figures:
        from .report import identification_figures

        identification_figures(res.model, tel, strides, whiteness, out, synthetic=record["synthetic"])
    return record


def model_residuals(model, tel, strides) -> np.ndarray:
    """One-step residuals of the hip and knee velocities on the swing of ``strides``,
    ``(d omega - a(x_n) dt) / dt`` (what is left of the telemetry after subtracting the
    identified drift, paper §4), ``(n, 2)``, per stride, concatenated (each stride is a
    separate series; their joins are a few samples of the total). Per joint, not
    decorrelated: the two torque noises are so correlated (~0.97) that the decorrelated
    second component is dominated by sensor noise, whose differencing shows as a lag-1
    correlation. ``model`` needs only ``accel(x, u)`` (torch)."""
    import torch

    out = []
    for s in strides:
        idx = np.flatnonzero(tel.stride == s)
        if len(idx) < 3:
            continue
        x = torch.as_tensor(tel.states[idx])
        u = torch.as_tensor(tel.valve[idx])
        dt = torch.as_tensor(np.diff(tel.time[idx]))
        with torch.no_grad():
            a = model.accel(x[:-1], u[:-1])
        r = (x[1:, 2:] - x[:-1, 2:]) - a * dt.unsqueeze(-1)
        out.append((r / dt.unsqueeze(-1)).numpy())
    return np.concatenate(out)


def residual_whiteness(model, tel, strides, lags: int = 20) -> dict:
    """:func:`fpgait.whiteness.whiteness` of each joint's :func:`model_residuals`."""
    from .whiteness import whiteness

    r = model_residuals(model, tel, strides)
    dt = float(np.median(np.diff(tel.time)))
    return {name: whiteness(r[:, k], dt, lags=lags) for k, name in enumerate(("hip", "knee"))}


# --------------------------------------------------------------------------------------
# Kernel regression (1-DOF hip approximation, paper Fig. 2) from telemetry.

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


def identify_hip(tel, prior_toml: str, out: str | Path, *, n=(48, 48), omega=(-3.0, 7.0), n0: float = 5.0,
                 figures: bool = True) -> dict:
    """``fpgait identify``: local-linear kernel regression of the hip acceleration on a
    1-DOF grid, blended into the ``single_link`` prior (``prior_toml``: ``[model]`` +
    ``[noise]``), written as a ``table`` model with a solve config; compared with the
    Kramers–Moyal estimate on the same data."""
    from . import _api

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
        raise IdentifyError(f"--prior: expected a [model] (kind = \"single_link\") and a [noise] table, got {sorted(prior)}")
    base = {
        "grid": {"n": list(n), "omega": list(omega)},
        "initial": {"kind": "gaussian", "mean": x0.mean(0).tolist(), "std": np.maximum(x0.std(0), [0.02, 0.1]).tolist()},
        "time": {"t_end": round(t_end / 0.005) * 0.005, "dt": 0.005, "save_every": 0.025, "scheme": "high_order"},
    }
    prior_cfg = write_config(out / "prior_1dof.toml", {**base, **prior},
                             "Written by `fpgait identify`: the 1-DOF hip approximation, pendulum prior.")
    res = _api.kernel_regression(str(prior_cfg), states, acc, n0=n0, table=out / "hip_table.npz")
    write_config(out / "solve.toml", {**base, "model": {"kind": "table", "file": "hip_table.npz"}},
                 "Written by `fpgait identify`: the 1-DOF hip approximation, kernel-regressed table.")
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
    record = {"samples": int(len(acc)), "bandwidth": list(map(float, res["bandwidth"])), "comparison": hold,
              "grid": list(n), "prior": str(prior_cfg.name)}
    (out / "identify.json").write_text(json.dumps(record, indent=1))
    if figures:
        from .report import acceleration_surface

        acceleration_surface(n, omega, res, states, acc, out / "fig2_acceleration")
    return record
