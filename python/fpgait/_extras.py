"""Optional dependencies: import one or raise a one-line `MissingExtraError` naming the
extra that installs it. Which extra provides which package is read from the installed
package's metadata (the `[project.optional-dependencies]` of ``pyproject.toml``), so the
extras are declared in one place. (Each optional dependency is imported under its
distribution name.)"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import importlib.util
import math
import os
import re
from pathlib import Path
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


def _missing(top: str, what: str) -> MissingExtraError:
    extra = extra_of().get(top, "all")
    return MissingExtraError(f"{what} needs {top}, which is not installed: pip install 'fpgait[{extra}]'")


def require(module: str, what: str) -> ModuleType:
    """Import `module` (dotted names allowed) or raise `MissingExtraError` saying that
    `what` needs it and which extra to install."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        raise _missing((e.name or module).split(".")[0], what) from None


def require_extra(extra: str, what: str) -> None:
    """Check that every package of `extra` is installed, raising `MissingExtraError`
    otherwise. The packages are found, not imported: a command imports what it uses
    when it uses it, so that bad input is reported before the seconds that importing
    torch, scipy and pandas take (5 s of a `fpgait identify` that stops at an empty
    file, measured)."""
    for name, ex in extra_of().items():
        if ex == extra and importlib.util.find_spec(name) is None:
            raise _missing(name, what)


def cpu_budget(cgroup_root: str = "/sys/fs/cgroup") -> int:
    """CPUs this process may use: its affinity mask, capped by a cgroup CPU quota
    (``cpu.max`` of cgroup v2, ``cpu.cfs_quota_us / cpu.cfs_period_us`` of v1, under
    ``cgroup_root``) — what a container or batch scheduler grants, which
    ``os.cpu_count()`` does not show."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    root = Path(cgroup_root)
    for quota_file, period_file in (
        (root / "cpu.max", None),
        (root / "cpu" / "cpu.cfs_quota_us", root / "cpu" / "cpu.cfs_period_us"),
    ):
        try:
            text = quota_file.read_text().split()
            quota, period = (text[0], text[1]) if period_file is None else (text[0], period_file.read_text())
            if quota not in ("max", "-1") and float(period) > 0:
                n = min(n, max(1, math.ceil(float(quota) / float(period))))
            break
        except (OSError, ValueError, IndexError):
            continue
    return max(1, n)
