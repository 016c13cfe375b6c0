"""`fpgait report DIR [--mc DIR] [--out DIR]`."""

from __future__ import annotations

from collections.abc import Sequence

from .solve import report


def main(argv: Sequence[str] | None = None) -> int:
    """`fpgait report DIR [--mc DIR] [--out DIR]`."""
    import argparse

    ap = argparse.ArgumentParser(prog="fpgait report", description="Figures of a solve (and of a Monte Carlo run).")
    ap.add_argument("dir", help="directory written by `fpgait solve` (and/or `fpgait spectrum`)")
    ap.add_argument("--mc", help="directory written by `fpgait mc` on the same config")
    ap.add_argument("--out", help="figure directory (default DIR/figures)")
    ap.add_argument("--format", action="append", help="png and/or pdf (default both)")
    a = ap.parse_args(argv)
    try:
        r = report(a.dir, a.mc, a.out, formats=tuple(a.format or ("png", "pdf")))
    except FileNotFoundError as e:
        print(f"fpgait report: {e}")
        return 1
    for p in r["figures"]:
        print(f"wrote {p}")
    if r["verdict"]:
        print(r["verdict"])
    return 0
