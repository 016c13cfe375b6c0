"""solve / check / open_solution over the Rust core."""

from __future__ import annotations

import json
import os
import pathlib
import tomllib
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _core
from .progress import metered

if TYPE_CHECKING:
    import fpgait

ConfigLike = "str | os.PathLike | Mapping[str, Any] | Problem"

_UNITS = {
    "p_theta": ("1/rad^2", "1/rad"),
    "p_theta_h": ("1/rad", None),
    "p_theta_k": ("1/rad", None),
    "p_omega": ("s^2/rad^2", "s/rad"),
    "p": ("s^2/rad^4", "s/rad^2"),
}


class Problem:
    """A validated fpgait problem (grid, model, initial density, time stepping).

    Build it from a config path, TOML text, or a dict with the TOML schema (docs/outputs.md).
    `tables` passes the fields of a `model.kind = "table"` model as float64 NumPy arrays
    (`a3, a4, d33, d34, d44`; 1 DOF: `a, d`), validated like a table file.
    Keyword overrides set `time.t_end`, `time.dt` and `time.splitting`.
    """

    def __init__(
        self,
        config: str | os.PathLike | Mapping[str, Any] | fpgait.config.Config,
        /,
        *,
        tables: Mapping[str, np.ndarray] | None = None,
        t_end: float | None = None,
        dt: float | None = None,
        splitting: str | None = None,
    ) -> None:
        overrides = {k: v for k, v in (("t_end", t_end), ("dt", dt), ("splitting", splitting)) if v is not None}
        if tables is not None:
            tables = {k: _float64(k, v) for k, v in tables.items()}
        if hasattr(config, "to_dict") and not isinstance(config, Mapping):
            config = config.to_dict()
        if isinstance(config, Mapping):
            self._inner = self._from_dict(dict(config), overrides, os.getcwd(), tables)
            return
        path, text = _read(config)
        if overrides:
            d = tomllib.loads(text)
            self._inner = self._from_dict(d, overrides, str(pathlib.Path(path).parent), tables)
        else:
            self._inner = _core.Problem.from_toml(text, str(path), tables)

    @staticmethod
    def _from_dict(d: dict, overrides: dict, base: str, tables):
        if overrides:
            d = {**d, "time": {**d.get("time", {}), **overrides}}
        return _core.Problem.from_json(json.dumps(d), base, tables)

    @property
    def shape(self) -> tuple[int, ...]:
        """Cells per axis (2 DOF: theta_h, theta_k, omega_h, omega_k; 1 DOF: theta, omega)."""
        return tuple(self._inner.shape)

    @property
    def n_steps(self) -> int:
        return self._inner.n_steps

    @property
    def dt(self) -> float:
        """Time step in s."""
        return self._inner.dt

    @property
    def config_toml(self) -> str:
        return self._inner.config_toml


def _float64(name: str, a) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype != np.float64:
        raise _core.ConfigError(
            f"table field `{name}` has dtype {arr.dtype}; pass float64 (numpy.asarray(x, dtype=numpy.float64))"
        )
    # An explicit, visible copy for non-contiguous input; contiguous arrays pass as they are.
    return np.ascontiguousarray(arr)


def _read(config) -> tuple[str, str]:
    if isinstance(config, (str, os.PathLike)):
        p = pathlib.Path(config)
        if isinstance(config, os.PathLike) or ("\n" not in str(config) and p.suffix == ".toml"):
            if not p.exists():
                raise FileNotFoundError(f"config file not found: {p}")
            return str(p), p.read_text()
        return "<string>", str(config)
    raise TypeError(f"config must be a path, TOML text, a dict or a Problem, not {type(config).__name__}")


def _problem(config, **kw) -> Problem:
    if hasattr(config, "to_dict") and not isinstance(config, Mapping):
        config = config.to_dict()
    if isinstance(config, Problem):
        if any(v is not None for v in kw.values()):
            raise TypeError("overrides cannot be applied to an existing Problem; pass them when building it")
        return config
    return Problem(config, **kw)


class _Result:
    """A result read like its output directory: a dataset (the Zarr store's variables)
    and the `summary.json` dict."""

    def __init__(self, dataset, summary: dict) -> None:
        self._ds = dataset
        self.summary = summary

    def to_xarray(self):
        """The `xarray.Dataset` (same dims, variables, coordinates, attrs as the store)."""
        return self._ds

    @property
    def limit_state(self) -> dict | None:
        return self.summary.get("limit_state")

    def __repr__(self) -> str:
        return f"<fpgait.{type(self).__name__} {dict(self._ds.sizes)}>"


class Solution(_Result):
    """The result of a solve: the fields of `solution.zarr` and the `summary.json` dict."""


def _dataset(raw: dict):
    import xarray as xr

    dims = list(raw["dims"])
    two_dof = len(dims) == 4
    coords = {}
    t = raw["coords"]["time"]
    coords["time"] = ("time", t, {"units": "s", "long_name": "time"})
    for d in dims:
        c = raw["coords"][d]
        unit, unit_deg = ("rad", "deg") if d.startswith("theta") else ("rad/s", "deg/s")
        coords[d] = (d, c, {"units": unit, "long_name": d})
        coords[f"{d}_deg"] = (d, np.degrees(c), {"units": unit_deg, "long_name": f"{d} in degrees"})
    var_dims = (
        {
            "p_theta": ("time", "theta_h", "theta_k"),
            "p_theta_h": ("time", "theta_h"),
            "p_theta_k": ("time", "theta_k"),
            "p_omega": ("time", "omega_h", "omega_k"),
            "p": ("time", "theta_h", "theta_k", "omega_h", "omega_k"),
        }
        if two_dof
        else {"p_theta": ("time", "theta"), "p_omega": ("time", "omega"), "p": ("time", "theta", "omega")}
    )
    data_vars = {}
    for name, arr in raw["data"].items():
        unit = _UNITS[name][0 if two_dof else 1] or _UNITS[name][0]
        data_vars[name] = (var_dims[name], arr, {"units": unit, "long_name": f"probability density {name}"})
    for name, dim, values, units, long_name in raw.get("series", []):
        data_vars[name] = (dim, values, {"units": units, "long_name": long_name})
    attrs = json.loads(raw["attrs"])
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def solve(
    config,
    /,
    *,
    threads: int | None = None,
    progress=None,
    out: str | os.PathLike | None = None,
    full_density: bool | None = None,
    tables: Mapping[str, np.ndarray] | None = None,
    t_end: float | None = None,
    dt: float | None = None,
    splitting: str | None = None,
) -> Solution:
    """Solve the Fokker–Planck equation of a config.

    Parameters
    ----------
    config : path, TOML text, dict, or Problem
    threads : worker threads (default: `FPGAIT_NUM_THREADS` or all cores); results are
        bitwise the same for any value.
    progress : None, a callable `f(fraction)`, a ProgressMeter, or "tqdm".
    out : also write `solution.zarr` and `summary.json` there, as `fpgait solve` does.
    full_density : store the full density `p` at every frame (default: the config's).
    tables : arrays of a `table` model (see `Problem`).
    t_end, dt, splitting : overrides of `time.*` (seconds).

    Returns
    -------
    Solution: `.to_xarray()` and `.summary` (the `summary.json` dict).

    Raises
    ------
    ConfigError, GridError, NumericalError; KeyboardInterrupt on Ctrl-C (nothing is
    left in `out`).
    """
    prob = _problem(config, tables=tables, t_end=t_end, dt=dt, splitting=splitting)
    with metered(progress) as step:
        raw = prob._inner.solve(
            threads=threads,
            progress=step,
            out=None if out is None else str(out),
            full_density=full_density,
        )
    return Solution(_dataset(raw), json.loads(raw["summary"]))


def check(config, /, *, threads: int | None = None, tables=None) -> dict:
    """Validate a config and return what `fpgait check` reports (cells, memory,
    Courant numbers, sub-steps, Péclet range)."""
    return _problem(config, tables=tables)._inner.check(threads=threads)


def open_solution(path: str | os.PathLike) -> Solution:
    """Read a directory written by `fpgait solve` (or `solve(out=...)`)."""
    import xarray as xr

    p = pathlib.Path(path)
    ds = xr.open_zarr(p / "solution.zarr")
    summary = json.loads((p / "summary.json").read_text()) if (p / "summary.json").exists() else {}
    return Solution(ds, summary)


class MonteCarlo(_Result):
    """An Euler–Maruyama ensemble of the same SDE: histogram densities on the FP grid
    (`.to_xarray()`, the variables of `mc.zarr`), per-path functionals (`.paths`, e.g.
    `theta_k_max`) and the `summary.json` dict (`.summary`)."""

    @property
    def paths(self) -> dict:
        """The per-path functionals (the dataset's variables over `path`)."""
        return {k: self._ds[k].values for k in self._ds.data_vars if self._ds[k].dims == ("path",)}

    @property
    def max_knee(self) -> dict | None:
        """Distribution of the per-path maximum knee angle and `P(outside band)`."""
        return self.summary.get("max_knee")

    def __repr__(self) -> str:
        return f"<fpgait.MonteCarlo {self.summary.get('paths')} paths {dict(self._ds.sizes)}>"


def monte_carlo(
    config,
    /,
    *,
    paths: int = 20000,
    seed: int = 0,
    threads: int | None = None,
    out: str | os.PathLike | None = None,
    tables: Mapping[str, np.ndarray] | None = None,
    substeps: int | None = None,
    policy: str | os.PathLike | None = None,
    scheme: str = "weak2",
    crossing: bool = True,
) -> MonteCarlo:
    """Monte Carlo of the config's SDE (the same drift and diffusion code as the solver;
    periodic angles wrapped, windows absorbing, velocity walls reflecting). The same seed
    gives bitwise the same ensemble on any thread count. With `out`, writes `mc.zarr` and
    `summary.json` as `fpgait mc` does.

    `scheme`: "weak2" (Platen's weak order-2 scheme, the default) or "em"
    (Euler–Maruyama). `substeps`: fixed steps per solver step (step = dt / substeps); with
    `None` the step is halved until the time-step bias of every reported probability is
    below a third of its standard error, and `.summary["step_control"]` records the levels
    and bias bounds. `crossing`: the exit-time correction between steps (window crossings
    and knee maxima inside a step). With `policy` (an output directory of `control`, as
    `fpgait mc --policy`), the valve follows that policy along each path: the closed
    loop."""
    prob = _problem(config, tables=tables)
    raw = prob._inner.monte_carlo(
        paths,
        seed=seed,
        threads=threads,
        out=None if out is None else str(out),
        substeps=substeps,
        policy=None if policy is None else str(policy),
        scheme=scheme,
        crossing=crossing,
    )
    summary = json.loads(raw["summary"])
    attrs = {"method": summary["method"], "scheme": summary["scheme"], "paths": paths, "seed": seed}
    ds = _dataset({**raw, "attrs": json.dumps(attrs)})
    return MonteCarlo(ds, summary)


def peclet_plane(config, theta_h: float, theta_k: float = 0.0, /, *, tables=None) -> dict:
    """Local Péclet numbers `w = b dw / D` over the velocity plane at the angle cell
    containing `(theta_h, theta_k)` (rad): `{"w_h", "w_k", "theta_h", "theta_k"}`."""
    return _problem(config, tables=tables)._inner.peclet_plane(float(theta_h), float(theta_k))


def peclet_along(config, states, /, *, tables=None) -> np.ndarray:
    """`w = a(x) dw / D(x)` per velocity axis at each state of an `(n, 4)` array."""
    s = np.ascontiguousarray(np.asarray(states, dtype=np.float64))
    return _problem(config, tables=tables)._inner.peclet_along(s)


def open_monte_carlo(path: str | os.PathLike) -> MonteCarlo:
    """Read a directory written by `fpgait mc` (or `monte_carlo(out=...)`)."""
    import xarray as xr

    p = pathlib.Path(path)
    ds = xr.open_zarr(p / "mc.zarr")
    summary = json.loads((p / "summary.json").read_text()) if (p / "summary.json").exists() else {}
    return MonteCarlo(ds, summary)


class Spectrum:
    """Result of `spectrum`: `.report` (the `spectrum.json` dict: eigenvalues, residuals,
    gap, relaxation time, Weyl fit, mode budget, stationary moments) and `.modes` (the
    `modes.zarr` dataset: mode 0 the stationary measure, mode k the real part of
    eigenvector k, as marginals)."""

    def __init__(self, report: dict, modes) -> None:
        self.report = report
        self.modes = modes

    @property
    def eigenvalues(self) -> np.ndarray:
        """Complex eigenvalues (1/s), sorted by modulus."""
        e = np.asarray(self.report["eigenvalues"], dtype=float).reshape(-1, 2)
        return e[:, 0] + 1j * e[:, 1]

    def __repr__(self) -> str:
        return f"<fpgait.Spectrum route={self.report['route']} {self.report['converged']} eigenpairs>"


def spectrum(
    config,
    /,
    *,
    modes: int | None = None,
    route: str | None = None,
    generator: str | None = None,
    propagator_dt: float | None = None,
    krylov_span: float | None = None,
    shift: float | None = None,
    epsilon: float | None = None,
    threads: int | None = None,
    out: str | os.PathLike | None = None,
    tables=None,
) -> Spectrum:
    """Spectral analysis of the discrete Kolmogorov operator (as `fpgait spectrum`):
    stationary measure, the `modes` eigenvalues nearest `shift`, Weyl-law fit, mode
    budget; `modes`, `shift`, `epsilon` left at None take the defaults of
    `fpgait spectrum` (20, 0.05 1/s, 1e-3). `route`: "lu" (sparse LU + shift-invert Krylov–Schur), "propagator"
    (matrix-free, for grids too large to factor) or None (choose by memory). `generator`:
    "upwind" (None; monotone, first order along the angles) or "second_order" (the
    assembled generator at second order, for grids that resolve the density; not
    monotone, its negative stationary mass is reported). `propagator_dt`: the step of the
    propagator route (None: the config's `time.dt`), whose eigenvalues are reported, at a
    splitting error of order dt; Krylov–Schur applies the propagator about 0.1 s at a time
    whatever the step. `krylov_span`: that time (None: 0.1 s); equal-decay eigenvalues whose
    frequencies differ by a multiple of 2 pi / krylov_span cannot be told apart, which a span
    of one step avoids at more cost. With `out`,
    `spectrum.json` and `modes.zarr` are written there; otherwise into a temporary
    directory that is read back into memory."""
    prob = _problem(config, tables=tables)
    given = {k: v for k, v in {"modes": modes, "shift": shift, "epsilon": epsilon}.items() if v is not None}
    report, ds = _written(
        out,
        "spectrum",
        "modes.zarr",
        lambda d: prob._inner.spectrum(
            route=route,
            generator=generator,
            propagator_dt=propagator_dt,
            krylov_span=krylov_span,
            threads=threads,
            out=d,
            **given,
        ),
    )
    return Spectrum(report, ds)


def _written(out, prefix: str, store: str, run):
    """Run `run(dir)` (a core call that writes `store` into `dir` and returns its report
    as JSON text) into `out`, or into a temporary directory whose store is read back into
    memory; returns `(report, dataset)`."""
    import tempfile

    import xarray as xr

    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix=f"fpgait-{prefix}-")
        out = tmp.name
    try:
        report = json.loads(run(str(out)))
        ds = xr.open_zarr(pathlib.Path(out) / store)
        if tmp is not None:
            ds = ds.load()
    finally:
        if tmp is not None:
            tmp.cleanup()
    return report, ds


class Control:
    """Result of `control`: `.report` (the `control.json` dict: `optimal` and the best
    `constant` valve's probability and cost, the schedule for `kind = "schedule"`) and
    `.dataset` (the `policy.zarr` dataset: `valve_index` over time, mode and grid, with
    `valve_values`; `risk_optimal` and `risk_constant` at t = 0; the toe-off maps)."""

    def __init__(self, report: dict, dataset) -> None:
        self.report = report
        self.dataset = dataset

    def to_xarray(self):
        return self.dataset

    def __repr__(self) -> str:
        r = self.report
        return (
            f"<fpgait.Control {r['kind']}: P = {r['optimal']['probability']:.4f} "
            f"vs best constant u = {r['constant']['valve']:g}: {r['constant']['probability']:.4f}>"
        )


def control(
    config,
    /,
    *,
    cells: Sequence[int] | None = None,
    threads: int | None = None,
    progress=None,
    out: str | os.PathLike | None = None,
    tables=None,
) -> Control:
    """The risk-optimal valve (as `fpgait control`): a feedback `u(t, x)` or a schedule
    `u(t)` (the config's `[control]`) minimizing the limit-state probability (plus the
    optional penalties) by dynamic programming with a monotone semi-Lagrangian scheme
    (docs/method.md, "Risk-optimal valve control"), and every constant setting for
    comparison. `cells`: cells per axis of the control grid over the config's domain
    (default `grid.n`). With `out`, `policy.zarr` and `control.json` are written there
    (simulate the closed loop with `monte_carlo(config, policy=out)`); otherwise into a
    temporary directory read back into memory. `progress`: as for `solve` (a feedback
    valve reports after every backward step, a schedule only at its end)."""
    prob = _problem(config, tables=tables)
    with metered(progress) as step:
        report, ds = _written(
            out,
            "control",
            "policy.zarr",
            lambda d: prob._inner.control(
                d,
                cells=None if cells is None else tuple(int(c) for c in cells),
                threads=threads,
                progress=step,
            ),
        )
    return Control(report, ds)


def kernel_regression(
    config,
    states,
    accel,
    /,
    *,
    bandwidth=None,
    n0: float = 5.0,
    table: str | os.PathLike | None = None,
    tables=None,
) -> dict:
    """Local-linear kernel regression of the accelerations on the config's grid, blended
    into the config's model (the prior) where the data are sparse (paper Fig. 2;
    `fp_core::identify::kernel`). `states` `(m, 4)` (1 DOF `(m, 2)`), `accel` `(m, 2)`
    (1 DOF `(m,)`), SI units. Returns arrays on the grid: `a3`, `a4`, `weight` (of the
    data), `n_eff`, the prior's `d33`, `d34`, `d44`, and `bandwidth` (Scott's rule by
    default). With `table`, also writes an `.npz` that `model.kind = "table"` reads
    (`a3, a4, d33, d34, d44`; 1 DOF `a, d`), with the prior's diffusion."""
    prob = _problem(config, tables=tables)
    s = np.ascontiguousarray(np.asarray(states, dtype=np.float64))
    a = np.ascontiguousarray(np.asarray(accel, dtype=np.float64))
    out = prob._inner.kernel_regression(s, a, None if bandwidth is None else [float(b) for b in bandwidth], float(n0))
    if table is not None:
        if len(prob.shape) == 2:
            np.savez(table, a=out["a3"], d=out["d33"])
        else:
            np.savez(table, a3=out["a3"], a4=out["a4"], d33=out["d33"], d34=out["d34"], d44=out["d44"])
    return out


class Risk:
    """Result of `risk`: `.report` (the `risk.json` dict) and `.dataset` (the
    `risk.zarr` dataset: `risk`, `p_above`, `p_below` over the grid at t = 0 and
    `risk_toe_off` over the toe-off plane at the initial hip state)."""

    def __init__(self, report: dict, dataset) -> None:
        self.report = report
        self.dataset = dataset

    def to_xarray(self):
        return self.dataset

    def __repr__(self) -> str:
        return (
            f"<fpgait.Risk P(outside band) = {self.report['probability_outside']:.4f} on {self.report['cells']} cells>"
        )


def risk(
    config,
    /,
    *,
    cells: Sequence[int] | None = None,
    hips: Sequence[Sequence[float]] = (),
    threads: int | None = None,
    out: str | os.PathLike | None = None,
    tables=None,
) -> Risk:
    """The backward Kolmogorov risk of every initial state (as `fpgait risk`):
    `P(max knee outside the limit state's band before t_end | state at t = 0)`, one
    backward solve per band edge, the exact discrete adjoint of a linear forward scheme
    (docs/method.md, "Backward Kolmogorov risk"). `cells`: cells per axis of the risk grid
    over the config's domain (default `grid.n`). `hips`: `(theta_h, omega_h)` hip states
    of the toe-off maps (default the initial mean's). With `out`, `risk.zarr` and `risk.json`
    are written there; otherwise into a temporary directory read back into memory."""
    prob = _problem(config, tables=tables)
    report, ds = _written(
        out,
        "risk",
        "risk.zarr",
        lambda d: prob._inner.risk(
            d,
            cells=None if cells is None else tuple(int(c) for c in cells),
            hips=[(float(a), float(b)) for a, b in hips],
            threads=threads,
        ),
    )
    return Risk(report, ds)
