"""Progress reporting for long solves.

`progress=` accepts `None`, a callable `f(fraction)`, or a `ProgressMeter` (an object
with `init()`, `step(fraction)` and `close()`). `TqdmProgress` draws a tqdm bar (works in
notebooks too) and imports tqdm only when used.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Protocol, runtime_checkable

from ._extras import require


@runtime_checkable
class ProgressMeter(Protocol):
    def init(self) -> None: ...
    def step(self, fraction: float) -> None: ...
    def close(self) -> None: ...


class TqdmProgress:
    """A tqdm progress bar over the solve's steps (``pip install 'fpgait[progress]'``)."""

    def __init__(self, desc: str = "fpgait solve", total: int = 1000) -> None:
        self.desc = desc
        self.total = total
        self._bar = None

    def init(self) -> None:
        tqdm = require("tqdm.auto", "TqdmProgress").tqdm
        # The bar counts fractions of the solve, not items: show the percentage and the
        # times only (no "units/s" rate).
        self._bar = tqdm(
            total=self.total,
            desc=self.desc,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]",
        )

    def step(self, fraction: float) -> None:
        target = int(round(fraction * self.total))
        if self._bar is not None and target > self._bar.n:
            self._bar.update(target - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def as_meter(progress):
    """Normalize `progress=` to a ProgressMeter or None."""
    if progress is None:
        return None
    if progress == "tqdm":
        return TqdmProgress()
    if isinstance(progress, ProgressMeter):
        return progress
    if callable(progress):
        return _CallableMeter(progress)
    raise TypeError(f"progress must be None, 'tqdm', a callable or a ProgressMeter, not {type(progress).__name__}")


class _CallableMeter:
    def __init__(self, f) -> None:
        self.f = f

    def init(self) -> None:
        pass

    def step(self, fraction: float) -> None:
        self.f(fraction)

    def close(self) -> None:
        pass


@contextmanager
def metered(progress):
    """`progress=` as a callable `f(fraction)` for the solver (None without one), the
    meter opened before and closed after the block, also when it raises."""
    meter = as_meter(progress)
    if meter is None:
        yield None
        return
    meter.init()
    try:
        yield meter.step
    finally:
        meter.close()
