"""Accuracy and cost of the moving frame on the swing leg, against a converged Monte Carlo.

For `examples/swing.toml` (knee window) and `examples/swing_noisy.toml` (twice the torque
noise, full circle) this runs, with the `fpgait` binary:

* the Monte Carlo of the same SDE (`fpgait mc --scheme em`, `--paths` paths, `--substeps 10`, i.e.
  dt = 0.5 ms) and, with another seed, at `--substeps 20` to bound its time-step bias;
* the FP on the moving frame at several cell counts, and on the fixed grid;

and reports, per run, the largest difference of the knee p05 / p50 / p95 over the save
times, the difference of `P(knee outside band at t*)`, the largest L1 distance of the knee
marginal to the MC histogram over the save times (both on the same lab axes, summed into
bins of about 0.7 degree), the minimum density and the wall time.

    python benches/moving_frame_study.py [--paths 1000000] [--out target/moving-frame-study]

Writes `REPORT.md` in the output directory (the README's tables come from it).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import subprocess
import tomllib

import numpy as np
import xarray as xr

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = os.environ.get("FPGAIT_BIN", str(ROOT / "target" / "release" / "fpgait"))


def run(args: list[str]) -> None:
    subprocess.run([BIN, *args, "--quiet"], check=True)


def with_grid(text: str, n: list[int], frame: str, output_n: list[int]) -> str:
    """The config with `grid.n`, the frame kind and (moving) the output axes replaced."""
    lines = []
    for line in text.splitlines():
        if re.match(r"^(n|frame|frame_output_n)\s*=", line):
            continue
        lines.append(line)
        if line.strip() == "[grid]":
            lines.append(f"n = {n}")
            if frame == "moving":
                lines.append('frame = "moving"')
                lines.append(f"frame_output_n = {output_n}")
    return "\n".join(lines) + "\n"


def knee(out: pathlib.Path, store: str, rebin: int) -> tuple[np.ndarray, float]:
    ds = xr.open_zarr(out / store)
    pk = ds["p_theta_k"].values
    d = float(ds.theta_k[1] - ds.theta_k[0])
    n = pk.shape[1] // rebin * rebin
    mass = pk[:, :n].reshape(pk.shape[0], -1, rebin).sum(axis=2) * d
    return mass, d * rebin


def compare(mc_dir: pathlib.Path, fp_dir: pathlib.Path, rebin: int, store: str = "solution.zarr") -> dict:
    mc = json.loads((mc_dir / "summary.json").read_text())
    fp = json.loads((fp_dir / "summary.json").read_text())
    dq = max(
        abs(a - b)
        for k in ("p05", "p50", "p95")
        for a, b in zip(fp["quantiles"]["theta_k_deg"][k], mc["quantiles"]["theta_k_deg"][k])
    )
    dp = fp["limit_state"]["probability_outside"] - mc["limit_state"]["probability_outside"]
    m_fp, _ = knee(fp_dir, store, rebin)
    m_mc, _ = knee(mc_dir, "mc.zarr", rebin)
    l1 = float(np.abs(m_fp - m_mc).sum(axis=1).max())
    return {
        "dq_deg": dq,
        "dp": dp,
        "p": fp["limit_state"]["probability_outside"],
        "l1": l1,
        "min_density": fp.get("min_density", 0.0),
        "wall_s": fp["timing"]["wall_s"],
        "cells": fp["timing"]["cells"],
    }


def study(
    name: str, cfg_path: pathlib.Path, out: pathlib.Path, paths: int, ns: list[int], fixed_n: list[int], rebin: int
) -> list[str]:
    text = cfg_path.read_text()
    cfg = tomllib.loads(text)
    out_n = cfg["grid"].get("frame_output_n") or [64, 720, 32, 28]
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    # The MC histograms live on the FP's lab axes: run it on the fixed config with the
    # output cells, so both write the same axes.
    mc_cfg = d / "mc.toml"
    mc_cfg.write_text(with_grid(text, out_n, "fixed", out_n))
    for sub, seed in ((10, 0), (20, 1)):
        target = d / f"mc{sub}"
        if not (target / "summary.json").exists():
            run(
                [
                    "mc",
                    str(mc_cfg),
                    "--paths",
                    str(paths),
                    "--scheme",
                    "em",
                    "--substeps",
                    str(sub),
                    "--seed",
                    str(seed),
                    "--out",
                    str(target),
                ]
            )
    mc10, mc20 = d / "mc10", d / "mc20"
    rows = []
    bias = compare_mc(mc10, mc20, rebin)
    rows.append(
        f"| MC dt/20 vs dt/10 (time-step bias + noise) | {paths} paths | {bias['dq_deg']:.3f} | {bias['dp']:+.4f} | {bias['l1']:.4f} | | {bias['wall_s']:.1f} |"
    )
    runs = [("moving", [n] * 4) for n in ns] + [("fixed", fixed_n)]
    for kind, n in runs:
        target = d / f"fp_{kind}_{'x'.join(map(str, n))}"
        c = d / f"{target.name}.toml"
        c.write_text(with_grid(text, n, kind, out_n))
        if not (target / "summary.json").exists():
            run(["solve", str(c), "--out", str(target)])
        if kind == "fixed":
            # The fixed grid writes its own (coarser) axes: compare on the MC run with
            # those axes.
            mc_fixed = d / f"mc10_{'x'.join(map(str, n))}"
            mc_fixed_cfg = d / f"{mc_fixed.name}.toml"
            mc_fixed_cfg.write_text(with_grid(text, n, "fixed", n))
            if not (mc_fixed / "summary.json").exists():
                run(
                    [
                        "mc",
                        str(mc_fixed_cfg),
                        "--paths",
                        str(paths),
                        "--substeps",
                        "10",
                        "--scheme",
                        "em",
                        "--out",
                        str(mc_fixed),
                    ]
                )
            r = compare(mc_fixed, target, 1)
        else:
            r = compare(mc10, target, rebin)
        rows.append(
            f"| FP {kind} | {' x '.join(map(str, n))} | {r['dq_deg']:.3f} | {r['dp']:+.4f} | {r['l1']:.4f} | {r['min_density']:.1e} | {r['wall_s']:.1f} |"
        )
    mc = json.loads((mc10 / "summary.json").read_text())
    p = mc["limit_state"]["probability_outside"]
    se = (p * (1 - p) / paths) ** 0.5
    head = [
        f"### {name}: MC P(knee outside band at t*) = {p:.4f} +- {se:.4f} (1 SE), {paths} paths, dt = 0.5 ms",
        "",
        "| run | cells | max abs knee quantile diff (deg) | P diff | max L1 knee marginal | min p | wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    return head + rows + [""]


def compare_mc(a: pathlib.Path, b: pathlib.Path, rebin: int) -> dict:
    sa = json.loads((a / "summary.json").read_text())
    sb = json.loads((b / "summary.json").read_text())
    dq = max(
        abs(x - y)
        for k in ("p05", "p50", "p95")
        for x, y in zip(sa["quantiles"]["theta_k_deg"][k], sb["quantiles"]["theta_k_deg"][k])
    )
    ma, _ = knee(a, "mc.zarr", rebin)
    mb, _ = knee(b, "mc.zarr", rebin)
    return {
        "dq_deg": dq,
        "dp": sb["limit_state"]["probability_outside"] - sa["limit_state"]["probability_outside"],
        "l1": float(np.abs(ma - mb).sum(axis=1).max()),
        "wall_s": sb["timing"]["wall_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=1_000_000)
    ap.add_argument("--out", default=str(ROOT / "target" / "moving-frame-study"))
    ap.add_argument("--ns", default="16,20,24,32")
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    ns = [int(x) for x in a.ns.split(",")]
    lines = ["# Moving frame vs fixed grid vs Monte Carlo (knee)", ""]
    lines += study("swing", ROOT / "examples" / "swing.toml", out, a.paths, ns, [64, 64, 32, 28], 5)
    lines += study("swing_noisy", ROOT / "examples" / "swing_noisy.toml", out, a.paths, ns, [64, 64, 32, 32], 1)
    (out / "REPORT.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
