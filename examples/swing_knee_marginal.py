"""Solve the swing-phase example from Python and plot the knee marginal over time.

    python examples/swing_knee_marginal.py [--coarse] [--out knee.png]

Runs `examples/swing.toml` (or a coarse version of it with --coarse, as the tests do),
then draws p(theta_k, t) with the knee median, the 5-95 % band and the noiseless knee
angle, in degrees.
"""

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import tomllib  # noqa: E402

import fpgait  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coarse", action="store_true", help="a 24x24x16x16 grid (seconds)")
    ap.add_argument("--out", default="knee_marginal.png")
    a = ap.parse_args()
    cfg = tomllib.loads((HERE / "swing.toml").read_text())
    if a.coarse:
        cfg["grid"]["n"] = [24, 24, 16, 16]
    # The knee marginal needs the solve only, not the first-passage (barrier) solves.
    cfg["analysis"].pop("first_passage", None)
    cfg["analysis"]["limit_state"].pop("definition", None)
    sol = fpgait.solve(cfg, progress="tqdm" if not a.coarse else None)
    ds = sol.to_xarray()
    s = sol.summary
    t = ds.time.values
    knee = ds.theta_k_deg.values
    pk = ds.p_theta_k.values.T * (np.pi / 180.0)  # density per degree
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    m = ax.pcolormesh(t, knee, pk, shading="nearest", cmap="viridis")
    fig.colorbar(m, ax=ax, label=r"$p(\theta_k, t)$ (1/deg)")
    q = s["quantiles"]["theta_k_deg"]
    ax.plot(t, q["p50"], color="white", lw=2, label="median")
    ax.fill_between(t, q["p05"], q["p95"], color="white", alpha=0.25, label="5-95 % band")
    ax.plot(
        s["noiseless"]["t"],
        np.degrees([x[1] for x in s["noiseless"]["state"]]),
        "--",
        color="orange",
        lw=2,
        label="noiseless",
    )
    ax.set_ylim(-40, 110)
    ax.set_xlabel("time since toe-off (s)")
    ax.set_ylabel(r"knee flexion $\theta_k$ (deg)")
    ax.set_title(f"Knee angle distribution over the swing (fpgait, {s['scheme']} scheme)")
    ax.legend(loc="upper right")
    fig.savefig(a.out, dpi=120)
    ls = sol.limit_state
    if ls:
        verdict = "reached" if ls["reached"] else "not reached"
        print(
            f"limit state {verdict}: P(knee outside {ls['band_deg'][0]}-{ls['band_deg'][1]} deg at t* = {ls['t_star']:.3f} s) = {ls['probability_outside']:.3f}"
        )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
