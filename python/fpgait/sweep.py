"""Sweeps over config keys on dask.distributed: one solve per point, written point by point
into one Zarr store with the sweep's dimensions, and the valve decision (docs/sweeps.md).

    ds = fpgait.sweep("examples/swing.toml", {"model.knee.valve": [0.0, 0.5, 1.0]})
    ds["risk"].sel(valve=0.5)

A point is the base config with each axis's key set to one of its values (dotted paths:
``model.knee.valve``, ``initial.mean``, ``noise.torque_std``, ``model.file``). Points run
as Dask tasks: on a ``LocalCluster`` of worker processes by default, or on the cluster
behind ``client`` / a scheduler address — the same code on a laptop and on a cluster.
Every solve is deterministic (bitwise the same on any worker and thread count), so the
store does not depend on the cluster. Rerunning a sweep into the same directory skips the
points already done, so a killed sweep loses nothing it finished; a failing point is
recorded with its error and the others go on.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import pathlib
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._extras import cpu_budget, require
from .exceptions import ConfigError

KINDS = ("solve", "mc", "risk")
STATUS_PENDING, STATUS_DONE, STATUS_FAILED = 0, 1, 2
#: Per-point results of each kind (all probabilities in [0, 1]; `step_bias` is the Monte
#: Carlo's time-step bias bound, NaN with a fixed `substeps`).
RESULTS = {
    "solve": ("risk", "p_over_swing", "p_above", "p_below", "p_at_t_star", "knee_peak_median_deg"),
    "mc": ("risk", "standard_error", "step_bias", "knee_peak_median_deg"),
    "risk": ("risk", "p_above", "p_below"),
}


@dataclass
class Axis:
    """One sweep dimension: a dotted config key and its values, with scalar labels (the
    values themselves when they are numbers, else 0, 1, ...)."""

    name: str
    key: str
    values: list
    labels: list = field(default_factory=list)

    def __post_init__(self):
        if not self.values:
            raise ConfigError(f"sweep axis `{self.name}` has no values: give a non-empty list")
        if not self.labels:
            scalar = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)
            self.labels = [float(v) for v in self.values] if scalar else list(range(len(self.values)))
        if len(self.labels) != len(self.values):
            raise ConfigError(
                f"sweep axis `{self.name}`: {len(self.labels)} labels for {len(self.values)} values; give one label per value"
            )


def _axes(axes: Mapping[str, Any]) -> list[Axis]:
    out = []
    for name, spec in axes.items():
        if isinstance(spec, Mapping):
            unknown = set(spec) - {"key", "values", "labels"}
            if unknown or "values" not in spec:
                raise ConfigError(
                    f"sweep axis `{name}`: expected a list of values or a table with `values` "
                    f"(and optional `key`, `labels`), got keys {sorted(spec)}"
                )
            key = spec.get("key", name)
            out.append(Axis(_dim_name(name), key, list(spec["values"]), list(spec.get("labels", []))))
        elif isinstance(spec, Sequence) and not isinstance(spec, str):
            out.append(Axis(_dim_name(name), name, list(spec)))
        else:
            raise ConfigError(f"sweep axis `{name}` = {spec!r}: expected a list of values")
    if not out:
        raise ConfigError("a sweep needs at least one axis")
    return out


def _dim_name(key: str) -> str:
    """The dimension name of an axis: the last part of a dotted key (`valve`)."""
    return key.rsplit(".", 1)[-1]


def set_key(cfg: dict, key: str, value) -> None:
    """Set the dotted `key` of a config dict (intermediate tables are created)."""
    parts = key.split(".")
    d = cfg
    for p in parts[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"sweep key `{key}`: `{p}` is a value, not a table, in the base config")
        d = nxt
    d[parts[-1]] = value


def _load_base(base) -> tuple[dict, str]:
    """The base config as a dict and the directory relative paths resolve from."""
    if isinstance(base, Mapping):
        return copy.deepcopy(dict(base)), os.getcwd()
    p = pathlib.Path(base)
    if not p.exists():
        raise FileNotFoundError(f"base config not found: {p}")
    try:
        return tomllib.loads(p.read_text()), str(p.resolve().parent)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"base config {p}: {e}") from None


def _run_point(cfg: dict, base_dir: str, kind: str, threads: int, opts: dict) -> dict:
    """One sweep point (runs on a worker): the results of RESULTS[kind], or `error`."""
    from . import _core

    try:
        inner = _core.Problem.from_json(json.dumps(cfg), base_dir, None)
        if kind == "risk":
            import tempfile

            cells = opts.get("cells")
            with tempfile.TemporaryDirectory(prefix="fpgait-risk-") as tmp:
                r = json.loads(inner.risk(tmp, cells=None if cells is None else tuple(cells), threads=threads))
            return {"risk": r["probability_outside"], "p_above": r["p_above"], "p_below": r["p_below"]}
        if kind == "mc":
            raw = inner.monte_carlo(
                int(opts.get("paths", 20000)),
                seed=int(opts.get("seed", 0)),
                threads=threads,
                out=None,
                substeps=None if opts.get("substeps") is None else int(opts["substeps"]),
                scheme=str(opts.get("scheme", "weak2")),
            )
            s = json.loads(raw["summary"])
            mk = s.get("max_knee") or {}
            return {
                "risk": mk.get("probability_outside", math.nan),
                "standard_error": mk.get("standard_error", math.nan),
                "step_bias": mk.get("bias", math.nan),
                "knee_peak_median_deg": max(s["quantiles"]["theta_k_deg"]["p50"]),
            }
        raw = inner.solve(threads=threads, progress=None, out=None, full_density=False)
        s = json.loads(raw["summary"])
    except Exception as e:  # the point's error is recorded; the sweep goes on
        return {"error": f"{type(e).__name__}: {e}"}
    ls = s.get("limit_state") or {}
    ov = ls.get("over_swing") or {}
    at = ls.get("probability_outside", math.nan)
    over = ov.get("probability_outside", math.nan)
    return {
        "risk": over if ov else at,
        "p_over_swing": over,
        "p_above": ov.get("p_above", math.nan),
        "p_below": ov.get("p_below", math.nan),
        "p_at_t_star": at,
        "knee_peak_median_deg": max(s["quantiles"]["theta_k_deg"]["p50"]),
    }


def _empty_store(path: pathlib.Path, axes: list[Axis], kind: str, attrs: dict):
    xr = require("xarray", "fpgait.sweep")
    shape = tuple(len(a.values) for a in axes)
    dims = [a.name for a in axes]
    data = {v: (dims, np.full(shape, np.nan)) for v in RESULTS[kind]}
    data["status"] = (dims, np.zeros(shape, dtype=np.int8))
    coords = {a.name: (a.name, np.asarray(a.labels), {"key": a.key, "values": json.dumps(a.values)}) for a in axes}
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    enc = {v: {"chunks": (1,) * len(dims)} for v in ds.data_vars}
    ds.to_zarr(path, mode="w", encoding=enc, consolidated=False)


def _write_point(path: pathlib.Path, axes: list[Axis], idx: tuple, result: dict, kind: str):
    import zarr

    g = zarr.open_group(str(path), mode="r+")
    for v in RESULTS[kind]:
        g[v][idx] = float(result.get(v, math.nan))
    g["status"][idx] = STATUS_FAILED if "error" in result else STATUS_DONE


def _client(client, workers: int | None):
    """`(client, owned)`: the given Client, one connected to a scheduler address, or a
    new LocalCluster of worker processes (one thread each)."""
    distributed = require("distributed", "fpgait.sweep")
    if client is None:
        n = workers or max(1, min(cpu_budget(), 4))
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
        return distributed.Client(cluster), True
    if isinstance(client, str):
        return distributed.Client(client), True
    return client, False


def sweep(
    base,
    axes: Mapping[str, Any],
    client=None,
    *,
    out: str | os.PathLike | None = None,
    kind: str = "solve",
    workers: int | None = None,
    threads_per_point: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    options: Mapping[str, Any] | None = None,
    progress: bool = True,
    on_point: Callable[[tuple, dict], None] | None = None,
):
    """Solve `base` (a config path or dict) at every point of `axes` on Dask.

    Parameters
    ----------
    base : config path or dict (the TOML schema).
    axes : `{dotted key: [values]}` or `{name: {"key": dotted key, "values": [...],
        "labels": [...]}}`, one dimension each (named by the key's last part, or `name`).
    client : None (a LocalCluster of `workers` processes), a scheduler address, or a
        `distributed.Client`.
    out : directory of `sweep.zarr` (written point by point; rerunning skips finished
        points). Default: a temporary directory.
    kind : "solve" (Fokker–Planck: the limit state's probability, over the swing when
        the config defines it so), "mc" (Monte Carlo: `options = {paths, seed,
        scheme, substeps}`; without `substeps` the step control chooses the step) or
        "risk" (the backward Kolmogorov map's probability of the initial density:
        `options = {cells}`).
    overrides : fixed overrides applied to every point (`{"grid.n": [20, 20, 20, 20]}`).
    threads_per_point : threads of each solve; default the cores over the LocalCluster's
        workers, and 1 on a cluster given by address or client (results are bitwise the
        same for any value).
    on_point : called with `(index, result)` after each point is written.

    Returns
    -------
    xarray.Dataset opened from the store: `risk` and the other results over the sweep
    dims, `status` (0 pending, 1 done, 2 failed); attrs hold the errors of failed points.
    """
    xr = require("xarray", "fpgait.sweep")
    if kind not in KINDS:
        raise ConfigError(f"sweep kind = {kind!r}: expected one of {', '.join(KINDS)}")
    ax = _axes(axes)
    names = [a.name for a in ax]
    if len(set(names)) != len(names):
        raise ConfigError(f"sweep axes share a dimension name ({names}); name them with `{{key = ..., values = ...}}`")
    cfg0, base_dir = _load_base(base)
    for k, v in (overrides or {}).items():
        set_key(cfg0, k, v)
    if out is None:
        import tempfile

        out = tempfile.mkdtemp(prefix="fpgait-sweep-")
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "sweep.zarr"
    attrs = {
        "kind": kind,
        "base_config": json.dumps(cfg0),
        "axes": json.dumps([{"name": a.name, "key": a.key, "values": a.values} for a in ax]),
        "options": json.dumps(dict(options or {})),
    }
    fresh = True
    if store.exists():
        old = xr.open_zarr(store, consolidated=False)
        same = all(old.attrs.get(k) == v for k, v in attrs.items())
        old.close()
        if not same:
            raise ConfigError(
                f"{store} holds a different sweep (base config, axes or kind differ); choose another --out or remove it"
            )
        fresh = False
    if fresh:
        _empty_store(store, ax, kind, attrs)
    status = xr.open_zarr(store, consolidated=False)["status"].values
    todo = [idx for idx in itertools.product(*(range(len(a.values)) for a in ax)) if status[idx] != STATUS_DONE]
    errors: dict[str, str] = {}
    computed = 0
    if todo:
        cl, owned = _client(client, workers)
        threads = threads_per_point
        if threads is None:
            local = client is None
            n = len(cl.scheduler_info().get("workers", {})) or 1
            threads = max(1, cpu_budget() // n) if local else 1
        try:
            futures = {}
            for idx in todo:
                cfg = copy.deepcopy(cfg0)
                for a, i in zip(ax, idx):
                    set_key(cfg, a.key, a.values[i])
                f = cl.submit(
                    _run_point, cfg, base_dir, kind, threads, dict(options or {}), pure=False, key=f"point-{idx}"
                )
                futures[f] = idx
            distributed = require("distributed", "fpgait.sweep")
            bar = _bar(len(todo), progress)
            for f in distributed.as_completed(futures):
                idx = futures[f]
                try:
                    res = f.result()
                except Exception as e:  # a task that failed on every worker it was tried on
                    res = {"error": f"{type(e).__name__}: {e}"}
                _write_point(store, ax, idx, res, kind)
                computed += 1
                if "error" in res:
                    errors[_label(ax, idx)] = res["error"]
                if bar is not None:
                    bar.update(1)
                if on_point is not None:
                    on_point(idx, res)
            if bar is not None:
                bar.close()
        finally:
            if owned:
                cluster = getattr(cl, "cluster", None)
                cl.close()
                if cluster is not None:
                    cluster.close()
    ds = xr.open_zarr(store, consolidated=False).load()
    ds.attrs["computed"] = computed
    ds.attrs["skipped"] = int(np.prod(ds["status"].shape)) - len(todo)
    ds.attrs["errors"] = json.dumps(errors)
    return ds


def _label(ax: list[Axis], idx: tuple) -> str:
    return ", ".join(f"{a.name}={a.labels[i]}" for a, i in zip(ax, idx))


def _bar(total: int, progress: bool):
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ModuleNotFoundError:
        return None
    return tqdm(total=total, desc="sweep", unit="point")


def decide(ds, threshold: float, valve: str = "valve") -> list[dict]:
    """The valve decision for each combination of the other sweep dimensions: the valve
    settings whose risk is at most `threshold` (their interval around the least-risk
    setting, where the safe settings are contiguous), and the least-risk setting."""
    if valve not in ds.dims:
        raise ConfigError(f"the decision needs a `{valve}` sweep dimension (have {', '.join(map(str, ds.dims))})")
    risk = ds["risk"].transpose(valve, ...)
    others = [d for d in risk.dims if d != valve]
    v = ds[valve].values
    out = []
    for combo in itertools.product(*(range(ds.sizes[d]) for d in others)):
        r = risk.isel(dict(zip(others, combo))).values
        where = {d: ds[d].values[i].item() for d, i in zip(others, combo)}
        ok = np.isfinite(r) & (r <= threshold)
        if not np.isfinite(r).any():
            out.append({"at": where, "best_valve": None, "best_risk": None, "safe_interval": None, "safe": []})
            continue
        b = int(np.nanargmin(r))
        lo = hi = b
        if ok[b]:
            while lo > 0 and ok[lo - 1]:
                lo -= 1
            while hi < len(r) - 1 and ok[hi + 1]:
                hi += 1
        out.append(
            {
                "at": where,
                "best_valve": float(v[b]),
                "best_risk": float(r[b]),
                "safe_interval": [float(v[lo]), float(v[hi])] if ok[b] else None,
                "safe": [float(x) for x in v[ok]],
            }
        )
    return out


def risk_figure(ds, threshold: float, path: pathlib.Path, valve: str = "valve") -> list[str]:
    """P(limit state) over the sweep: a map over (valve, the other dimension) with the
    threshold contour, or a curve over the valve."""
    from .report.solve import _mpl

    plt = _mpl()
    risk = ds["risk"].transpose(valve, ...)
    others = [d for d in risk.dims if d != valve]
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    v = ds[valve].values
    if len(others) == 1 and ds.sizes[others[0]] > 1:
        o = ds[others[0]].values
        m = ax.pcolormesh(v, o, risk.values.T, shading="nearest", cmap="viridis", vmin=0)
        fig.colorbar(m, ax=ax, label="P(limit state)")
        if np.nanmin(risk.values) < threshold < np.nanmax(risk.values) and min(len(v), len(o)) > 1:
            cs = ax.contour(v, o, risk.values.T, levels=[threshold], colors="w", linewidths=1.5)
            ax.clabel(cs, fmt={threshold: f"{threshold:g}"}, fontsize=8)
        best = [int(np.nanargmin(c)) if np.isfinite(c).any() else None for c in risk.values.T]
        ax.plot(
            [v[b] for b in best if b is not None],
            [oo for oo, b in zip(o, best) if b is not None],
            "w*",
            ms=14,
            label="least risk",
        )
        ax.legend(fontsize=8, loc="upper left")
        ax.set_ylabel(others[0])
    else:
        for combo in itertools.product(*(range(ds.sizes[d]) for d in others)):
            lab = ", ".join(f"{d}={ds[d].values[i]}" for d, i in zip(others, combo)) or "risk"
            r = risk.isel(dict(zip(others, combo))).values
            (line,) = ax.plot(v, r, "o-", label=lab)
            if np.isfinite(r).any():
                b = int(np.nanargmin(r))
                ax.plot(v[b], r[b], "*", ms=14, color=line.get_color())
        ax.axhline(threshold, color="k", lw=0.8, ls="--", label=f"threshold {threshold:g}")
        ax.set_ylabel("P(limit state)")
        ax.legend(fontsize=8)
    ax.set_xlabel("knee valve setting u")
    ax.set_title("Risk of leaving the safe knee band over the valve sweep", fontsize=9)
    paths = []
    for ext in ("png",):
        f = path.with_suffix("." + ext)
        fig.savefig(f, dpi=130)
        paths.append(str(f))
    plt.close(fig)
    return paths


def load_sweep_file(path) -> dict:
    """A sweep file (TOML): `base`, `kind`, `[axes]`, optional `[set]` (fixed overrides),
    `[options]` (of the kind: Monte Carlo `paths`, `seed`, `scheme`, `substeps` (absent: the
    automatic step control); risk `cells`),
    `[check]` (`paths`, `seed`, `substeps` of the Monte Carlo check of the decision)."""
    p = pathlib.Path(path)
    if not p.exists():
        raise FileNotFoundError(f"sweep file not found: {p}")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"sweep file {p}: {e}") from None
    unknown = set(d) - {"base", "kind", "axes", "set", "options", "check"}
    if unknown:
        raise ConfigError(
            f"sweep file {p}: unknown key(s) {', '.join(sorted(unknown))}; valid: base, kind, axes, set, options, check"
        )
    if "base" not in d or "axes" not in d:
        raise ConfigError(f"sweep file {p}: needs `base` (the config path) and an `[axes]` table")
    d["base"] = str((p.parent / d["base"]).resolve())
    return d


def run_sweep_file(path, out, *, scheduler: str | None = None, workers: int | None = None, progress=True) -> dict:
    """`fpgait sweep`: run the sweep file, write `sweep.zarr`, the decision (`sweep.json`)
    and the risk figure, check the recommended setting by Monte Carlo."""
    d = load_sweep_file(path)
    out = pathlib.Path(out)
    ds = sweep(
        d["base"],
        d["axes"],
        scheduler,
        out=out,
        kind=d.get("kind", "solve"),
        workers=workers,
        overrides=d.get("set"),
        options=d.get("options"),
        progress=progress,
    )
    # The base config with the fixed overrides, as the sweep applied them.
    cfg0 = json.loads(ds.attrs["base_config"])
    base_dir = str(pathlib.Path(d["base"]).parent)
    ls = (cfg0.get("analysis") or {}).get("limit_state") or {}
    threshold = float(ls.get("threshold", 0.05))
    report = {
        "store": str(out / "sweep.zarr"),
        "kind": d.get("kind", "solve"),
        "threshold": threshold,
        "points": int(np.prod(ds["status"].shape)),
        "computed": ds.attrs["computed"],
        "skipped": ds.attrs["skipped"],
        "failed": int((ds["status"].values == STATUS_FAILED).sum()),
        "errors": json.loads(ds.attrs["errors"]),
    }
    valve = next((a for a in _axes(d["axes"]) if a.key == "model.knee.valve"), None)
    if valve is not None:
        dec = decide(ds, threshold, valve.name)
        check = d.get("check") or {}
        ax_all = _axes(d["axes"])
        for item in dec:
            if item["best_valve"] is None or not check:
                continue
            cfg = copy.deepcopy(cfg0)
            set_key(cfg, "model.knee.valve", item["best_valve"])
            for a in ax_all:
                if a.name in item["at"]:
                    set_key(cfg, a.key, a.values[a.labels.index(item["at"][a.name])])
            r = _run_point(cfg, base_dir, "mc", cpu_budget(), check)
            item["mc_check"] = {
                k: (None if isinstance(r.get(k), float) and math.isnan(r[k]) else r.get(k))
                for k in ("risk", "standard_error", "step_bias", "error")
                if k in r
            }
        report["decision"] = dec
        report["verdict"] = None
        try:
            report["figures"] = risk_figure(ds, threshold, out / "risk_map", valve.name)
        except Exception as e:  # a missing matplotlib must not lose the sweep
            report["figures_error"] = str(e)
    if "decision" in report:
        report["verdict"] = decision_line(report)
    (out / "sweep.json").write_text(json.dumps(report, indent=2))
    return report


def verdict_lines(report: dict) -> list[str]:
    """What `fpgait sweep` prints: one line per condition and the summary."""
    lines = []
    for item in report.get("decision", []):
        at = ", ".join(f"{k} = {v}" for k, v in item["at"].items())
        where = f" at {at}" if at else ""
        if item["best_valve"] is None:
            lines.append(f"no result{where}")
            continue
        chk = item.get("mc_check") or {}
        mc = f"; Monte Carlo {chk['risk']:.3f} +- {chk['standard_error']:.3f}" if chk.get("risk") is not None else ""
        if item["safe_interval"] is None:
            lines.append(
                f"no valve setting is safe{where}: least risk {item['best_risk']:.3f} > {report['threshold']} "
                f"at u = {item['best_valve']:g}{mc}"
            )
        else:
            a, b = item["safe_interval"]
            lines.append(
                f"safe valve{where}: u in [{a:g}, {b:g}] (P <= {report['threshold']}); "
                f"least risk u = {item['best_valve']:g}, P = {item['best_risk']:.3f}{mc}"
            )
    return lines


def decision_line(report: dict) -> str | None:
    """The one verdict line of a valve sweep: the settings that keep the risk at most the
    threshold under every condition swept, or that none does."""
    dec = report.get("decision") or []
    if not dec:
        return None
    thr = report["threshold"]
    sets = [set(d["safe"]) for d in dec]
    common = sorted(set.intersection(*sets)) if sets else []
    conds = len(dec)
    where = "" if conds == 1 else f" at all {conds} conditions swept"
    if common:
        return f"valve decision: u in {{{', '.join(f'{v:g}' for v in common)}}} keeps P(max knee outside band) <= {thr}{where}"
    worst = max(dec, key=lambda d: d["best_risk"] if d["best_risk"] is not None else math.inf)
    at = ", ".join(f"{k} = {v}" for k, v in worst["at"].items())
    return (
        f"valve decision: no setting keeps P(max knee outside band) <= {thr}{where}; "
        f"at {at} the least risk is {worst['best_risk']:.3f} (u = {worst['best_valve']:g})"
    )


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="fpgait sweep", description="Sweep config keys on Dask; the valve decision.")
    ap.add_argument("sweep_file", help="the sweep TOML (base, kind, [axes], [set], [options], [check])")
    ap.add_argument("--out", required=True, help="output directory (sweep.zarr, sweep.json, risk_map.png)")
    ap.add_argument("--scheduler", help="address of a running Dask scheduler (default: a LocalCluster)")
    ap.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the cores, at most 4)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    from .exceptions import FpError

    try:
        rep = run_sweep_file(a.sweep_file, a.out, scheduler=a.scheduler, workers=a.workers, progress=not a.quiet)
    except (FpError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=__import__("sys").stderr)
        return 1
    import sys

    print(
        f"{rep['points']} points: {rep['computed']} computed, {rep['skipped']} already done, {rep['failed']} failed",
        file=sys.stderr,
    )
    for k, v in rep["errors"].items():
        print(f"failed point {k}: {v}", file=sys.stderr)
    for line in verdict_lines(rep):
        print(line, file=sys.stderr)
    print(f"wrote {rep['store']}, {pathlib.Path(a.out) / 'sweep.json'} and the risk map", file=sys.stderr)
    line = decision_line(rep)
    if line:
        print(line, file=sys.stderr)
    return 0
