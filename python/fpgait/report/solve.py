"""Figures of a solve and of a Monte Carlo run of the same config, and the verdict line."""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from ._style import _BLUE, _GREEN, _GREY, _SKY, _VERMILION, _ZONE_COLOURS, _mpl, _save
from .spectrum import spectrum_figures


def verdict_line(summary: dict, mc_summary: dict | None = None) -> str | None:
    """The one-line answer. The Fokker-Planck limit state over the swing when the config
    asked for it (with the Monte Carlo's value beside it when there is one), else the
    Monte Carlo maximum-knee distribution, else the FP knee marginal at `t*`; the line
    names the definition it applies."""
    from .._core import verdict_line as sentence

    mk = (mc_summary or {}).get("max_knee")
    ov = (summary.get("limit_state") or {}).get("over_swing")
    if ov:
        lo, hi = ov["band_deg"]
        event = f"max knee angle outside {lo:g}-{hi:g} deg over the swing"
        how = "Fokker-Planck"
        if mk:
            how += f"; Monte Carlo {mk['probability_outside']:.3f} +- {mk['standard_error']:.3f}"
        return sentence(ov["reached"], event, f"{ov['probability_outside']:.3f}", ov["threshold"]) + f" ({how})"
    if mk:
        lo, hi = mk["band_deg"]
        p = f"{mk['probability_outside']:.3f} +- {mk['standard_error']:.3f}"
        event = f"max knee angle outside {lo:g}-{hi:g} deg"
        return sentence(mk["reached"], event, p, mk["threshold"]) + " (Monte Carlo)"
    ls = summary.get("limit_state")
    if ls:
        lo, hi = ls["band_deg"]
        event = f"knee outside {lo:g}-{hi:g} deg at t* = {ls['t_star']:.3f} s"
        p = f"{ls['probability_outside']:.3f}"
        return sentence(ls["reached"], event, p, ls["threshold"]) + " (Fokker-Planck)"
    return None


def report(
    solution_dir: str | os.PathLike,
    mc_dir: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    *,
    formats: Sequence[str] = ("png", "pdf"),
    n_times: int = 6,
) -> dict:
    """Write the figures of a solve (`solution_dir` from `fpgait solve`) and, with
    `mc_dir` (from `fpgait mc` on the same config), the Monte Carlo ones, into `out`
    (default `solution_dir/figures`). Returns `{"figures": [paths], "verdict": str|None}`.
    """
    import xarray as xr

    from .._api import Problem, peclet_along, peclet_plane

    plt = _mpl()
    sdir = pathlib.Path(solution_dir)
    if not (sdir / "solution.zarr").exists() and (sdir / "risk.zarr").exists():
        from .risk import risk_figures

        out = pathlib.Path(out) if out is not None else sdir / "figures"
        out.mkdir(parents=True, exist_ok=True)
        return {"figures": risk_figures(sdir, out, formats), "verdict": None}
    if not (sdir / "solution.zarr").exists() and (sdir / "policy.zarr").exists():
        from .control import control_figures

        out = pathlib.Path(out) if out is not None else sdir / "figures"
        out.mkdir(parents=True, exist_ok=True)
        return {"figures": control_figures(sdir, out, formats), "verdict": None}
    if not (sdir / "solution.zarr").exists() and (sdir / "spectrum.json").exists():
        out = pathlib.Path(out) if out is not None else sdir / "figures"
        out.mkdir(parents=True, exist_ok=True)
        return {"figures": spectrum_figures(sdir, out, formats), "verdict": None}
    if not (sdir / "solution.zarr").exists():
        raise FileNotFoundError(
            f"{sdir} holds none of solution.zarr (fpgait solve), spectrum.json (fpgait spectrum), "
            "risk.zarr (fpgait risk), policy.zarr (fpgait control)"
        )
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
    name, qkey, coord = (
        ("p_theta_k", "theta_k_deg", "theta_k_deg") if two_dof else ("p_theta", "theta_deg", "theta_deg")
    )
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
            m = ax.pcolormesh(
                ds["omega_h"].values, ds["omega_k"].values, w.T, cmap=zcmap, norm=znorm, shading="nearest"
            )
            ax.set_xlabel(r"$\omega_h$ (rad/s)")
            ax.set_ylabel(r"$\omega_k$ (rad/s)")
            ax.plot(x[2], x[3], "k+", ms=10)
        else:
            ax.plot(wh_axis, w[:, 0], color=_BLUE)
            ax.set_yscale("log")
            ax.set_xlabel(r"$\omega$ (rad/s)")
        ax.set_title(
            f"|w| along $\\omega_{{k}}$, t = {nl_t[i]:.2f} s" if two_dof else f"|w|, t = {nl_t[i]:.2f} s", fontsize=9
        )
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
            ax.axvspan(
                *mk["band_deg"],
                color=_GREEN,
                alpha=0.15,
                label=f"safe band {mk['band_deg'][0]:g}-{mk['band_deg'][1]:g} deg",
            )
            ax.set_title(
                f"Maximum knee angle over the swing: P(outside) = {mk['probability_outside']:.3f} "
                f"(threshold {mk['threshold']:g})",
                fontsize=9,
            )
            ax.legend(fontsize=8)
        ax.set_xlabel(r"max$_t\,\theta_k$ (deg)")
        ax.set_ylabel("density (1/deg)")
        figs += _save(fig, out, "max_knee_distribution", formats)

    fpd = summary.get("first_passage")
    if fpd and two_dof:
        fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
        if mc is not None and "theta_k_max_deg" in mc:
            kmax = np.sort(mc["theta_k_max_deg"].values)
            ax.plot(kmax, np.arange(1, kmax.size + 1) / kmax.size, color=_GREY, lw=1.2, label="Monte Carlo")
        ax.plot(fpd["levels_deg"], fpd["cdf"], "o-", color=_BLUE, lw=1.5, label="Fokker-Planck (barrier solves)")
        ls = summary.get("limit_state")
        if ls:
            ax.axvspan(*ls["band_deg"], color=_GREEN, alpha=0.12, label="safe band")
        ax.set_xlabel(r"knee level $L$ (deg)")
        ax.set_ylabel(r"P(max$_t\,\theta_k \leq L$)")
        ax.set_title("Distribution of the maximum knee angle over the swing", fontsize=9)
        ax.legend(fontsize=8)
        figs += _save(fig, out, "max_knee_cdf", formats)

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
