"""`fpgait telemetry synth`, `fpgait train`, `fpgait identify` (Python subcommands)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fpgait", description="identification from gait telemetry")
    sub = p.add_subparsers(dest="cmd", required=True)
    tel = sub.add_parser("telemetry", help="telemetry tools")
    tsub = tel.add_subparsers(dest="tcmd", required=True)
    syn = tsub.add_parser("synth", help="write labelled SYNTHETIC telemetry from a known two-link SDE")
    syn.add_argument("--out", required=True, type=Path)
    syn.add_argument("--strides", type=int, default=12, help="strides per speed x valve condition")
    syn.add_argument("--speeds", type=float, nargs="+", default=[0.9, 1.2, 1.5])
    syn.add_argument("--valves", type=float, nargs="+", default=[0.2, 0.5, 0.8])
    syn.add_argument("--rate", type=float, default=200.0, help="sampling rate (Hz)")
    syn.add_argument("--seed", type=int, default=0)
    chk = tsub.add_parser("check", help="read telemetry and print what was found")
    chk.add_argument("file", type=Path)
    chk.add_argument("--flip", nargs="*", default=[])
    tr = sub.add_parser("train", help="train the Neural SDE; writes DIR/solve.toml for `fpgait solve`")
    tr.add_argument("config", type=Path)
    tr.add_argument("--out", required=True, type=Path)
    tr.add_argument("--telemetry", type=Path, help="overrides data.telemetry")
    tr.add_argument("--epochs", type=int)
    tr.add_argument("--no-figures", action="store_true")
    tr.add_argument("--quiet", action="store_true")
    idf = sub.add_parser("identify", help="kernel regression of the 1-DOF hip acceleration; writes a table model")
    idf.add_argument("telemetry", type=Path)
    idf.add_argument("--prior", type=Path, required=True, help='TOML with [model] kind = "single_link" and [noise]')
    idf.add_argument("--out", required=True, type=Path)
    idf.add_argument("--n", type=int, nargs=2, default=[48, 48])
    idf.add_argument("--omega", type=float, nargs=2, default=[-3.0, 7.0])
    idf.add_argument("--flip", nargs="*", default=[])
    idf.add_argument("--no-figures", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from ..exceptions import IdentifyError, TelemetryError

    try:
        if args.cmd == "telemetry" and args.tcmd == "synth":
            from .synth import write

            path = write(
                args.out,
                strides=args.strides,
                speeds=tuple(args.speeds),
                valves=tuple(args.valves),
                rate_hz=args.rate,
                seed=args.seed,
            )
            print(f"wrote SYNTHETIC telemetry {path} (truth in {args.out / 'truth.toml'})")
            return 0
        if args.cmd == "telemetry" and args.tcmd == "check":
            from .telemetry import read_telemetry

            t = read_telemetry(args.file, flip=args.flip)
            print(
                json.dumps(
                    {
                        "samples": len(t),
                        "trials": int(t.trial.max()) + 1,
                        "strides": len(t.segments()),
                        "swing_fraction": float(t.swing.mean()),
                        "velocity_source": t.velocity_source,
                        "synthetic": bool(t.metadata.get("synthetic", False)),
                    },
                    indent=1,
                )
            )
            return 0
        if args.cmd == "train":
            from .train import train_from_config

            rec = train_from_config(
                args.config,
                args.out,
                telemetry=args.telemetry,
                figures=not args.no_figures,
                progress=not args.quiet,
                epochs=args.epochs,
            )
            msg = {k: rec[k] for k in ("strides", "best_epoch", "stopped_early", "wall_s")}
            if "recovery" in rec:
                msg["drift_relative_rmse"] = rec["recovery"]["drift_relative_rmse"]
                msg["diffusion_relative_rmse"] = rec["recovery"]["diffusion_relative_rmse"]
            print(json.dumps(msg))
            print(f"noise: {rec['noise']['verdict']}")
            print(f"calibration: {rec['calibration']['verdict']}")
            print(
                f"wrote {args.out / 'model.safetensors'} and {args.out / 'solve.toml'}: run `fpgait solve {args.out / 'solve.toml'} --out DIR`"
            )
            return 0
        if args.cmd == "identify":
            from .kernel import identify_hip
            from .telemetry import read_telemetry

            t = read_telemetry(args.telemetry, flip=args.flip)
            rec = identify_hip(
                t,
                args.prior.read_text(),
                args.out,
                n=tuple(args.n),
                omega=tuple(args.omega),
                figures=not args.no_figures,
            )
            print(json.dumps(rec["comparison"]))
            print(
                f"wrote {args.out / 'solve.toml'} (table model): run `fpgait solve {args.out / 'solve.toml'} --out DIR`"
            )
            return 0
    except (TelemetryError, IdentifyError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 1
