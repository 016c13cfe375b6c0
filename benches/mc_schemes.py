"""Monte Carlo schemes on the swing example: cost per path step of weak2 against
Euler–Maruyama at fixed steps, the over-swing probability each gives, and the wall time
to a verdict whose step bias is below a third of its standard error (the step control),
and the cost of a step with a Neural SDE (`model.kind = "mlp"`, the trainer's default
networks) against the two-link model it corrects.

    python benches/mc_schemes.py [--paths 20000] [--threads 2] [--rounds 3]

The reference is weak2 at dt/20. Both schemes run in the same process on the same
threads.
"""

import argparse
import statistics
import tempfile
import time
import tomllib
from pathlib import Path

import fpgait

BASE = "examples/swing.toml"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=20_000)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the model-cost table")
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
    mlp_cost(a)


def mlp_cost(a) -> None:
    """Path steps per second of weak2 at dt/10 on the swing with the two-link model and
    with an `mlp` model of the trainer's default sizes (5-48-48-2 drift, 5-24-3
    diffusion; untrained weights: the cost does not depend on their values) on the same
    prior, same paths, threads and step, evaluated exactly and tabulated."""
    try:
        import torch
        from fpgait.identify.configs import lookup_problem
        from fpgait.identify.neural_sde import NeuralSDE, TwoLinkPrior, export
    except ImportError:
        print("\nmlp row skipped: PyTorch is not installed (`pip install fpgait[identify]`)")
        return
    base = tomllib.loads(Path(BASE).read_text())
    prior = lookup_problem(base["model"]).two_link_parameters()["model"]
    torch.manual_seed(0)
    net = NeuralSDE(TwoLinkPrior(prior), [-0.1, 0.7, 2.0, 0.0, 0.5], [0.2, 0.4, 2.0, 4.0, 0.3])
    with tempfile.TemporaryDirectory() as tmp:
        weights, _ = export(net, Path(tmp) / "net.safetensors", valve=base["model"]["knee"]["valve"])
        cfg = {k: v for k, v in base.items() if k != "noise"}
        cfg["grid"] = {k: v for k, v in base["grid"].items() if not k.startswith("frame")}
        cfg["model"] = {"kind": "mlp", "file": str(weights)}
        tab = {**cfg, "model": {**cfg["model"], "tabulate": [24, 24, 24, 24]}}
        # This machine's speed drifts by tens of percent between minutes: the models run
        # in interleaved rounds, and each ratio is taken within a round (the exact network,
        # about a hundred times slower, runs once).
        cases = (
            ("two_link", {**cfg, "model": base["model"], "noise": base["noise"]}),
            ("mlp", cfg),
            ("mlp, tabulate = 24^4", tab),
        )
        rates = {name: [] for name, _ in cases}
        report = {}
        for r in range(a.rounds):
            for name, c in cases:
                if name == "mlp" and r > 0:
                    continue
                # Paths go to the threads in blocks of 2048: eight blocks keep both cores
                # busy (the same paths for every model).
                mc = fpgait.monte_carlo(c, paths=16384, seed=0, threads=a.threads, scheme="weak2", substeps=10)
                rates[name].append(mc.summary["timing"]["path_steps_per_s"])
                report[name] = mc.summary
        print(
            f"\n16 384 paths, {a.rounds} interleaved rounds (median rate; the two-link cost ratio per round)\n"
            "\n| model | path steps/s | x two_link step cost | P(max knee outside) |\n|---|---|---|---|"
        )
        for name, _ in cases:
            ratios = [t / m for t, m in zip(rates["two_link"], rates[name])]
            p_out = report[name]["max_knee"]["probability_outside"]
            per_round = ", ".join(f"{v:.2f}" for v in ratios)
            print(f"| {name} | {statistics.median(rates[name]):.3e} | {per_round} | {p_out:.4f} |")
        r = report["mlp, tabulate = 24^4"]["model_tabulation"]
        print(
            f"\n(tabulation error at {r['samples']} points: drift correction {r['max_accel_error']:.3g}"
            f" of {r['accel_scale']:.3g} rad/s^2, D {r['max_diffusion_error']:.3g} of"
            f" {r['diffusion_scale']:.3g} rad^2/s^3)"
        )


if __name__ == "__main__":
    main()
