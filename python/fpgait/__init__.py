"""fpgait: the stochastic swing leg's phase-space density, from Python.

>>> import fpgait
>>> sol = fpgait.solve("examples/swing.toml")           # doctest: +SKIP
>>> ds = sol.to_xarray()                                 # doctest: +SKIP
>>> ds.p_theta_k.sel(time=0.125, method="nearest")      # doctest: +SKIP
>>> sol.summary["limit_state"]                           # doctest: +SKIP

`solve` accepts a config path, TOML text, a dict with the schema of the TOML config, a
`fpgait.config.Config`, or a `Problem`, and returns a `Solution`: `.to_xarray()` has
exactly the dims, variables, coordinates and attrs of the `solution.zarr` that
`fpgait solve` writes, and `.summary` holds what `summary.json` holds. The numerical work is done by the Rust core (`fpgait._core`),
the same code the `fpgait` command runs.
"""

from . import config as config
from . import identify as identify
from ._api import Control as Control
from ._api import MonteCarlo as MonteCarlo
from ._api import Problem as Problem
from ._api import Risk as Risk
from ._api import Spectrum as Spectrum
from ._api import check as check
from ._api import control as control
from ._api import kernel_regression as kernel_regression
from ._api import monte_carlo as monte_carlo
from ._api import open_monte_carlo as open_monte_carlo
from ._api import open_solution as open_solution
from ._api import peclet_along as peclet_along
from ._api import peclet_plane as peclet_plane
from ._api import risk as risk
from ._api import solve as solve
from ._api import spectrum as spectrum
from ._core import version as _core_version
from .exceptions import ConfigError as ConfigError
from .exceptions import FpError as FpError
from .exceptions import GridError as GridError
from .exceptions import IdentifyError as IdentifyError
from .exceptions import MissingExtraError as MissingExtraError
from .exceptions import NumericalError as NumericalError
from .exceptions import TelemetryError as TelemetryError
from .identify import whiteness as whiteness
from .progress import ProgressMeter as ProgressMeter
from .progress import TqdmProgress as TqdmProgress
from .report import report as report
from .sweep import sweep as sweep

__version__ = _core_version()

__all__ = [
    "ConfigError",
    "MonteCarlo",
    "FpError",
    "GridError",
    "IdentifyError",
    "MissingExtraError",
    "TelemetryError",
    "identify",
    "NumericalError",
    "Problem",
    "ProgressMeter",
    "TqdmProgress",
    "check",
    "config",
    "kernel_regression",
    "monte_carlo",
    "open_monte_carlo",
    "open_solution",
    "peclet_along",
    "peclet_plane",
    "report",
    "Spectrum",
    "risk",
    "control",
    "Control",
    "Risk",
    "spectrum",
    "sweep",
    "whiteness",
    "solve",
]
