"""The fpgait exception hierarchy (raised by the Rust core with the CLI's messages).

- `FpError`: base class of everything fpgait raises.
- `ConfigError`: a config key or value, a table file or a table array is invalid; the
  message names the key, the value, its line and what would be valid.
- `GridError`: the grid does not fit in memory (refused before allocating).
- `NumericalError`: the solution stopped being finite.

Ctrl-C during a solve raises the built-in `KeyboardInterrupt`.
"""

from ._core import ConfigError, FpError, GridError, NumericalError

__all__ = ["ConfigError", "FpError", "GridError", "NumericalError"]
