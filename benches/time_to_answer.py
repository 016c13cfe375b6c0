"""Time to an answer on the swing example: the wall time each method needs to get the
paper's limit state, `P(knee outside 45-65 deg at t*)`, within `--tol` (0.005) of its
converged value.

The converged value is a Monte Carlo of the same SDE (`fpgait mc --scheme em --substeps
10`, i.e. dt = 0.5 ms, `--ref-paths` paths; its time-step bias is below 0.0003, see the
moving-frame study) unless `--reference P` gives it. Then, with the `fpgait` binary:

* the FP, both schemes (`high_order`, `paper`), on the moving frame at 16^4 ... 32^4 and
  on fixed grids up to the shipped `swing_fixed.toml` size;
* the Monte Carlo at the shipped defaults (weak2 with its step control) for growing path
  counts; a run counts as within the tolerance when its 95 % interval is,
  `|P - P_ref| + 1.96 SE <= tol`.

The config is `examples/swing.toml` with the over-swing definition and the first-passage
ladder taken out (each adds barrier solves that do not change this number).

    python benches/time_to_answer.py [--reference 0.0312] [--out target/time-to-answer]

Prints a Markdown table (the README's comes from it) and writes it to `REPORT.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import subprocess
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = os.environ.get("FPGAIT_BIN", str(ROOT / "target" / "release" / "fpgait"))


def config_text(n: list[int], frame: str, scheme: str) -> str:
    """`examples/swing.toml` with the grid, frame and scheme replaced, the limit state at
    t* only."""
    out, skip = [], False
    for line in (ROOT / "examples" / "swing.toml").read_text().splitlines():
        if line.startswith("["):
            skip = line.strip() == "[analysis.first_passage]"
        if skip or re.match(r"^(n|frame|frame_output_n|scheme|definition)\s*=", line):
            continue
        out.append(line)
        if line.strip() == "[grid]":
            out.append(f"n = {n}")
            out.append(f'frame = "{frame}"')
            if frame == "moving":
                out.append("frame_output_n = [64, 128, 56, 64]")
        if line.strip() == "[time]":
            out.append(f'scheme = "{scheme}"')
    return "\n".join(out) + "\n"


def run(args: list[str]) -> tuple[dict | None, float, str]:
    """Run the binary; `(summary.json, wall seconds, error)`."""
    out = pathlib.Path(args[args.index("--out") + 1])
    t0 = time.perf_counter()
    r = subprocess.run([BIN, *args, "--quiet"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        return None, wall, r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}"
    return json.loads((out / "summary.json").read_text()), wall, ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=float, default=None)
    ap.add_argument("--ref-paths", type=int, default=1_000_000)
    ap.add_argument("--tol", type=float, default=0.005)
    ap.add_argument("--out", default=str(ROOT / "target" / "time-to-answer"))
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    if a.reference is None:
        cfg = out / "reference.toml"
        cfg.write_text(config_text([64, 128, 56, 64], "fixed", "high_order"))
        s, wall, err = run(
            [
                "mc",
                str(cfg),
                "--paths",
                str(a.ref_paths),
                "--scheme",
                "em",
                "--substeps",
                "10",
                "--out",
                str(out / "ref"),
            ]
        )
        if s is None:
            raise SystemExit(f"reference Monte Carlo failed: {err}")
        p_ref = s["limit_state"]["probability_outside"]
        se_ref = (p_ref * (1 - p_ref) / a.ref_paths) ** 0.5
        ref_note = f"MC, {a.ref_paths} paths at dt = 0.5 ms: {p_ref:.4f} +- {se_ref:.4f} (1 SE), {wall:.0f} s"
    else:
        p_ref, ref_note = a.reference, f"given: {a.reference}"

    rows, first = [], {}
    runs = []
    for scheme in ("high_order", "paper"):
        for n in (16, 20, 24, 32):
            runs.append((f"FP {scheme}, moving frame", scheme, "moving", [n] * 4))
        for n in ([32, 32, 16, 14], [48, 48, 24, 21], [64, 64, 32, 28]):
            runs.append((f"FP {scheme}, fixed grid", scheme, "fixed", n))
    for label, scheme, frame, n in runs:
        name = f"{scheme}_{frame}_{'x'.join(map(str, n))}"
        cfg = out / f"{name}.toml"
        cfg.write_text(config_text(n, frame, scheme))
        s, wall, err = run(["solve", str(cfg), "--out", str(out / name)])
        cells = " x ".join(map(str, n))
        if s is None:
            rows.append(f"| {label} | {cells} | refused: {err} | | | |")
            continue
        p = s["limit_state"]["probability_outside"]
        ok = abs(p - p_ref) <= a.tol
        rows.append(f"| {label} | {cells} | {p:.4f} | {p - p_ref:+.4f} | {wall:.1f} | {'yes' if ok else 'no'} |")
        if ok and label not in first:
            first[label] = (cells, wall)
    cfg = out / "mc.toml"
    cfg.write_text(config_text([64, 128, 56, 64], "fixed", "high_order"))
    for paths in (2_000, 5_000, 20_000, 100_000):
        name = f"mc_{paths}"
        s, wall, err = run(["mc", str(cfg), "--paths", str(paths), "--seed", "7", "--out", str(out / name)])
        label = "MC weak2, step control"
        if s is None:
            rows.append(f"| {label} | {paths} paths | failed: {err} | | | |")
            continue
        p = s["limit_state"]["probability_outside"]
        se = (p * (1 - p) / paths) ** 0.5
        ok = abs(p - p_ref) + 1.96 * se <= a.tol
        rows.append(
            f"| {label} | {paths} paths | {p:.4f} +- {se:.4f} | {p - p_ref:+.4f} | {wall:.1f} | {'yes' if ok else 'no'} |"
        )
        if ok and label not in first:
            first[label] = (f"{paths} paths", wall)
    lines = [
        f"Reference P(knee outside 45-65 deg at t*): {ref_note}; tolerance {a.tol}.",
        "",
        "| method | resolution | P | P - reference | wall (s) | within |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        "| method | cheapest run within the tolerance | wall (s) |",
        "|---|---|---|",
    ]
    labels = dict.fromkeys(r[0] for r in runs)
    for label in [*labels, "MC weak2, step control"]:
        if label in first:
            lines.append(f"| {label} | {first[label][0]} | {first[label][1]:.1f} |")
        else:
            lines.append(f"| {label} | none of the runs above | |")
    text = "\n".join(lines) + "\n"
    (out / "REPORT.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
