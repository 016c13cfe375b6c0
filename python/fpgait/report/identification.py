"""Identification figures: telemetry against the trained model's forecasts (the paper's
Fig. 2 and 3), the residual autocorrelation, and the kernel-regression acceleration
surface."""

from __future__ import annotations

import math
import pathlib

import numpy as np

from ._style import _BLUE, _ORANGE, _SKY, _mpl, _save


def identification_figures(model, tel, strides, whiteness, out, *, synthetic=False, formats=("png", "pdf"), tau_c=None):
    """Fig. 3 (telemetry vs model forecast on held-out strides; coloured noise when
    ``tau_c`` is given) and the residual autocorrelation with its whiteness verdicts
    (``whiteness``: joint -> WhitenessReport, from
    :func:`fpgait.identify.residual_whiteness`)."""
    import torch

    from ..identify.neural_sde import DTYPE, simulate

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
            paths = simulate(model.accel, model.cholesky, x0, u, (len(idx) - 1) * dt, dt, 5, gen, tau_c=tau_c).numpy()
            det = simulate(
                model.accel,
                lambda x, uu: tuple(torch.zeros(len(x), dtype=DTYPE) for _ in range(3)),
                x0[:1],
                u[:1],
                (len(idx) - 1) * dt,
                dt,
                5,
                gen,
            ).numpy()[:, 0]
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
                ax.set_title(
                    f"held-out stride {s}, valve {tel.valve[idx[0]]:.2f}"
                    + (f", {tel.speed[idx[0]]:.1f} m/s" if np.isfinite(tel.speed[idx[0]]) else "")
                )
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
        ax.set_title(
            f"{name} residuals: {'white' if w.white else 'correlated'} (LB p = {w.ljung_box_p:.2g})", fontsize=9
        )
    axes[0].set_ylabel("autocorrelation")
    axes[0].legend(frameon=False, fontsize=8)
    paths_written += _save(fig, out, "residual_acf", formats)
    return paths_written


def calibration_figure(cal: dict, out, *, synthetic=False, formats=("png", "pdf")):
    """The calibration of an identified model on held-out strides
    (:func:`fpgait.identify.calibration.calibrate`): coverage of the 5–95 % bands by
    phase of the swing, the PIT histogram of the peak knee flexion, and the population
    peak-knee band against the observed peaks."""
    plt = _mpl()
    out = pathlib.Path(out)
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 3.6))
    ax = axes[0]
    cov = cal["coverage_by_phase"]
    ph = (np.arange(len(cov["knee"])) + 0.5) / len(cov["knee"]) * 100
    ax.axhline(90, color="0.5", lw=1, ls="--", label="nominal 90 %")
    ax.plot(ph, 100 * np.asarray(cov["knee"]), "o-", color=_BLUE, label="knee")
    ax.plot(ph, 100 * np.asarray(cov["hip"]), "s-", color=_ORANGE, label="hip")
    ax.set_ylim(0, 102)
    ax.set_xlabel("phase of the swing (%)")
    ax.set_ylabel("held-out angles inside the 5–95 % band (%)")
    ax.legend(frameon=False, fontsize=8)
    ax = axes[1]
    hist = np.asarray(cal["peak_knee_deg"]["pit_histogram"], float)
    ax.bar(np.arange(10) / 10 + 0.05, hist, width=0.09, color=_SKY)
    ax.axhline(hist.sum() / 10, color="0.4", ls="--", lw=1, label="calibrated (uniform)")
    ax.set_xlabel("PIT of the observed peak knee flexion")
    ax.set_ylabel("strides")
    ax.set_title(f"CRPS {cal['peak_knee_deg']['crps_deg']:.2f} deg", fontsize=9)
    ax.legend(frameon=False, fontsize=8)
    ax = axes[2]
    pk = np.sort(np.asarray(cal["peak_knee_deg"].get("observed", []), float))
    pop = cal.get("population")
    if pop is not None:
        lo, hi = pop["peak_knee_band_deg"]
        ax.axvspan(lo, hi, color=_SKY, alpha=0.4, lw=0, label=f"predicted 5–95 % ({pop['covered']:.0%} covered)")
    if len(pk):
        ax.plot(pk, (np.arange(len(pk)) + 0.5) / len(pk), "k.", ms=4, label="observed peaks (ECDF)")
    ax.set_xlabel("peak knee flexion (deg)")
    ax.set_ylabel("fraction of strides")
    ax.legend(frameon=False, fontsize=8, loc="upper left")
    title = cal["verdict"]
    fig.suptitle(
        ("SYNTHETIC telemetry: " if synthetic else "") + title[:140] + ("…" if len(title) > 140 else ""), fontsize=8
    )
    fig.tight_layout()
    return _save(fig, out.parent, out.stem, formats)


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
