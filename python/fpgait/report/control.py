"""The figure of a control solve (`fpgait control`): the optimal valve over the toe-off
plane and the risk it leaves, beside the best constant valve's."""

from __future__ import annotations

import json
import pathlib
from collections.abc import Sequence

import numpy as np

from ._style import _mpl, _save
from .risk import initial_ellipses


def control_figures(cdir: pathlib.Path, out: pathlib.Path, formats: Sequence[str]) -> list[pathlib.Path]:
    """`valve_policy`: three panels over the toe-off plane (knee angle, knee rate) at the
    initial hip state and t = 0: the optimal valve setting (feedback) or the schedule,
    the optimal risk, and the best constant valve's risk, with the initial density's
    1- and 2-sigma ellipses."""
    import xarray as xr

    plt = _mpl()
    ds = xr.open_zarr(cdir / "policy.zarr")
    rep = json.loads((cdir / "control.json").read_text())
    cfg = ds.attrs.get("config") or {}
    th = ds["theta_k_deg"].values
    w = ds["omega_k"].values
    # The mode a toe-off state starts in: "not yet reached" below the band's lower edge.
    mode = 1 if ds.sizes.get("mode", 1) == 2 else 0
    lo = rep["band_deg"][0]
    pick = lambda a: np.where((th < lo)[:, None], a[mode], a[0])  # noqa: E731
    r_opt = pick(ds["risk_optimal_toe_off"].values)
    r_con = pick(ds["risk_constant_toe_off"].values)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    if "valve_toe_off" in ds:
        u = pick(ds["valve_toe_off"].values)
        m = axes[0].pcolormesh(th, w, u.T, shading="nearest", cmap="viridis", vmin=0, vmax=1)
        fig.colorbar(m, ax=axes[0], label="optimal valve setting u at t = 0")
        axes[0].set_title("Optimal feedback valve at toe-off", fontsize=9)
    else:
        s = rep["schedule"]
        edges = s["edges_s"]
        u = [s["values"][i] for i in s["index"]]
        axes[0].step(edges, u + [u[-1]], where="post", color="C0", lw=2)
        axes[0].axhline(rep["constant"]["valve"], color="0.5", ls="--", label="best constant")
        axes[0].set_xlabel("time in the swing (s)")
        axes[0].set_ylabel("valve setting u")
        axes[0].set_ylim(-0.05, 1.05)
        axes[0].legend(fontsize=8)
        axes[0].set_title("Optimal valve schedule", fontsize=9)
    for ax, r, title in (
        (axes[1], r_opt, f"Risk with the optimal valve (P = {rep['optimal']['probability']:.3f})"),
        (
            axes[2],
            r_con,
            f"Best constant valve u = {rep['constant']['valve']:g} (P = {rep['constant']['probability']:.3f})",
        ),
    ):
        m = ax.pcolormesh(th, w, np.clip(r, 0, 1).T, shading="nearest", cmap="magma", vmin=0, vmax=1)
        ax.set_title(title, fontsize=9)
        thr = rep["threshold"]
        if np.nanmin(r) < thr < np.nanmax(r):
            ax.contour(th, w, r.T, levels=[thr], colors="c", linewidths=1.2)
    fig.colorbar(m, ax=list(axes[1:]), label="P(limit state | toe-off state)")
    panels = list(axes[1:]) + ([axes[0]] if "valve_toe_off" in ds else [])
    for ax in panels:
        initial_ellipses(ax, cfg)
        ax.set_xlabel("knee angle at toe-off (deg)")
        ax.set_ylabel("knee rate at toe-off (rad/s)")
    return _save(fig, out, "valve_policy", formats)
