"""Optional dependencies: import one or raise a one-line `MissingExtraError` naming the
extra that installs it (the extras are declared in ``pyproject.toml``)."""

from __future__ import annotations

import importlib
from types import ModuleType

from .exceptions import MissingExtraError

#: Which extra provides each optional top-level module.
EXTRA_OF = {
    "matplotlib": "report",
    "scipy": "identify",
    "torch": "identify",
    "safetensors": "identify",
    "pandas": "identify",
    "pyarrow": "identify",
    "kramersmoyal": "identify",
    "tqdm": "progress",
}


def require(module: str, what: str) -> ModuleType:
    """Import `module` (dotted names allowed) or raise `MissingExtraError` saying that
    `what` needs it and which extra to install."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = (e.name or module).split(".")[0]
        extra = EXTRA_OF.get(top, EXTRA_OF.get(module.split(".")[0], "all"))
        raise MissingExtraError(f"{what} needs {top}, which is not installed: pip install 'fpgait[{extra}]'") from None


def require_extra(extra: str, what: str) -> None:
    """Check that every module of `extra` imports (raising `MissingExtraError` otherwise)."""
    for mod, ex in EXTRA_OF.items():
        if ex == extra:
            require(mod, what)
