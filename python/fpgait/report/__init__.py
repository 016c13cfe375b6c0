"""Figures of a solve (and of a Monte Carlo run of the same config): `fpgait report`.

The figures follow the paper's: the angular density at several times (Fig. 4/6), the
evolution of the knee marginal (Fig. 5/7), median and confidence band against the
noiseless motion, the distribution of the maximum knee angle with the safe band (Fig. 8),
the local Péclet number over the velocity plane and along the noiseless path, and the
FP-versus-Monte-Carlo knee marginal. Angles are shown in degrees; colormaps are the
colour-blind-safe `cividis`/`viridis` and the Okabe–Ito palette.
"""

from .cli import main as main
from .solve import report as report
from .solve import verdict_line as verdict_line
from .spectrum import spectrum_figures as spectrum_figures

__all__ = ["main", "report", "spectrum_figures", "verdict_line"]
