"""Type stubs of the compiled module `fpgait._core` (checked against it by the tests)."""

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

class FpError(Exception): ...
class ConfigError(FpError): ...
class GridError(FpError): ...
class NumericalError(FpError): ...

class Problem:
    @staticmethod
    def from_toml(text: str, path: str, tables: Mapping[str, np.ndarray] | None = None) -> Problem: ...
    @staticmethod
    def from_json(text: str, base_dir: str, tables: Mapping[str, np.ndarray] | None = None) -> Problem: ...
    @property
    def config_toml(self) -> str: ...
    @property
    def shape(self) -> list[int]: ...
    @property
    def n_steps(self) -> int: ...
    @property
    def dt(self) -> float: ...
    def check(self, threads: int | None = None) -> dict[str, Any]: ...
    def solve(
        self,
        threads: int | None = None,
        progress: Callable[[float], None] | None = None,
        out: str | None = None,
        full_density: bool | None = None,
    ) -> dict[str, Any]: ...
    def monte_carlo(
        self,
        paths: int,
        seed: int = 0,
        threads: int | None = None,
        out: str | None = None,
        substeps: int | None = None,
        policy: str | None = None,
        scheme: str = "weak2",
        crossing: bool = True,
    ) -> dict[str, Any]: ...
    def spectrum(
        self,
        modes: int = ...,
        route: str | None = None,
        generator: str | None = None,
        propagator_dt: float | None = None,
        krylov_span: float | None = None,
        shift: float = ...,
        epsilon: float = ...,
        threads: int | None = None,
        out: str | None = None,
    ) -> str: ...
    def risk(
        self,
        out: str,
        cells: tuple[int, int, int, int] | None = None,
        hips: list[tuple[float, float]] = ...,
        threads: int | None = None,
    ) -> str: ...
    def control(
        self,
        out: str,
        cells: tuple[int, int, int, int] | None = None,
        threads: int | None = None,
        progress: Callable[[float], None] | None = None,
    ) -> str: ...
    def kernel_regression(
        self,
        states: np.ndarray,
        accel: np.ndarray,
        bandwidth: list[float] | None = None,
        n0: float = 5.0,
    ) -> dict[str, Any]: ...
    def peclet_plane(self, theta_h: float, theta_k: float) -> dict[str, Any]: ...
    def peclet_along(self, states: np.ndarray) -> np.ndarray: ...
    def evaluate(self, states: np.ndarray) -> dict[str, np.ndarray]: ...
    def two_link_parameters(self) -> dict[str, Any]: ...

def run_cli(argv: list[str]) -> int: ...
def version() -> str: ...
def verdict_line(reached: bool, event: str, probability: str, threshold: float) -> str: ...
