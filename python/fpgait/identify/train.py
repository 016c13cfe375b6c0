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
    [training]                      # any field of fpgait.identify.neural_sde.TrainConfig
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
import tomllib
from pathlib import Path

import numpy as np

from ..exceptions import IdentifyError
from . import telemetry as _tel
from .configs import SOLVE_DEFAULTS, _with_valve, resolve_prior, solve_config, write_config
from .recovery import recovery

KNOWN = {
    "data": {"telemetry", "flip", "columns", "velocity_noise_std", "window_s"},
    "prior": None,
    "network": {"drift_hidden", "diffusion_hidden", "gate_radius"},
    "training": None,
    "solve": {
        "valve",
        "speed",
        "n",
        "theta_h",
        "theta_k",
        "omega_h",
        "omega_k",
        "dt",
        "save_every",
        "band_deg",
        "threshold",
        "t_end",
    },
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
                raise IdentifyError(
                    f"{path}: unknown key(s) {sorted(f'{sec}.{k}' for k in bad)}; valid: {sorted(allowed)}"
                )
    if "prior" not in cfg:
        raise IdentifyError(
            f'{path}: missing [prior] (a two_link [model] table, e.g. kind = "two_link", preset = "adult")'
        )
    return cfg


def train_from_config(
    config: str | Path,
    out: str | Path,
    *,
    telemetry: str | Path | None = None,
    figures: bool = True,
    progress: bool = True,
    epochs: int | None = None,
) -> dict:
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
    tel = _tel.read_telemetry(
        tpath,
        flip=data.get("flip", []),
        columns=data.get("columns") or None,
        **({"window_s": data["window_s"]} if "window_s" in data else {}),
    )
    if tel.velocity_source != "recorded":
        import warnings

        warnings.warn(
            "velocities were differentiated from angles (Savitzky–Golay): the smoothing biases "
            "the identified diffusion low; record angular rates (gyroscopes) where possible",
            stacklevel=2,
        )
    tc_fields = dict(cfg.get("training", {}))
    net = cfg.get("network", {})
    for k in ("drift_hidden", "diffusion_hidden"):
        if k in net:
            tc_fields[k] = tuple(net[k])
    if "gate_radius" in net:
        tc_fields["gate_radius"] = float(net["gate_radius"])
    vn = data.get("velocity_noise_std", tel.metadata.get("velocity_noise_std")) or 0.0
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
        raise IdentifyError(
            f"[solve] valve = {valve}, speed = {speed}: only {len(x0)} strides in the telemetry "
            f"(valves present: {sorted(set(np.round(tel.valve, 6)))})"
        )
    durations = [
        tel.time[idx[-1]] - tel.time[idx[0]] for idx in tel.segments() if abs(tel.valve[idx[0]] - valve) < 1e-9
    ]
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
    wpath, _ = ns.export(
        res.model,
        out / "model.safetensors",
        valve=valve,
        training={k: record[k] for k in ("telemetry", "synthetic", "best_epoch", "wall_s")},
    )
    init_mean = x0.mean(0)
    init_std = np.maximum(x0.std(0), [0.02, 0.02, 0.1, 0.1])
    synthetic = " (SYNTHETIC)" if record["synthetic"] else ""
    write_config(
        out / "solve.toml",
        solve_config(
            {"kind": "mlp", "file": wpath.name, "knee": {"valve": valve}}, None, init_mean, init_std, t_end, solve
        ),
        f"Written by `fpgait train {config.name}`: the trained Neural SDE at valve {valve}, initial state\n"
        f"= mean/std of {len(x0)} toe-off states of the telemetry{synthetic}.",
    )
    if "truth" in tel.metadata:
        truth = tel.metadata["truth"]
        write_config(
            out / "solve_truth.toml",
            solve_config(
                _with_valve(truth["model"], valve),
                {"kind": "white", "torque_std": list(truth["torque_std"])},
                init_mean,
                init_std,
                t_end,
                solve,
            ),
            "The SYNTHETIC telemetry's true two-link SDE, same grid and initial state as solve.toml.",
        )
    (out / "training.json").write_text(json.dumps(record, indent=1))
    if figures:
        from ..report.identification import identification_figures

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
    """:func:`fpgait.identify.whiteness.whiteness` of each joint's :func:`model_residuals`."""
    from .whiteness import whiteness

    r = model_residuals(model, tel, strides)
    dt = float(np.median(np.diff(tel.time)))
    return {name: whiteness(r[:, k], dt, lags=lags) for k, name in enumerate(("hip", "knee"))}


# --------------------------------------------------------------------------------------
# Kernel regression (1-DOF hip approximation, paper Fig. 2) from telemetry.
