"""Typed builders for fpgait configs.

They produce exactly the dict (TOML schema, docs/outputs.md) that `solve`, `check` and
`Problem` accept; all validation happens in the Rust core, with the same messages as the
CLI. Units: SI and radians (rad, rad/s, s, kg, m, kg m², N m s/rad).

>>> from fpgait.config import Config, Grid, TwoLink, Knee, TorqueNoise, Gaussian, Time
>>> cfg = Config(
...     grid=Grid(n=(48, 48, 32, 32), omega_h=(-6, 10), omega_k=(-12, 12)),
...     model=TwoLink(preset="adult", knee=Knee(valve=0.3)),
...     noise=TorqueNoise(torque_std=(0.5, 0.25)),
...     initial=Gaussian(mean=(-0.17, 0.7, 3.5, 6.0), std=(0.06, 0.06, 0.3, 0.3)),
...     time=Time(t_end=0.45, dt=0.005),
... )
>>> cfg.to_dict()["model"]["knee"]
{'valve': 0.3}
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Literal


def _clean(obj):
    """Dataclass -> dict without the fields left at None (the core's defaults apply)."""
    if hasattr(obj, "__dataclass_fields__"):
        out = {}
        for f in fields(obj):
            v = getattr(obj, f.name)
            if v is None:
                continue
            out[f.name] = _clean(v)
        return out
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


@dataclass
class Grid:
    """2-DOF grid: cells `(theta_h, theta_k, omega_h, omega_k)`, velocity ranges in rad/s.
    Angles cover the full periodic circle `[-pi, pi)` unless a window `theta_h` /
    `theta_k = (lo, hi)` (rad) is given: then the edges are outflow boundaries and the
    mass that leaves is reported as an exit probability."""

    n: Sequence[int]
    omega_h: Sequence[float]
    omega_k: Sequence[float]
    theta_h: Sequence[float] | None = None
    theta_k: Sequence[float] | None = None


@dataclass
class Grid1D:
    """1-DOF grid `(theta, omega)`; `omega` in rad/s."""

    n: Sequence[int]
    omega: Sequence[float]
    theta: Sequence[float] | None = None


@dataclass
class Segment:
    """Overrides of a segment: mass (kg), length (m), COM from the proximal joint (m),
    inertia about the COM (kg m²)."""

    mass: float | None = None
    length: float | None = None
    com: float | None = None
    inertia: float | None = None


@dataclass
class Hip:
    damping: float | None = None  # N m s/rad
    stiffness: float | None = None  # N m/rad
    rest_angle: float | None = None  # rad


@dataclass
class Knee:
    valve: float | None = None  # u in [0, 1]
    flexion_damping: Sequence[float] | None = None  # N m s/rad at u = 0 and u = 1
    extension_damping: Sequence[float] | None = None
    blend_speed: float | None = None  # rad/s
    #: `linear` only: the knee damping rate (1/s) at u = 0 and u = 1.
    damping: Sequence[float] | None = None


@dataclass
class TwoLink:
    """The two-link swing leg (docs/method.md, "The model"); `preset` "adult" (Winter
    2009) or "prosthetic"."""

    preset: Literal["adult", "prosthetic"] | None = None
    body_mass: float | None = None
    height: float | None = None
    gravity: float | None = None
    thigh: Segment | None = None
    shank: Segment | None = None
    hip: Hip | None = None
    knee: Knee | None = None
    kind: str = field(default="two_link", init=False)


@dataclass
class SingleLink:
    """The 1-DOF hip pendulum."""

    preset: Literal["adult", "prosthetic"] | None = None
    body_mass: float | None = None
    height: float | None = None
    gravity: float | None = None
    thigh: Segment | None = None
    hip: Hip | None = None
    kind: str = field(default="single_link", init=False)


@dataclass
class Linear:
    """`a3 = -k1 theta_h - g1 omega_h`, `a4 = -k2 theta_k - g2 omega_k` (1 DOF: one value each)."""

    stiffness: Sequence[float]
    damping: Sequence[float]
    #: A knee valve (`Knee(valve=..., damping=[g0, g1])`): the knee damping rate becomes
    #: `g0 + u (g1 - g0)`, so the valve can be controlled on the linear model.
    knee: Knee | None = None
    kind: str = field(default="linear", init=False)


@dataclass
class Table:
    """Fields on the grid: from a `.npz` (`file`), `.npy` files (`files`), or arrays passed
    to `solve(..., tables=...)` (leave both None)."""

    file: str | None = None
    files: dict[str, str] | None = None
    kind: str = field(default="table", init=False)


@dataclass
class _Noise:
    """White noise, or coloured noise (telegraph equation) when `tau_c` (s) is set."""

    tau_c: float | None = field(default=None, kw_only=True)
    initial_rate: Literal["zero", "consistent"] | None = field(default=None, kw_only=True)
    kind: str = field(default="white", init=False)

    def __post_init__(self) -> None:
        if self.tau_c is not None:
            self.kind = "colored"


@dataclass
class TorqueNoise(_Noise):
    """Generalized-torque noise `[sigma_h, sigma_k]` (single link: `[sigma]`), N m s^½."""

    torque_std: Sequence[float]


@dataclass
class Diffusion(_Noise):
    """Constant velocity diffusion `[[D33, D34], [D34, D44]]` (1 DOF: a number), rad²/s³."""

    diffusion: float | Sequence[Sequence[float]]


@dataclass
class Gaussian:
    """Gaussian initial density: mean and standard deviations (rad, rad/s)."""

    mean: Sequence[float]
    std: Sequence[float]
    kind: str = field(default="gaussian", init=False)


@dataclass
class Time:
    t_end: float  # s
    dt: float  # s
    save_every: float | None = None  # s, a multiple of dt
    scheme: Literal["paper", "high_order"] | None = None
    splitting: Literal["lie", "strang"] | None = None
    cfl: float | None = None
    limiter: Literal["van_leer", "minmod", "superbee", "mc"] | None = None


@dataclass
class LimitState:
    band_deg: Sequence[float] | None = None
    threshold: float | None = None
    #: "at_peak_median" (default) or "over_swing" (the maximum knee over the swing).
    definition: str | None = None


@dataclass
class Control:
    """`[control]`: the admissible valve settings (`values`, or `interval` sampled at
    `points`), feedback `u(t, x)` or a schedule `u(t)` over `phases`, and the optional
    effort (and, for a schedule, rate-of-change) penalties."""

    kind: Literal["feedback", "schedule"] | None = None
    values: Sequence[float] | None = None
    interval: Sequence[float] | None = None
    points: int | None = None
    effort: float | None = None
    rate: float | None = None
    phases: int | None = None


@dataclass
class Config:
    grid: Grid | Grid1D
    model: TwoLink | SingleLink | Linear | Table
    initial: Gaussian
    time: Time
    noise: TorqueNoise | Diffusion | None = None
    full_density: bool | None = None
    limit_state: LimitState | None = None
    #: Knee levels (deg) of the maximum-knee distribution (`analysis.first_passage`).
    max_knee_levels_deg: Sequence[float] | None = None
    control: Control | None = None

    def to_dict(self) -> dict:
        d = {
            "grid": _clean(self.grid),
            "model": _clean(self.model),
            "initial": _clean(self.initial),
            "time": _clean(self.time),
        }
        if self.noise is not None:
            d["noise"] = _clean(self.noise)
        if self.full_density is not None:
            d["output"] = {"full_density": self.full_density}
        if self.limit_state is not None:
            d.setdefault("analysis", {})["limit_state"] = _clean(self.limit_state)
        if self.max_knee_levels_deg is not None:
            d.setdefault("analysis", {})["first_passage"] = {"levels_deg": list(self.max_knee_levels_deg)}
        if self.control is not None:
            d["control"] = _clean(self.control)
        return d


__all__ = [
    "Config",
    "Control",
    "Diffusion",
    "Gaussian",
    "Grid",
    "Grid1D",
    "Hip",
    "Knee",
    "LimitState",
    "Linear",
    "Segment",
    "SingleLink",
    "Table",
    "Time",
    "TorqueNoise",
    "TwoLink",
]
