"""Figures of a spectral analysis (`fpgait spectrum` output): eigenvalues, Weyl counting,
stationary measure and leading modes."""

from __future__ import annotations

import json
import pathlib
from collections.abc import Sequence

import numpy as np

from ._style import _BLUE, _GREY, _VERMILION, _mpl, _save


def spectrum_figures(
    sdir: pathlib.Path, out: pathlib.Path, formats: Sequence[str] = ("png", "pdf")
) -> list[pathlib.Path]:
    """Figures of `fpgait spectrum`: eigenvalues in the complex plane, the counting
    function N(Lambda) with its power-law fit, the stationary marginals and the leading
    modes."""
    import xarray as xr

    plt = _mpl()
    rep = json.loads((sdir / "spectrum.json").read_text())
    figs: list[pathlib.Path] = []
    ev = np.asarray(rep["eigenvalues"], dtype=float).reshape(-1, 2)
    res = np.asarray(rep["residuals"], dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    m = ax.scatter(ev[:, 0], ev[:, 1], c=np.log10(np.maximum(res, 1e-300)), cmap="viridis", s=30)
    fig.colorbar(m, ax=ax, label="log10 residual")
    ax.axvline(0, color=_GREY, lw=0.8)
    ax.set_xlabel(r"Re $\lambda$ (1/s)")
    ax.set_ylabel(r"Im $\lambda$ (1/s)")
    ax.set_title(
        f"Leading eigenvalues ({rep['route']}): gap {rep['spectral_gap']:.3g} 1/s, "
        f"relaxation {rep['relaxation_time_s']:.3g} s",
        fontsize=9,
    )
    figs += _save(fig, out, "eigenvalues", formats)

    w = rep["weyl"]
    lam, cnt = np.asarray(w["lambda"]), np.asarray(w["count"])
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    if lam.size:
        ax.loglog(lam, cnt, "o", color=_BLUE, label=r"$N(\Lambda)$ computed")
        if np.isfinite(w["exponent_fit"]):
            xs = np.geomspace(lam.min(), lam.max(), 50)
            ax.loglog(
                xs,
                np.exp(w["log_prefactor"]) * xs ** w["exponent_fit"],
                color=_VERMILION,
                label=f"fit: exponent {w['exponent_fit']:.2f}",
            )
            # Reference slope of the OU-lattice (Weyl-type) prediction through the last point.
            d = w["exponent_predicted"]
            ax.loglog(xs, cnt[-1] * (xs / lam[-1]) ** d, color=_GREY, ls="--", label=f"slope {d:g} (OU lattice)")
    mb = rep["mode_budget"]
    ax.set_xlabel(r"$\Lambda$ = |$\lambda$| (1/s)")
    ax.set_ylabel(r"$N(\Lambda)$")
    ax.set_title(
        f"Counting function; mode budget (eps = {mb['epsilon']:g} from t = {mb['t_min']:g} s): "
        f"{mb['modes_estimated']:.3g} modes",
        fontsize=8,
    )
    ax.legend(fontsize=8)
    figs += _save(fig, out, "weyl_counting", formats)

    md = xr.open_zarr(sdir / "modes.zarr")
    two_dof = "theta_k" in md.dims
    if two_dof:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
        a = md["p_theta"].isel(mode=0).values
        m0 = axes[0].pcolormesh(md["theta_h_deg"], md["theta_k_deg"], a.T, cmap="cividis", shading="nearest")
        fig.colorbar(m0, ax=axes[0], label=r"$p_\theta$ (1/rad$^2$)")
        axes[0].set_xlabel(r"$\theta_h$ (deg)")
        axes[0].set_ylabel(r"$\theta_k$ (deg)")
        b = md["p_omega"].isel(mode=0).values
        m1 = axes[1].pcolormesh(md["omega_h"], md["omega_k"], b.T, cmap="cividis", shading="nearest")
        fig.colorbar(m1, ax=axes[1], label=r"$p_\omega$ (s$^2$/rad$^2$)")
        axes[1].set_xlabel(r"$\omega_h$ (rad/s)")
        axes[1].set_ylabel(r"$\omega_k$ (rad/s)")
    else:
        fig, axes = plt.subplots(1, 1, figsize=(5.5, 4), constrained_layout=True)
        axes = np.atleast_1d(axes)
        a = md["p"].isel(mode=0).values
        m0 = axes[0].pcolormesh(md["theta_deg"], md["omega"], a.T, cmap="cividis", shading="nearest")
        fig.colorbar(m0, ax=axes[0], label="p (s/rad^2)")
        axes[0].set_xlabel(r"$\theta$ (deg)")
        axes[0].set_ylabel(r"$\omega$ (rad/s)")
    fig.suptitle("Stationary invariant measure (marginals)")
    figs += _save(fig, out, "stationary_measure", formats)

    n_modes = min(4, md.sizes["mode"] - 1)
    if n_modes > 0:
        var = "p_theta" if two_dof else "p"
        fig, axes = plt.subplots(1, n_modes, figsize=(3.4 * n_modes, 3.2), constrained_layout=True)
        axes = np.atleast_1d(axes)
        for k, ax in enumerate(axes, start=1):
            f = md[var].isel(mode=k).values
            lim = np.nanmax(np.abs(f)) or 1.0
            xs = md["theta_h_deg"] if two_dof else md["theta_deg"]
            ys = md["theta_k_deg"] if two_dof else md["omega"]
            ax.pcolormesh(xs, ys, f.T, cmap="PuOr", vmin=-lim, vmax=lim, shading="nearest")
            lam_k = ev[k - 1] if k - 1 < len(ev) else (np.nan, np.nan)
            ax.set_title(f"mode {k}: {lam_k[0]:.2f}{lam_k[1]:+.2f}i 1/s", fontsize=8)
            ax.set_xlabel(("hip " if two_dof else "") + "angle (deg)")
        axes[0].set_ylabel("knee angle (deg)" if two_dof else "omega (rad/s)")
        fig.suptitle("Leading eigenmodes (real part, angle marginal)")
        figs += _save(fig, out, "eigenmodes", formats)
    return figs
