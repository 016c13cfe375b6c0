"""Cross-check of examples/swing.toml: an Euler-Maruyama ensemble of the same two-link SDE
in NumPy (a deliberately independent second implementation of docs/method.md, "The
model"), compared with the Fokker-Planck knee quantiles of a finished `fpgait solve` run.

    python examples/mc_check_swing.py out/swing [--paths 200000]

This is a validation script, not part of the product (the product's Monte Carlo is
`fpgait mc`, a separate Rust implementation). Parameters are those of examples/swing.toml (Winter adult preset, 75 kg,
1.75 m; valve 0.5).
"""

import argparse
import json
import math
import pathlib

import numpy as np

M, H = 75.0, 1.75
m1 = 0.100 * M
L1 = 0.245 * H
c1 = 0.433 * L1
I1 = m1 * (0.323 * L1) ** 2
m2 = 0.061 * M
L2 = 0.246 * H
c2 = 0.606 * L2
I2 = m2 * (0.416 * L2) ** 2
G = 9.81
C_HIP, U = 0.5, 0.5
C_FLEX = 0.05 + U * (1.5 - 0.05)
C_EXT = 0.5 + U * (4.0 - 0.5)
W_BLEND = 0.2
SIGMA = (0.5, 0.25)
BETA = m2 * L1 * c2


def drift(th, tk, wh, wk):
    cb = BETA * np.cos(tk)
    m22 = I2 + m2 * c2**2
    m11 = I1 + m1 * c1**2 + m2 * L1**2 + m22 + 2 * cb
    m12 = -(m22 + cb)
    det = m11 * m22 - m12 * m12
    sa = np.sin(th - tk)
    g1 = G * ((m1 * c1 + m2 * L1) * np.sin(th) + m2 * c2 * sa)
    g2 = -G * m2 * c2 * sa
    s = BETA * np.sin(tk)
    h1 = s * wk * (wk - 2 * wh)
    h2 = s * wh * wh
    ck = C_EXT + 0.5 * (1 + np.tanh(wk / W_BLEND)) * (C_FLEX - C_EXT)
    r1 = -C_HIP * wh - h1 - g1
    r2 = -ck * wk - h2 - g2
    i11, i12, i22 = m22 / det, -m12 / det, m11 / det
    return i11 * r1 + i12 * r2, i12 * r1 + i22 * r2, (i11, i12, i22)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run", help="directory of an `fpgait solve examples/swing.toml` run")
    ap.add_argument("--paths", type=int, default=200_000)
    ap.add_argument("--dt", type=float, default=0.0005)
    a = ap.parse_args()
    s = json.loads((pathlib.Path(a.run) / "summary.json").read_text())
    rng = np.random.default_rng(0)
    n = a.paths
    th = rng.normal(-0.17, 0.06, n)
    tk = rng.normal(0.70, 0.06, n)
    wh = rng.normal(3.5, 0.3, n)
    wk = rng.normal(6.0, 0.3, n)
    targets = {round(t, 6) for t in s["times"]}
    k_end = int(round(s["times"][-1] / a.dt))
    q = s["quantiles"]["theta_k_deg"]
    print("   t     MC p05  p50  p95  P_out |  FP p05  p50  p95")
    for k in range(1, k_end + 1):
        a3, a4, (i11, i12, i22) = drift(th, tk, wh, wk)
        dwh = rng.normal(0, math.sqrt(a.dt), n)
        dwk = rng.normal(0, math.sqrt(a.dt), n)
        th, tk = th + wh * a.dt, tk + wk * a.dt
        wh, wk = (
            wh + a3 * a.dt + i11 * SIGMA[0] * dwh + i12 * SIGMA[1] * dwk,
            wk + a4 * a.dt + i12 * SIGMA[0] * dwh + i22 * SIGMA[1] * dwk,
        )
        t = round(k * a.dt, 6)
        if t in targets and (k % max(1, int(round(0.05 / a.dt))) == 0 or k == k_end):
            d = np.degrees(tk)
            p05, p50, p95 = np.percentile(d, [5, 50, 95])
            p_out = np.mean((d < 45) | (d > 65))
            i = min(range(len(s["times"])), key=lambda j: abs(s["times"][j] - t))
            print(
                f"{t:6.3f}  {p05:6.1f} {p50:5.1f} {p95:5.1f}  {p_out:.3f} | {q['p05'][i]:6.1f} {q['p50'][i]:5.1f} {q['p95'][i]:5.1f}"
            )
    if s.get("limit_state"):
        print("FP limit state:", s["limit_state"])


if __name__ == "__main__":
    main()
