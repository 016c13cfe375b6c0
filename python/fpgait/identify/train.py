"""Identification drivers: ``fpgait train`` (Neural SDE), ``fpgait identify`` (kernel
regression, 1-DOF hip), recovery checks against a known truth, and the written solve
configs.

``fpgait train CONFIG.toml --out DIR`` reads a training config::

    [data]
    telemetry = "telemetry.csv"     # relative to the config (or a list of C3D files); or --telemetry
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
    n = [24, 24, 24, 24]            # cells per axis (default), on the moving grid
    dt = 0.005
    # theta_h, theta_k, omega_h, omega_k = [lo, hi]: the lab boxes; default: where the
    # identified model's paths go, plus margins

and writes ``DIR/model.safetensors`` (weights), ``DIR/model.json`` and
``DIR/model_colored.json`` (descriptions: the same networks with the white and the
coloured noise intensity), ``DIR/solve.toml`` (``model.kind = "mlp"`` with the noise
kind the residual test chose; ``fpgait solve DIR/solve.toml`` runs it),
``DIR/solve_white.toml`` and ``DIR/solve_colored.toml`` (both alternatives),
``DIR/training.json`` (losses, split, timing, the noise fit with both likelihoods, the
calibration on the held-out strides, and — for synthetic telemetry — drift and
diffusion recovery errors against the truth), and with ``--figures`` Fig. 3 (telemetry
vs forecast), the residual autocorrelation and the calibration figure.
"""

from __future__ import annotations

import dataclasses
import json
import math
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
        "frame",
        "frame_output_n",
        "dt",
        "save_every",
        "band_deg",
        "threshold",
        "t_end",
    },
}


def _condition_segments(tel, valve: float, speed: float | None = None, strides=None) -> list[np.ndarray]:
    """The swing segments at ``valve`` (and ``speed``), of ``strides`` when given."""
    keep = None if strides is None else set(int(s) for s in strides)
    out = []
    for idx in tel.segments():
        i = idx[0]
        if keep is not None and int(tel.stride[i]) not in keep:
            continue
        if abs(tel.valve[i] - valve) > 1e-9:
            continue
        if speed is not None and not (abs(tel.speed[i] - speed) < 1e-9):
            continue
        out.append(idx)
    return out


def toe_off_states(tel, valve: float, speed: float | None = None) -> np.ndarray:
    """First swing sample of each stride at ``valve`` (and ``speed``)."""
    return np.array([tel.states[idx[0]] for idx in _condition_segments(tel, valve, speed)])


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
        given = data["telemetry"]
        tpath = [config.parent / t for t in given] if isinstance(given, list) else config.parent / given
    tel = _tel.read_telemetry(
        tpath,
        flip=data.get("flip", []),
        columns=data.get("columns") or None,
        **({"window_s": data["window_s"]} if "window_s" in data else {}),
    )
    solve = {**SOLVE_DEFAULTS, **cfg.get("solve", {})}
    valve = float(solve.get("valve", float(np.median(tel.valve))))
    speed = solve.get("speed")
    x0 = _solve_toe_offs(tel, valve, speed)  # [solve] errors before training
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
    durations = [
        tel.time[idx[-1]] - tel.time[idx[0]] for idx in tel.segments() if abs(tel.valve[idx[0]] - valve) < 1e-9
    ]
    t_end = float(solve.get("t_end", round(float(np.median(durations)) / solve["dt"]) * solve["dt"]))
    record = {
        "telemetry": [str(t) for t in tpath] if isinstance(tpath, list) else str(tpath),
        "synthetic": bool(tel.metadata.get("synthetic", False)),
        "samples": len(tel),
        "swing_samples": int(tel.swing.sum()),
        "strides": len(tel.segments()),
        "velocity_source": tel.velocity_source,
        "transition": res.transition,
        "angle_noise_std": res.angle_noise_std,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(tcfg).items()},
        "best_epoch": res.best_epoch,
        "stopped_early": res.stopped_early,
        "wall_s": res.wall_s,
        "history": res.history,
        "split": res.split,
    }
    strides = res.split["validation_strides"]
    whiteness = residual_whiteness(res.model, tel, strides)
    record["whiteness"] = {
        name: {k: getattr(w, k) for k in ("white", "ljung_box_p", "periodogram_p", "tau_c", "verdict")}
        for name, w in whiteness.items()
    }
    # The noise: white or coloured and its intensity, by the likelihood of the measured
    # angles (fpgait.identify.kalman); the per-joint gains of the diffusion network
    # follow from the intensity.
    res.model, noise_fit, gains = fit_model_noise(res.model, tel, res.split)
    record["noise"] = {**noise_fit, "gains": gains}
    kind = noise_fit["kind"]
    tau_c = noise_fit["colored"]["tau_c"] if kind == "colored" else None
    res.model.diffusion_gain = gains[kind]
    if "truth" in tel.metadata:
        record["recovery"] = recovery(res.model, tel, tel.metadata["truth"], strides)
    init_mean = x0.mean(0)
    init_std = np.maximum(x0.std(0), [0.02, 0.02, 0.1, 0.1])
    from .calibration import calibrate

    s_angle = noise_fit[kind]["sensor_std"]
    if tel.velocity_source == "recorded":
        s_rate = noise_fit[kind]["rate_std"]
    else:
        from .sensors import velocity_error_std

        s_rate = velocity_error_std(tel, strides, s_angle, data.get("window_s", 0.05))
    record["velocity_error_std"] = s_rate
    cal = calibrate(
        res.model,
        tel,
        strides,
        tau_c=tau_c,
        sensor_std=s_angle,
        start_std=[*s_angle, *s_rate],
        initial=(init_mean, init_std),
        population_strides=[int(tel.stride[i[0]]) for i in _condition_segments(tel, valve, speed, strides)],
        seed=tcfg.seed,
    )
    record["calibration"] = cal
    training = {k: record[k] for k in ("telemetry", "synthetic", "best_epoch", "wall_s")}
    descriptions = {}
    for k in ("white", "colored"):
        res.model.diffusion_gain = gains[k]
        desc = out / ("model.json" if k == "white" else "model_colored.json")
        wpath, _ = ns.export(
            res.model, out / "model.safetensors", valve=valve, training={**training, "noise": k}, description=desc
        )
        descriptions[k] = desc.name
    res.model.diffusion_gain = gains[kind]
    grid = grid_from_reach(cal["population"]["reach"], solve)
    synthetic = " (SYNTHETIC)" if record["synthetic"] else ""
    head = (
        f"Written by `fpgait train {config.name}`: the trained Neural SDE at valve {valve}, initial state\n"
        f"= mean/std of {len(x0)} toe-off states of the telemetry{synthetic}."
    )
    for k, desc in descriptions.items():
        model = {"kind": "mlp", "file": wpath.name, "description": desc, "knee": {"valve": valve}}
        noise = {"kind": "colored", "tau_c": float(noise_fit["colored"]["tau_c"])} if k == "colored" else None
        text = solve_config(model, noise, init_mean, init_std, t_end, {**solve, **grid})
        note = f"{k} noise (the likelihood-ratio test chose {kind}: {noise_fit['verdict']})"
        if k == "colored":
            note += (
                ".\nFor coloured noise `fpgait mc` (the Ornstein-Uhlenbeck-driven SDE) is the reference;"
                "\nthe telegraph solve approximates its density and need not stay positive"
            )
        write_config(out / f"solve_{k}.toml", text, head + f"\nNoise: {note}.")
        if k == kind:
            write_config(out / "solve.toml", text, head + f"\nNoise: {note}.\nCalibration: {cal['verdict']}.")
    if "truth" in tel.metadata:
        truth = tel.metadata["truth"]
        tnoise = {"kind": "white", "torque_std": list(truth["torque_std"])}
        if truth.get("tau_c"):
            tnoise = {"kind": "colored", "tau_c": float(truth["tau_c"]), "torque_std": list(truth["torque_std"])}
        write_config(
            out / "solve_truth.toml",
            solve_config(_with_valve(truth["model"], valve), tnoise, init_mean, init_std, t_end, {**solve, **grid}),
            "The SYNTHETIC telemetry's true two-link SDE, same grid and initial state as solve.toml.",
        )
    (out / "training.json").write_text(json.dumps(record, indent=1, default=_json_default))
    if figures:
        from ..report.identification import calibration_figure, identification_figures

        identification_figures(res.model, tel, strides, whiteness, out, synthetic=record["synthetic"], tau_c=tau_c)
        calibration_figure(cal, out / "calibration", synthetic=record["synthetic"])
    return record


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serializable: {type(v).__name__}")


def _solve_toe_offs(tel, valve: float, speed) -> np.ndarray:
    """The toe-off states the solve starts from, or an error naming what is missing."""
    if speed is not None and not np.any(np.isfinite(tel.speed)):
        raise IdentifyError(
            f"[solve] speed = {speed}: the telemetry has no `speed` column (or it is empty); "
            "remove `speed` from [solve] or add the column"
        )
    x0 = toe_off_states(tel, valve, speed)
    if len(x0) < 3:
        valves = ", ".join(f"{v:g}" for v in sorted(set(np.round(tel.valve, 6).tolist())))
        what = f"valve = {valve:g}" + (f", speed = {speed:g}" if speed is not None else "")
        extra = ""
        if speed is not None:
            speeds = ", ".join(f"{v:g}" for v in sorted(set(np.round(tel.speed[np.isfinite(tel.speed)], 6).tolist())))
            extra = f"; speeds present: {speeds}"
        raise IdentifyError(
            f"[solve] {what}: only {len(x0)} strides in the telemetry have it (at least 3 needed); "
            f"valves present: {valves}{extra}"
        )
    return x0


def fit_model_noise(model, tel, split: dict):
    """The noise of the trained ``model`` (:func:`fpgait.identify.kalman.identify_noise`):
    the model with its drift as refined there, the record, and the per-joint diffusion
    gains of each noise kind (the intensity over the network's own, mean over the swing)."""
    import torch

    from . import kalman

    m, rec = kalman.identify_noise(model, tel, split["train_strides"], split["validation_strides"])
    gains = {k: rec[k]["gain"] for k in ("white", "colored")}
    sel = tel.swing
    with torch.no_grad():
        d = m.diffusion_matrix(torch.as_tensor(tel.states[sel]), torch.as_tensor(tel.valve[sel])).numpy()
    net = [float(d[:, 0].mean()), float(d[:, 2].mean())]
    for k in ("white", "colored"):
        rec[k]["diffusion"] = [net[j] * gains[k][j] ** 2 for j in range(2)]
    return m, rec, gains


def grid_from_reach(reach: dict, solve: dict) -> dict:
    """The lab domain of the written solve: the box the predicted paths reached plus a
    margin of 20 % of its extent per side (angles), 25 % (velocities), on the moving
    grid (the cells follow the density); the knee marginal written in 0.5 deg bins.
    Boxes given in ``[solve]`` are kept."""
    lo, hi = np.asarray(reach["lo"], float), np.asarray(reach["hi"], float)
    ext = hi - lo
    margin = np.array([0.2, 0.2, 0.25, 0.25]) * ext
    names = ("theta_h", "theta_k", "omega_h", "omega_k")
    user = {k: solve[k] for k in names if k in solve}
    box = {k: [float(lo[i] - margin[i]), float(hi[i] + margin[i])] for i, k in enumerate(names)}
    box.update(user)
    knee_deg = math.degrees(box["theta_k"][1] - box["theta_k"][0])
    out_n = [64, min(192, max(64, math.ceil(knee_deg / 0.5))), 48, 64]
    return {**box, "frame": solve.get("frame", "moving"), "frame_output_n": solve.get("frame_output_n", out_n)}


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
