"""The fpgait exception hierarchy: everything fpgait raises derives from `FpError`.

- `ConfigError`: a config key or value, a table file or a table array is invalid; the
  message names the key, the value, its line and what would be valid.
- `GridError`: the grid does not fit in memory (refused before allocating).
- `NumericalError`: the solution stopped being finite.
- `TelemetryError`: bad telemetry (names the file, the column, the row and what would be
  valid); also a `ValueError`.
- `IdentifyError`: a training or identification config is invalid; also a `ValueError`.
- `MissingExtraError`: an optional dependency is not installed; the message names the
  extra to install (``pip install 'fpgait[report]'``); also an `ImportError`.

The first four are raised by the Rust core with the CLI's messages. Ctrl-C during a solve
raises the built-in `KeyboardInterrupt`.
"""

from ._core import ConfigError, FpError, GridError, NumericalError


class TelemetryError(FpError, ValueError):
    """Bad telemetry: names the file, the column, the row and what would be valid."""


class IdentifyError(FpError, ValueError):
    """An invalid training or identification config (names the file and the key)."""


class MissingExtraError(FpError, ImportError):
    """An optional dependency is missing; the message names the extra that installs it."""


__all__ = [
    "ConfigError",
    "FpError",
    "GridError",
    "IdentifyError",
    "MissingExtraError",
    "NumericalError",
    "TelemetryError",
]
