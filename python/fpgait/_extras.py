"""Optional dependencies: import one or raise a one-line `MissingExtraError` naming the
extra that installs it. Which extra provides which package is read from the installed
package's metadata (the `[project.optional-dependencies]` of ``pyproject.toml``), so the
extras are declared in one place. (Each optional dependency is imported under its
distribution name.)"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import re
from types import ModuleType

from .exceptions import MissingExtraError


@functools.cache
def extra_of() -> dict[str, str]:
    """`{distribution name: extra}` for every optional dependency of fpgait (empty when
    the package metadata is not installed)."""
    try:
        reqs = importlib.metadata.requires("fpgait") or []
    except importlib.metadata.PackageNotFoundError:
        return {}
    out = {}
    for r in reqs:
        name = re.match(r"[A-Za-z0-9_.-]+", r).group(0)
        extra = re.search(r"extra\s*==\s*['\"]([\w-]+)['\"]", r)
        if extra and name != "fpgait":
            out[name] = extra.group(1)
    return out


def require(module: str, what: str) -> ModuleType:
    """Import `module` (dotted names allowed) or raise `MissingExtraError` saying that
    `what` needs it and which extra to install."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = (e.name or module).split(".")[0]
        extra = extra_of().get(top, "all")
        raise MissingExtraError(f"{what} needs {top}, which is not installed: pip install 'fpgait[{extra}]'") from None


def require_extra(extra: str, what: str) -> None:
    """Check that every package of `extra` imports (raising `MissingExtraError` otherwise)."""
    for name, ex in extra_of().items():
        if ex == extra:
            require(name, what)
