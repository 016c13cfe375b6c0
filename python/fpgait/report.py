"""Figures of a solve (and of a Monte Carlo run of the same config): `fpgait report`.

The figures follow the paper's: the angular density at several times (Fig. 4/6), the
evolution of the knee marginal (Fig. 5/7), median and confidence band against the
noiseless motion, the distribution of the maximum knee angle with the safe band (Fig. 8),
the local Péclet number over the velocity plane and along the noiseless path, and the
FP-versus-Monte-Carlo knee marginal. Angles are shown in degrees; colormaps are the
colour-blind-safe `cividis`/`viridis` and the Okabe–Ito palette.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from typing import Sequence

import numpy as np

# Okabe & Ito (2008) colour-blind-safe palette.
_BLUE, _ORANGE, _GREEN, _VERMILION, _SKY, _PURPLE, _GREY = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#56B4E9",
    "#CC79A7",
    "#555555",
)
_ZONE_COLOURS = (_SKY, _ORANGE, _BLUE)  # diffusion, balanced, drift


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: pathlib.Path, name: str, formats: Sequence[str]) -> list[pathlib.Path]:
    paths = []
    for ext in formats:
        p = out / f"{name}.{ext}"
        fig.savefig(p, dpi=150, bbox_inches="tight")
        paths.append(p)
    _mpl().close(fig)
    return paths


def verdict_line(summary: dict, mc_summary: dict | None = None) -> str | None:
    """The one-line answer: from the Monte Carlo maximum-knee distribution when there is
    one, else from the FP knee marginal at `t*`."""
    mk = (mc_summary or {}).get("max_knee")
    if mk:
        cmp = ">" if mk["reached"] else "<="
        word = "limit state reached" if mk["reached"] else "limit state not reached"
        lo, hi = mk["band_deg"]
        return (
            f"{word}: P(max knee angle outside {lo:g}-{hi:g} deg) = {mk['probability_outside']:.3f} "
            f"+- {mk['standard_error']:.3f} {cmp} {mk['threshold']:g} (Monte Carlo)"
        )
    ls = summary.get("limit_state")
    if ls:
        cmp = ">" if ls["reached"] else "<="
        word = "limit state reached" if ls["reached"] else "limit state not reached"
        lo, hi = ls["band_deg"]
        return (
            f"{word}: P(knee outside {lo:g}-{hi:g} deg at t* = {ls['t_star']:.3f} s) = "
            f"{ls['probability_outside']:.3f} {cmp} {ls['threshold']:g} (Fokker-Planck)"
        )
    return None


def report(
    solution_dir: "str | os.PathLike",
    mc_dir: "str | os.PathLike | None" = None,
    out: "str | os.PathLike | None" = None,
    *,
    formats: Sequence[str] = ("png", "pdf"),
    n_times: int = 6,
) -> dict:
    """Write the figures of a solve (`solution_dir` from `fpgait solve`) and, with
    `mc_dir` (from `fpgait mc` on the same config), the Monte Carlo ones, into `out`
    (default `solution_dir/figures`). Returns `{"figures": [paths], "verdict": str|None}`.
    """
    import xarray as xr

    from ._api import Problem, peclet_along, peclet_plane

    plt = _mpl()
    sdir = pathlib.Path(solution_dir)
    if not (sdir / "solution.zarr").exists() and (sdir / "spectrum.json").exists():
        out = pathlib.Path(out) if out is not None else sdir / "figures"
        out.mkdir(parents=True, exist_ok=True)
        return {"figures": spectrum_figures(sdir, out, formats), "verdict": None}
    if not (sdir / "solution.zarr").exists():
        raise FileNotFoundError(f"{sdir} holds neither solution.zarr (fpgait solve) nor spectrum.json (fpgait spectrum)")
    ds = xr.open_zarr(sdir / "solution.zarr")
    summary = json.loads((sdir / "summary.json").read_text())
    mc = mc_summary = None
    if mc_dir is not None:
        mdir = pathlib.Path(mc_dir)
        mc = xr.open_zarr(mdir / "mc.zarr")
        mc_summary = json.loads((mdir / "summary.json").read_text())
    out = pathlib.Path(out) if out is not None else sdir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    two_dof = "theta_k" in ds.dims
    t = ds["time"].values
    figs: list[pathlib.Path] = []
    idx = np.unique(np.linspace(0, len(t) - 1, min(n_times, len(t))).round().astype(int))

    # --- angular density at several times (paper Fig. 4/6) ---
    if two_dof:
        fig, axes = plt.subplots(1, len(idx), figsize=(3.0 * len(idx), 3.2), sharey=True, constrained_layout=True)
        axes = np.atleast_1d(axes)
        th, tk = ds["theta_h_deg"].values, ds["theta_k_deg"].values
        for ax, i in zip(axes, idx):
            p = ds["p_theta"].isel(time=i).values
            m = ax.pcolormesh(th, tk, p.T, cmap="cividis", shading="nearest")
            ax.set_title(f"t = {t[i]:.3f} s")
            ax.set_xlabel(r"hip angle $\theta_h$ (deg)")
            fig.colorbar(m, ax=ax, label=r"$p_\theta$ (1/rad$^2$)", shrink=0.8)
        axes[0].set_ylabel(r"knee angle $\theta_k$ (deg)")
        fig.suptitle("Probability density in the angle plane")
        figs += _save(fig, out, "p_theta_times", formats)

    # --- evolution of the knee (or single-link) marginal (Fig. 5/7) with median/band ---
    name, qkey, coord = ("p_theta_k", "theta_k_deg", "theta_k_deg") if two_dof else ("p_theta", "theta_deg", "theta_deg")
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    marg = ds[name].values
    m = ax.pcolormesh(t, ds[coord].values, marg.T, cmap="viridis", shading="nearest")
    q = summary["quantiles"][qkey]
    ax.plot(t, q["p50"], color="w", lw=1.5, label="median")
    ax.plot(t, q["p05"], color="w", lw=1, ls="--", label="5 % / 95 %")
    ax.plot(t, q["p95"], color="w", lw=1, ls="--")
    fig.colorbar(m, ax=ax, label="density (1/rad)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(("knee" if two_dof else "hip") + " angle (deg)")
    ax.set_title(("Knee" if two_dof else "Hip") + r" marginal $p(\theta, t)$")
    lo, hi = np.nanmin(q["p05"]), np.nanmax(q["p95"])
    pad = 0.4 * (hi - lo) + 1.0
    ax.set_ylim(lo - pad, hi + pad)
    ax.legend(loc="upper right", fontsize=8)
    figs += _save(fig, out, "marginal_evolution", formats)

    # --- median and band vs noiseless (both joints) ---
    joints = [("theta_h_deg", 0, "hip"), ("theta_k_deg", 1, "knee")] if two_dof else [("theta_deg", 0, "hip")]
    fig, axes = plt.subplots(1, len(joints), figsize=(6 * len(joints), 4), constrained_layout=True)
    axes = np.atleast_1d(axes)
    nl = summary["noiseless"]
    nl_t = np.asarray(nl["t"])
    nl_x = np.degrees(np.asarray(nl["state"]))
    for ax, (key, k, label) in zip(axes, joints):
        q = summary["quantiles"][key]
        ax.fill_between(t, q["p05"], q["p95"], color=_SKY, alpha=0.5, label="FP 5-95 %")
        ax.plot(t, q["p50"], color=_BLUE, lw=2, label="FP median")
        ax.plot(nl_t, nl_x[:, k], color=_VERMILION, lw=1.5, ls="--", label="noiseless")
        if mc_summary is not None:
            mq = mc_summary["quantiles"][key]
            mt = mc_summary["times"]
            ax.plot(mt, mq["p50"], color=_GREEN, lw=1.2, label="MC median")
            ax.plot(mt, mq["p05"], color=_GREEN, lw=0.8, ls=":", label="MC 5 / 95 %")
            ax.plot(mt, mq["p95"], color=_GREEN, lw=0.8, ls=":")
        ls = summary.get("limit_state")
        if ls and label == "knee":
            ax.axhspan(*ls["band_deg"], color=_GREY, alpha=0.12, label="safe band")
            ax.axvline(ls["t_star"], color=_GREY, lw=0.8, ls="-.")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{label} angle (deg)")
        ax.set_title(f"{label.capitalize()}: noiseless vs stochastic")
        ax.legend(fontsize=8)
    figs += _save(fig, out, "median_band_vs_noiseless", formats)

    # --- Péclet: over the velocity plane at chosen times, and along the noiseless path ---
    prob = Problem(ds.attrs["config_toml"])
    states = np.asarray(nl["state"], dtype=np.float64)
    w_path = peclet_along(prob, states)
    pick = idx[[0, len(idx) // 2, -1]] if len(idx) >= 3 else idx
    fig, axes = plt.subplots(1, len(pick) + 1, figsize=(3.6 * (len(pick) + 1), 3.4), constrained_layout=True)
    from matplotlib.colors import BoundaryNorm, ListedColormap

    zcmap = ListedColormap(_ZONE_COLOURS)
    znorm = BoundaryNorm([0, 0.5, 2.0, 1e300], 3)
    wh_axis = ds["omega_h"].values
    for ax, i in zip(axes[:-1], pick):
        x = states[i]
        pp = peclet_plane(prob, x[0], x[1] if two_dof else 0.0)
        w = np.abs(pp["w_k"] if two_dof else pp["w_h"])
        if two_dof:
            m = ax.pcolormesh(ds["omega_h"].values, ds["omega_k"].values, w.T, cmap=zcmap, norm=znorm, shading="nearest")
            ax.set_xlabel(r"$\omega_h$ (rad/s)")
            ax.set_ylabel(r"$\omega_k$ (rad/s)")
            ax.plot(x[2], x[3], "k+", ms=10)
        else:
            ax.plot(wh_axis, w[:, 0], color=_BLUE)
            ax.set_yscale("log")
            ax.set_xlabel(r"$\omega$ (rad/s)")
        ax.set_title(f"|w| along $\\omega_{{k}}$, t = {nl_t[i]:.2f} s" if two_dof else f"|w|, t = {nl_t[i]:.2f} s", fontsize=9)
    ax = axes[-1]
    for k, (lab, col) in enumerate([("hip", _BLUE), ("knee", _VERMILION)][: 2 if two_dof else 1]):
        ax.semilogy(nl_t, np.abs(w_path[:, k]), color=col, label=lab)
    ax.axhspan(1e-12, 0.5, color=_ZONE_COLOURS[0], alpha=0.15, label="diffusion dominated")
    ax.axhspan(0.5, 2.0, color=_ZONE_COLOURS[1], alpha=0.25, label="balanced")
    ax.axhspan(2.0, 1e12, color=_ZONE_COLOURS[2], alpha=0.10, label="drift dominated")
    finite = np.abs(w_path[np.isfinite(w_path)])
    if finite.size:
        ax.set_ylim(max(finite.min() / 3, 1e-4), finite.max() * 3)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|w| on the noiseless path")
    ax.set_title("Local Péclet number along the path", fontsize=9)
    ax.legend(fontsize=7)
    if two_dof:
        cb = fig.colorbar(m, ax=axes[:-1].tolist(), ticks=[0.25, 1.0, 1e100], shrink=0.8)
        cb.ax.set_yticklabels(["<0.5 diffusion", "0.5-2 balanced", ">2 drift"])
    figs += _save(fig, out, "peclet", formats)

    # --- Monte Carlo figures ---
    if mc is not None and two_dof and "theta_k_max_deg" in mc:
        mk = mc_summary.get("max_knee") or {}
        kmax = mc["theta_k_max_deg"].values
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        ax.hist(kmax, bins=80, density=True, color=_BLUE, alpha=0.8)
        if mk:
            ax.axvspan(*mk["band_deg"], color=_GREEN, alpha=0.15, label=f"safe band {mk['band_deg'][0]:g}-{mk['band_deg'][1]:g} deg")
            ax.set_title(
                f"Maximum knee angle over the swing: P(outside) = {mk['probability_outside']:.3f} "
                f"(threshold {mk['threshold']:g})",
                fontsize=9,
            )
            ax.legend(fontsize=8)
        ax.set_xlabel(r"max$_t\,\theta_k$ (deg)")
        ax.set_ylabel("density (1/deg)")
        figs += _save(fig, out, "max_knee_distribution", formats)

    if mc is not None:
        ls = summary.get("limit_state")
        t_star = ls["t_star"] if ls else t[len(t) // 2]
        i = int(np.argmin(np.abs(t - t_star)))
        j = int(np.argmin(np.abs(mc["time"].values - t_star)))
        fp_m = ds[name].isel(time=i).values
        mc_m = mc[name].isel(time=j).values
        x = ds[coord].values
        d = np.deg2rad(x[1] - x[0])
        l1 = float(np.sum(np.abs(fp_m - mc_m)) * d)
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        ax.step(x, mc_m, where="mid", color=_GREY, lw=1, label=f"Monte Carlo ({mc_summary['paths']} paths)")
        ax.plot(x, fp_m, color=_BLUE, lw=2, label="Fokker-Planck")
        if ls:
            ax.axvspan(*ls["band_deg"], color=_GREEN, alpha=0.12, label="safe band")
        sel = fp_m > 1e-3 * fp_m.max()
        if sel.any():
            ax.set_xlim(x[sel].min() - 5, x[sel].max() + 5)
        ax.set_xlabel(("knee" if two_dof else "hip") + " angle (deg)")
        ax.set_ylabel("density (1/rad)")
        ax.set_title(f"FP vs MC marginal at t = {t[i]:.3f} s (L1 distance {l1:.3f})", fontsize=9)
        ax.legend(fontsize=8)
        figs += _save(fig, out, "fp_vs_mc_marginal", formats)

    if (sdir / "spectrum.json").exists():
        figs += spectrum_figures(sdir, out, formats)

    verdict = verdict_line(summary, mc_summary)
    (out / "verdict.txt").write_text((verdict or "no limit state configured") + "\n")
    return {"figures": figs, "verdict": verdict}


def spectrum_figures(sdir: pathlib.Path, out: pathlib.Path, formats: Sequence[str] = ("png", "pdf")) -> list[pathlib.Path]:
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
            ax.loglog(xs, np.exp(w["log_prefactor"]) * xs ** w["exponent_fit"], color=_VERMILION,
                      label=f"fit: exponent {w['exponent_fit']:.2f}")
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


def main(argv: Sequence[str] | None = None) -> int:
    """`fpgait report DIR [--mc DIR] [--out DIR]`."""
    import argparse

    ap = argparse.ArgumentParser(prog="fpgait report", description="Figures of a solve (and of a Monte Carlo run).")
    ap.add_argument("dir", help="directory written by `fpgait solve` (and/or `fpgait spectrum`)")
    ap.add_argument("--mc", help="directory written by `fpgait mc` on the same config")
    ap.add_argument("--out", help="figure directory (default DIR/figures)")
    ap.add_argument("--format", action="append", help="png and/or pdf (default both)")
    a = ap.parse_args(argv)
    try:
        r = report(a.dir, a.mc, a.out, formats=tuple(a.format or ("png", "pdf")))
    except FileNotFoundError as e:
        print(f"fpgait report: {e}")
        return 1
    for p in r["figures"]:
        print(f"wrote {p}")
    if r["verdict"]:
        print(r["verdict"])
    return 0


# --------------------------------------------------------------------------------------
# Identification figures (issue 5): paper Fig. 2 and Fig. 3, residual autocorrelation.


def identification_figures(model, tel, strides, whiteness, out, *, synthetic=False, formats=("png", "pdf")):
    """Fig. 3 (telemetry vs model forecast on held-out strides) and the residual
    autocorrelation with its whiteness verdicts (``whiteness``: joint -> WhitenessReport,
    from :func:`fpgait.identify.residual_whiteness`)."""
    import torch

    from .neural_sde import DTYPE, simulate

    plt = _mpl()
    out = pathlib.Path(out)
    strides = list(strides)
    show = strides[: min(3, len(strides))]
    fig, axes = plt.subplots(2, len(show), figsize=(4.2 * len(show), 5.6), squeeze=False, sharey="row")
    gen = torch.Generator().manual_seed(7)
    for c, s in enumerate(show):
        idx = np.flatnonzero(tel.stride == s)
        t = tel.time[idx] - tel.time[idx[0]]
        dt = float(np.median(np.diff(tel.time[idx])))
        x0 = torch.as_tensor(np.repeat(tel.states[idx[:1]], 200, 0))
        u = torch.full((200,), float(tel.valve[idx[0]]), dtype=DTYPE)
        with torch.no_grad():
            paths = simulate(model.accel, model.cholesky, x0, u, (len(idx) - 1) * dt, dt, 5, gen).numpy()
            det = simulate(model.accel, lambda x, uu: tuple(torch.zeros(len(x), dtype=DTYPE) for _ in range(3)),
                           x0[:1], u[:1], (len(idx) - 1) * dt, dt, 5, gen).numpy()[:, 0]
        for r, (j, name) in enumerate(((1, "knee"), (0, "hip"))):
            ax = axes[r][c]
            lo, hi = np.percentile(np.degrees(paths[:, :, j]), [5, 95], axis=1)
            ax.fill_between(t, lo, hi, color=_SKY, alpha=0.35, lw=0, label="model 5–95 %")
            ax.plot(t, np.degrees(tel.states[idx, j]), color="k", lw=1.6, label="telemetry")
            ax.plot(t, np.degrees(det[:, j]), color=_ORANGE, lw=1.6, ls="--", label="model forecast (noiseless)")
            ax.set_xlabel("time from toe-off (s)")
            if c == 0:
                ax.set_ylabel(f"{name} angle (deg)")
            if r == 0:
                ax.set_title(f"held-out stride {s}, valve {tel.valve[idx[0]]:.2f}"
                             + (f", {tel.speed[idx[0]]:.1f} m/s" if np.isfinite(tel.speed[idx[0]]) else ""))
    axes[0][0].legend(frameon=False, fontsize=8)
    if synthetic:
        fig.suptitle("SYNTHETIC telemetry vs trained Neural SDE (paper Fig. 3)", fontsize=10)
    fig.tight_layout()
    paths_written = _save(fig, out, "fig3_forecast", formats)

    dt = float(np.median(np.diff(tel.time)))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, name in zip(axes, ("hip", "knee")):
        w = whiteness[name]
        lags = np.arange(len(w.acf)) * dt * 1e3
        ax.bar(lags, w.acf, width=dt * 1e3 * 0.6, color=_BLUE)
        band = 1.96 / math.sqrt(w.n)
        ax.axhspan(-band, band, color="0.85", zorder=0, label="95 % white-noise band")
        ax.set_xlabel("lag (ms)")
        ax.set_title(f"{name} residuals: {'white' if w.white else 'correlated'} (LB p = {w.ljung_box_p:.2g})", fontsize=9)
    axes[0].set_ylabel("autocorrelation")
    axes[0].legend(frameon=False, fontsize=8)
    paths_written += _save(fig, out, "residual_acf", formats)
    return paths_written


def acceleration_surface(n, omega, res, states, acc, out_stem, formats=("png", "pdf")):
    """Paper Fig. 2: the hip acceleration on the 1-DOF grid (``n = (n_theta, n_omega)``
    cells, rates in ``omega``) — kernel regression blended into the pendulum, the data,
    and where the prior takes over."""
    plt = _mpl()
    out_stem = pathlib.Path(out_stem)
    nth, nw = n
    lo, hi = omega
    th = np.degrees(-math.pi + (np.arange(nth) + 0.5) * 2 * math.pi / nth)
    w = lo + (np.arange(nw) + 0.5) * (hi - lo) / nw
    a = np.asarray(res["a3"]).reshape(nth, nw)
    wt = np.asarray(res["weight"]).reshape(nth, nw)
    keep = (th > -90) & (th < 120)
    fig = plt.figure(figsize=(12, 4.4))
    fig.subplots_adjust(wspace=0.45)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    T, W = np.meshgrid(th[keep], w, indexing="ij")
    ax.plot_surface(T, W, a[keep], cmap="cividis", linewidth=0, alpha=0.85)
    ax.scatter(np.degrees(states[::7, 0]), states[::7, 1], acc[::7], s=1, color="k", alpha=0.3)
    ax.set_xlabel("hip angle (deg)")
    ax.set_ylabel("hip rate (rad/s)")
    ax.set_zlabel("acceleration (rad/s²)", labelpad=6)
    ax.set_title("kernel regression + pendulum prior", fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    im = ax2.pcolormesh(th[keep], w, wt[keep].T, cmap="viridis", vmin=0, vmax=1, shading="nearest")
    ax2.contour(th[keep], w, wt[keep].T, levels=[0.5], colors="w", linewidths=1)
    ax2.scatter(np.degrees(states[::7, 0]), states[::7, 1], s=1, color=_ORANGE, alpha=0.4)
    ax2.set_xlabel("hip angle (deg)")
    ax2.set_ylabel("hip rate (rad/s)")
    ax2.set_title("data weight w (0 = pendulum prior only)", fontsize=9)
    fig.colorbar(im, ax=ax2, fraction=0.05)
    return _save(fig, out_stem.parent, out_stem.name, formats)
