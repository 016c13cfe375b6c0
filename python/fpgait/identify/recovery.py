"""Recovery checks of an identified model against the known truth of synthetic telemetry:
relative RMSE of the drift and diffusion fields over the visited states."""

from __future__ import annotations

import numpy as np

from .configs import _with_valve, lookup_problem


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
