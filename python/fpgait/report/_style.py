"""Figure conventions shared by the report modules: the Okabe–Ito palette, the
non-interactive matplotlib backend (loaded on use, from the `report` extra) and saving
in several formats."""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

from .._extras import require

# Okabe & Ito (2008) colour-blind-safe palette.
_BLUE, _ORANGE, _GREEN, _VERMILION, _SKY, _PURPLE, _GREY = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#56B4E9",
    "#CC79A7",
    "#555555",
)
_ZONE_COLOURS = (_SKY, _ORANGE, _BLUE)  # diffusion, balanced, drift


def _mpl():
    matplotlib = require("matplotlib", "fpgait report")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: pathlib.Path, name: str, formats: Sequence[str]) -> list[pathlib.Path]:
    paths = []
    for ext in formats:
        p = out / f"{name}.{ext}"
        fig.savefig(p, dpi=150, bbox_inches="tight")
        paths.append(p)
    _mpl().close(fig)
    return paths
