"""Identification of the swing-leg SDE from gait telemetry.

- `telemetry`: the CSV/Parquet/OpenSim readers, swing detection, velocities;
- `synth`: synthetic telemetry with a known truth (every file marked synthetic);
- `neural_sde`: the PyTorch Neural SDE (drift prior + correction, learned diffusion);
- `whiteness`: residual tests (Ljung–Box, cumulative periodogram, tau_c fit);
- `train`: ``fpgait train`` (training driver, residuals, written ``solve.toml``);
- `kernel`: ``fpgait identify`` (1-DOF kernel regression with a pendulum prior);
- `recovery`: errors of an identified model against a synthetic truth;
- `configs`: the fp-core problems and the configs identification writes.

Submodules load their optional dependencies (``pip install 'fpgait[identify]'``) on use;
importing this package needs only NumPy.
"""

from ..exceptions import IdentifyError as IdentifyError
from . import whiteness as whiteness
from .configs import SOLVE_DEFAULTS as SOLVE_DEFAULTS
from .configs import core_problem as core_problem
from .configs import lookup_problem as lookup_problem
from .configs import solve_config as solve_config
from .kernel import identify_hip as identify_hip
from .recovery import recovery as recovery
from .train import load_train_config as load_train_config
from .train import model_residuals as model_residuals
from .train import residual_whiteness as residual_whiteness
from .train import toe_off_states as toe_off_states
from .train import train_from_config as train_from_config

__all__ = [
    "IdentifyError",
    "SOLVE_DEFAULTS",
    "core_problem",
    "identify_hip",
    "load_train_config",
    "lookup_problem",
    "model_residuals",
    "recovery",
    "residual_whiteness",
    "solve_config",
    "toe_off_states",
    "train_from_config",
    "whiteness",
]
