"""Monte Carlo schemes on the swing example: cost per path step of weak2 against
Euler–Maruyama at fixed steps, the over-swing probability each gives, and the wall time
to a verdict whose step bias is below a third of its standard error (the step control).

    python benches/mc_schemes.py [--paths 20000] [--threads 2]

The reference is weak2 at dt/20. Both schemes run in the same process on the same
threads.
"""

import argparse
import time

import fpgait

BASE = "examples/swing.toml"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=20_000)
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args()

    def run(**kw):
        t = time.perf_counter()
        mc = fpgait.monte_carlo(BASE, paths=a.paths, seed=0, threads=a.threads, **kw)
        return mc, time.perf_counter() - t

    ref, _ = run(scheme="weak2", substeps=20)
    p_ref = ref.max_knee["probability_outside"]
    print(f"reference weak2 dt/20: P = {p_ref:.4f} +- {ref.max_knee['standard_error']:.4f}")
    print("| scheme | step | P(max knee outside 45-65) | - reference | wall (s) | ns per path step |")
    print("|---|---|---|---|---|---|")
    for scheme in ("em", "weak2"):
        for k in (1, 2, 4, 10):
            mc, wall = run(scheme=scheme, substeps=k)
            s = mc.summary
            per = 1e9 / s["timing"]["path_steps_per_s"]
            p = s["max_knee"]["probability_outside"]
            print(f"| {scheme} | dt/{k} | {p:.4f} | {p - p_ref:+.4f} | {wall:.2f} | {per:.0f} |")
    print()
    print("| scheme | accepted step | P | bias bound | SE | verdict | wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for scheme in ("em", "weak2"):
        mc, wall = run(scheme=scheme)
        sc, mk = mc.summary["step_control"], mc.max_knee
        word = "reached" if mk["reached"] else "not reached"
        conv = "" if sc["converged"] else " (not converged)"
        print(
            f"| {scheme} | dt/{sc['substeps']}{conv} | {mk['probability_outside']:.4f} | {mk['bias']:.4f} "
            f"| {mk['standard_error']:.4f} | {word} | {wall:.1f} |"
        )


if __name__ == "__main__":
    main()
