"""Sweep scaling: a 16-point valve sweep of the swing example (20^4 moving frame, the
over-the-swing limit state) with 1 and 2 LocalCluster workers — wall time and parallel
efficiency — and a 16-point sweep over toe-off states done forward (one solve per state)
against one backward Kolmogorov solve that gives every state at once.

    python benches/sweep_scaling.py [--out DIR]
"""

import argparse
import json
import pathlib
import shutil
import tempfile
import time

import fpgait
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = ROOT / "examples" / "swing.toml"
SET = {
    "grid.n": [20, 20, 20, 20],
    "grid.frame_output_n": [40, 80, 36, 40],
    "analysis.first_passage.levels_deg": [45.0, 65.0],
}


def timed_sweep(axes, workers, out):
    if out.exists():
        shutil.rmtree(out)
    t = time.perf_counter()
    ds = fpgait.sweep(BASE, axes, out=out, workers=workers, overrides=SET, progress=False)
    return time.perf_counter() - t, ds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    out = pathlib.Path(a.out or tempfile.mkdtemp(prefix="fpgait-bench-sweep-"))
    valves = list(np.round(np.linspace(0.0, 1.0, 16), 4))
    rows = {}
    for w in (1, 2):
        wall, ds = timed_sweep({"model.knee.valve": valves}, w, out / f"valve_w{w}")
        rows[w] = (wall, ds["risk"].values)
        print(f"valve sweep, 16 points, {w} worker(s): {wall:.1f} s")
    same = np.array_equal(rows[1][1], rows[2][1])
    eff = rows[1][0] / (2 * rows[2][0])
    print(f"speed-up {rows[1][0] / rows[2][0]:.2f}, efficiency {eff:.0%}; identical results: {same}")
    # Toe-off states: 4 knee angles x 4 knee rates around the initial mean.
    states = [[-0.17, th, 3.5, w] for th in (0.62, 0.67, 0.72, 0.77) for w in (5.4, 5.8, 6.2, 6.6)]
    wall_fwd, _ = timed_sweep({"toe_off": {"key": "initial.mean", "values": states}}, 2, out / "toe_off")
    t = time.perf_counter()
    r = fpgait.risk(BASE, threads=2)
    wall_bwd = time.perf_counter() - t
    print(
        f"16 toe-off states: forward sweep {wall_fwd:.1f} s (2 workers); one backward solve "
        f"{wall_bwd:.1f} s for all {r.report['cells']} cells"
    )
    (out / "bench.json").write_text(
        json.dumps(
            {
                "valve_sweep_s": {str(k): v[0] for k, v in rows.items()},
                "efficiency_2_workers": eff,
                "identical": bool(same),
                "toe_off_forward_s": wall_fwd,
                "toe_off_backward_s": wall_bwd,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
