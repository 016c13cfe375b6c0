"""Control cost: the dynamic program's wall time per control interval and per setting
against one forward Fokker–Planck step on the same grid (the swing example on a fixed
12 x 32 x 12 x 32 grid over the lab domain), and the closed loop it buys, by Monte Carlo.

    python benches/control_step.py [--cells 12,32,12,32] [--paths 100000]

One control solve makes 2 * settings + 1 backward passes (every constant setting, the
minimizing pass over all settings, the recorded policy's evaluation); each pass step
interpolates the value at 2p foot points per cell.
"""

import argparse
import copy
import tempfile
import time
import tomllib

import fpgait

BASE = "examples/swing.toml"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="12,32,12,32")
    ap.add_argument("--paths", type=int, default=100_000)
    a = ap.parse_args()
    cells = [int(c) for c in a.cells.split(",")]
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        c = fpgait.control(BASE, cells=cells, out=d)
        wall = time.perf_counter() - t
        r = c.report
        intervals = round(r["horizon_s"] / r["control_interval_s"])
        nu = len(r["values"])
        setting_steps = intervals * (nu + nu + 1)  # constants, minimization, evaluation
        closed = fpgait.monte_carlo(BASE, paths=a.paths, substeps=10, scheme="em", policy=d)
    # A forward step of the same problem on the same fixed grid.
    with open(BASE, "rb") as f:
        base = tomllib.load(f)
    fixed = copy.deepcopy(base)
    fixed["grid"]["frame"] = "fixed"
    fixed["grid"]["n"] = cells
    for k in ("frame_output_n",):
        fixed["grid"].pop(k, None)
    fixed.get("analysis", {}).pop("first_passage", None)
    fixed["analysis"]["limit_state"]["definition"] = "at_peak_median"
    sol = fpgait.solve(fixed)
    fwd = sol.summary["timing"]["wall_s"] / sol.summary["timing"]["steps"]
    u = r["constant"]["valve"]
    const_cfg = copy.deepcopy(base)
    const_cfg["model"]["knee"]["valve"] = u
    const = fpgait.monte_carlo(const_cfg, paths=a.paths, substeps=10, scheme="em")
    print(f"grid {cells} ({r['cells']} cells), {nu} settings, {intervals} intervals of {r['control_interval_s']} s")
    print(f"control solve: {wall:.1f} s; per interval and setting {wall / setting_steps * 1e3:.2f} ms")
    print(f"forward step (high_order, fixed grid): {fwd * 1e3:.2f} ms")
    print(f"ratio (DP setting-step / forward step): {wall / setting_steps / fwd:.2f}")
    mk, mc = closed.summary["max_knee"], const.summary["max_knee"]
    print(
        f"closed loop MC P = {mk['probability_outside']:.4f} +- {mk['standard_error']:.4f}; "
        f"best constant u = {u:g} MC P = {mc['probability_outside']:.4f} +- {mc['standard_error']:.4f}; "
        f"grid predictions {r['optimal']['probability']:.4f} / {r['constant']['probability']:.4f}"
    )


if __name__ == "__main__":
    main()
