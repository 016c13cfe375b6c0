"""The figure of a backward Kolmogorov risk map (`fpgait risk`): risky toe-off states."""

from __future__ import annotations

import json
import pathlib
from collections.abc import Sequence

import numpy as np

from ._style import _mpl, _save


def risk_figures(rdir: pathlib.Path, out: pathlib.Path, formats: Sequence[str]) -> list[pathlib.Path]:
    """`risky_toe_off_states`: the risk over the toe-off plane (knee angle, knee rate) at
    the initial hip state, the threshold contour and the initial density's 1- and 2-sigma
    ellipses."""
    import xarray as xr

    plt = _mpl()
    ds = xr.open_zarr(rdir / "risk.zarr")
    rep = json.loads((rdir / "risk.json").read_text())
    cfg = ds.attrs.get("config") or {}
    maps = ds["risk_toe_off"].values
    hips = list(zip(ds["hip_theta_h"].values, ds["hip_omega_h"].values))
    th = ds["theta_k_deg"].values
    w = ds["omega_k"].values
    figs = []
    for k, (r, hip) in enumerate(zip(maps, hips)):
        figs += _one_map(plt, r, th, w, hip, rep, cfg, out, formats, "" if len(hips) == 1 else f"_{k}")
    return figs


def _one_map(plt, r, th, w, hip, rep, cfg, out, formats, suffix):
    fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    m = ax.pcolormesh(th, w, np.clip(r, 0, 1).T, shading="nearest", cmap="magma", vmin=0, vmax=1)
    fig.colorbar(m, ax=ax, label="P(max knee outside band before the end of the swing)")
    thr = rep["threshold"]
    if np.nanmin(r) < thr < np.nanmax(r):
        cs = ax.contour(th, w, r.T, levels=[thr], colors="c", linewidths=1.5)
        ax.clabel(cs, fmt={thr: f"P = {thr:g}"}, fontsize=8)
    if initial_ellipses(ax, cfg):
        ax.plot([], [], "w+", ms=10, label="initial mean, 1 and 2 sigma")
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("knee angle at toe-off (deg)")
    ax.set_ylabel("knee rate at toe-off (rad/s)")
    ax.set_title(
        f"Risky toe-off states (hip {np.degrees(hip[0]):.1f} deg, {hip[1]:.2f} rad/s; "
        f"band {rep['band_deg'][0]:g}-{rep['band_deg'][1]:g} deg)",
        fontsize=9,
    )
    return _save(fig, out, "risky_toe_off_states" + suffix, formats)


def initial_ellipses(ax, cfg: dict) -> bool:
    """The config's initial Gaussian over the toe-off plane (knee angle in deg, knee rate):
    its mean and 1- and 2-sigma ellipses, in white; False when the config has none."""
    init = cfg.get("initial") or {}
    if "mean" not in init or "std" not in init:
        return False
    mu, sd = init["mean"], init["std"]
    a = np.linspace(0, 2 * np.pi, 200)
    for k in (1, 2):
        ax.plot(
            np.degrees(mu[1] + k * sd[1] * np.cos(a)),
            mu[3] + k * sd[3] * np.sin(a),
            color="w",
            lw=1,
            ls="-" if k == 1 else "--",
        )
    ax.plot(np.degrees(mu[1]), mu[3], "w+", ms=10)
    return True
