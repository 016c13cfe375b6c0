"""The configs identification reads and writes: fp-core problems for resolving a model
(presets, validation) and the ``solve.toml`` a trained model is solved with."""

from __future__ import annotations

import json
from pathlib import Path

from ..exceptions import IdentifyError

#: The written solve config where ``[solve]`` does not say: 24 cells per axis on the
#: moving grid (0.4 standard deviations per cell; the moving frame evaluates the networks
#: on its moved cells every step: 82 s for 24^4 on 2 cores, over 4 min for 32^4); the
#: lab boxes come from the identified model's predicted reach
#: (:func:`fpgait.identify.train.grid_from_reach`).
SOLVE_DEFAULTS = {
    "n": [24, 24, 24, 24],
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


def core_problem(config: dict, base_dir: str | Path = "."):
    """``fpgait._core.Problem`` of a config dict (the TOML schema); relative model files
    resolve against ``base_dir``."""
    from .. import _core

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
        raise IdentifyError(f'`prior.kind` = {prior.get("kind")!r}: the Neural SDE prior is "two_link"')
    try:
        return lookup_problem({**prior, "kind": "two_link"}).two_link_parameters()["model"]
    except Exception as e:
        raise IdentifyError(f"[prior]: {e}") from None


def _with_valve(model: dict, valve: float) -> dict:
    return {**model, "knee": {**model.get("knee", {}), "valve": float(valve)}}


def solve_config(model: dict, noise: dict | None, init_mean, init_std, t_end: float, s: dict) -> dict:
    """The FP problem written by ``fpgait train``: the ``[solve]`` grid and time step,
    a Gaussian initial state, ``high_order``, the 45-65 deg limit state by default."""
    s = {**SOLVE_DEFAULTS, **s}
    cfg = {
        "grid": {
            "n": [int(v) for v in s["n"]],
            **{k: [float(v) for v in s[k]] for k in ("theta_h", "theta_k", "omega_h", "omega_k")},
            **({"frame": s["frame"]} if "frame" in s else {}),
            **({"frame_output_n": [int(v) for v in s["frame_output_n"]]} if "frame_output_n" in s else {}),
        },
        "model": model,
        "initial": {"kind": "gaussian", "mean": [float(v) for v in init_mean], "std": [float(v) for v in init_std]},
        "time": {
            "t_end": float(t_end),
            "dt": float(s["dt"]),
            "save_every": float(s["save_every"]),
            "scheme": "high_order",
        },
        "analysis": {"limit_state": {"band_deg": list(s["band_deg"]), "threshold": float(s["threshold"])}},
    }
    if noise:
        cfg["noise"] = noise
    return cfg
