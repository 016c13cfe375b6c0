"""Gait telemetry in: schema, readers (CSV, Parquet, OpenSim ``.mot``/``.sto``, C3D in
:mod:`fpgait.identify.c3d`), velocity
estimation and swing/stance segmentation.

Schema (one row per sample; CSV or Parquet, column names case-sensitive):

=================  ========  ==========================================================
column             unit      meaning
=================  ========  ==========================================================
``time``           s         sample time, strictly increasing within a trial (required)
``theta_h_deg``    deg       hip (thigh) angle, flexion positive (required; or
                             ``theta_h`` in rad)
``theta_k_deg``    deg       knee flexion, positive flexed (required; or ``theta_k``)
``omega_h``        rad/s     hip angular velocity (optional; or ``omega_h_deg`` in deg/s)
``omega_k``        rad/s     knee angular velocity (optional; or ``omega_k_deg``)
``valve``          1         knee valve setpoint ``u`` in [0, 1] (optional, default 0.5)
``speed``          m/s       walking speed (optional)
``phase``          text      ``swing`` or ``stance`` (optional)
``event``          text      ``toe_off`` / ``heel_strike`` / empty (optional)
``trial``          int/text  recording id; time restarts per trial (optional)
=================  ========  ==========================================================

Units are read from the suffix: ``_deg`` is degrees (deg/s for rates), none is SI.
Conventions (docs/method.md, "Conventions"): ``theta_h`` from the downward vertical,
flexion positive; ``theta_k`` knee flexion positive. Models differ on the knee's sign (OpenSim's gait2392
``knee_angle_r`` is negative in flexion): pass ``flip=["theta_k"]``.

Velocities, when not recorded, come from a Savitzky–Golay differentiator (local cubic
least-squares fit over ``window_s``, A. Savitzky and M. J. E. Golay, Anal. Chem. 36,
1964), per trial, on uniformly sampled data. Gyroscope rates are better: differentiated
angles are smoothed, so a diffusion estimated from them is biased low (the trainer warns).

Swing/stance: from ``phase``, else from ``event`` (swing = toe-off to the next heel
strike), else detected from the knee trace (:func:`detect_swing`).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..exceptions import TelemetryError

__all__ = [
    "Telemetry",
    "TelemetryError",
    "read_telemetry",
    "read_table",
    "read_opensim",
    "savgol_velocity",
    "detect_swing",
]


ANGLES = ("theta_h", "theta_k")
RATES = ("omega_h", "omega_k")


@dataclass
class Telemetry:
    """Samples in SI units (rad, rad/s), one entry per row.

    ``swing`` marks swing-phase samples; ``stride`` numbers the swing segments
    (``-1`` in stance); ``velocity_source`` is ``"recorded"`` or ``"savgol"``.
    """

    time: np.ndarray
    theta_h: np.ndarray
    theta_k: np.ndarray
    omega_h: np.ndarray
    omega_k: np.ndarray
    valve: np.ndarray
    speed: np.ndarray
    trial: np.ndarray
    swing: np.ndarray
    stride: np.ndarray
    velocity_source: str = "recorded"
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.time)

    @property
    def states(self) -> np.ndarray:
        """``(n, 4)`` array ``(theta_h, theta_k, omega_h, omega_k)``."""
        return np.stack([self.theta_h, self.theta_k, self.omega_h, self.omega_k], axis=1)

    def segments(self) -> list[np.ndarray]:
        """Index arrays of the swing segments, in stride order."""
        ids = np.unique(self.stride[self.stride >= 0])
        return [np.flatnonzero(self.stride == s) for s in ids]

    def transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """Index pairs ``(n, n + 1)`` within one trial (both samples of the same trial)."""
        i = np.arange(len(self) - 1)
        keep = self.trial[i] == self.trial[i + 1]
        return i[keep], i[keep] + 1

    def to_frame(self):
        """A pandas DataFrame in the schema (degrees for angles, SI rates)."""
        import pandas as pd

        return pd.DataFrame(
            {
                "trial": self.trial,
                "time": self.time,
                "theta_h_deg": np.degrees(self.theta_h),
                "theta_k_deg": np.degrees(self.theta_k),
                "omega_h": self.omega_h,
                "omega_k": self.omega_k,
                "valve": self.valve,
                "speed": self.speed,
                "phase": np.where(self.swing, "swing", "stance"),
            }
        )


def _err(path, msg: str) -> TelemetryError:
    return TelemetryError(f"{path}: {msg}")


def _column(df, name: str, path) -> tuple[np.ndarray, str] | None:
    """Return (values, unit) for an angle/rate column, trying the ``_deg`` twin."""
    for col, unit in ((f"{name}_deg", "deg"), (name, "rad")):
        if col in df.columns:
            try:
                v = np.asarray(df[col], dtype=np.float64)
            except (TypeError, ValueError):
                import pandas as pd

                num = pd.to_numeric(df[col], errors="coerce")
                i = int(np.flatnonzero(num.isna() & df[col].notna())[0])
                raise _err(
                    path, f"column `{col}` row {i} is {df[col].iloc[i]!r}: not a number (decimal point is '.')"
                ) from None
            return v, unit
    return None


def _fill_short_nans(v: np.ndarray, name: str, path, max_gap: int, trial: np.ndarray) -> np.ndarray:
    """Linearly interpolate NaN runs of at most ``max_gap`` samples; longer runs are errors."""
    bad = ~np.isfinite(v)
    if not bad.any():
        return v
    v = v.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        n = stop - start
        if n > max_gap or start == 0 or stop == len(v) or trial[start - 1] != trial[stop]:
            raise _err(
                path,
                f"column `{name}` has a run of {n} missing/non-finite value(s) at rows "
                f"{start}..{stop - 1}; at most {max_gap} consecutive sample(s) inside a trial "
                "are interpolated (cut the gap into separate trials, or fill it)",
            )
        v[start:stop] = np.interp(np.arange(start, stop), [start - 1, stop], [v[start - 1], v[stop]])
    return v


def read_table(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    flip: Iterable[str] = (),
    window_s: float = 0.05,
    max_nan_run: int = 2,
    swing_threshold_deg: float | None = None,
) -> Telemetry:
    """Read a CSV or Parquet file in the schema above.

    ``columns`` maps schema names to the file's names (``{"theta_k_deg": "KneeFlex"}``);
    ``flip`` negates angles and rates (``["theta_k"]``); ``window_s`` is the
    Savitzky–Golay window for missing velocities; NaN runs of at most ``max_nan_run``
    samples are interpolated, longer ones are errors.
    """
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise _err(path, "no such file")
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        _check_text(path)
    try:
        if suffix == ".parquet":
            df = pd.read_parquet(path)
        elif suffix in (".csv", ".txt"):
            df = pd.read_csv(path, comment="#")
        else:
            raise _err(path, f"unknown telemetry format `{suffix}`: expected .csv, .parquet, .mot or .sto")
    except TelemetryError:
        raise
    except Exception as e:  # pandas/pyarrow parse errors
        raise _err(path, f"cannot parse: {e}") from None
    if columns:
        missing = [src for src in columns.values() if src not in df.columns]
        if missing:
            raise _err(path, f"mapped column(s) {missing} not in the file (has {list(df.columns)})")
        df = df.rename(columns={src: dst for dst, src in columns.items()})
    meta = _metadata_comment(path) if suffix != ".parquet" else {}
    return _from_frame(
        df,
        path,
        flip=flip,
        window_s=window_s,
        max_nan_run=max_nan_run,
        swing_threshold_deg=swing_threshold_deg,
        metadata=meta,
    )


def _check_text(path: Path) -> None:
    """A text table must be UTF-8, not empty, and end on a whole row (a file cut off
    while it was written ends inside a row)."""
    raw = path.read_bytes()
    if not raw.strip():
        raise _err(path, "the file is empty")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        col = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise _err(
            path,
            f"not UTF-8 text: byte 0x{raw[e.start]:02x} at line {line}, column {col}; save the file as UTF-8",
        ) from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) >= 2 and not text.endswith(("\n", "\r")):
        head, last = lines[0].count(","), lines[-1].count(",")
        where = f"the last row (line {len(text.splitlines())})"
        if last < head:
            raise _err(path, f"{where} has {last + 1} of {head + 1} fields: the file looks truncated")
        warnings.warn(
            f"{path}: no newline after {where}: if the file was cut off, its last value may be too", stacklevel=3
        )


def _metadata_comment(path: Path) -> dict:
    """``# fpgait-metadata: {json}`` on the first line of a CSV (written by ``synthesize``)."""
    with open(path, encoding="utf-8") as f:
        first = f.readline()
    tag = "# fpgait-metadata:"
    if first.startswith(tag):
        try:
            return json.loads(first[len(tag) :])
        except json.JSONDecodeError:
            return {}
    return {}


def _from_frame(df, path, *, flip, window_s, max_nan_run, swing_threshold_deg, metadata) -> Telemetry:
    import pandas as pd

    if "time" not in df.columns:
        raise _err(path, f"missing column `time` (s); the file has {list(df.columns)}")
    n = len(df)
    if n < 8:
        raise _err(path, f"only {n} rows: too short to be telemetry")
    if "trial" in df.columns:
        codes, names = pd.factorize(df["trial"])
        trial = codes.astype(np.int64)
        starts = np.flatnonzero(np.diff(trial) != 0) + 1
        seen = set(trial[:1])
        for i in starts:
            if trial[i] in seen:
                raise _err(
                    path,
                    f"column `trial` row {i}: trial {names[trial[i]]!r} appears again after other trials; "
                    "give each trial's rows together",
                )
            seen.add(trial[i])
    else:
        trial = np.zeros(n, dtype=np.int64)
    t = np.asarray(df["time"], dtype=np.float64)
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise _err(path, f"column `time` row {i} is {t[i]}: times must be finite")
    same = trial[1:] == trial[:-1]
    back = np.flatnonzero(same & (np.diff(t) <= 0))
    if back.size:
        i = int(back[0])
        raise _err(
            path,
            f"column `time` is not strictly increasing at row {i + 1} ({t[i]} s then {t[i + 1]} s); "
            "sort the rows, or give each recording its own `trial` id",
        )
    steps = np.diff(t)[trial[1:] == trial[:-1]]
    if steps.size and np.median(steps) > 0.1:
        raise _err(
            path,
            f"column `time` steps by {np.median(steps):g} s (median): gait telemetry is sampled at 10 Hz "
            "or more; is `time` in milliseconds? It must be in seconds",
        )
    data = {}
    units = {}
    flip = set(flip)
    unknown = set(flip) - set(ANGLES) - set(RATES)
    if unknown:
        raise _err(path, f"flip={sorted(unknown)}: can flip only {list(ANGLES + RATES)}")
    for name in ANGLES:
        got = _column(df, name, path)
        if got is None:
            raise _err(
                path,
                f"missing column `{name}_deg` (degrees) or `{name}` (rad); the file has "
                f"{list(df.columns)} (map yours with columns={{'{name}_deg': 'YourName'}})",
            )
        v, unit = got
        v = _fill_short_nans(v, name, path, max_nan_run, trial)
        data[name] = np.radians(v) if unit == "deg" else v
        units[name] = unit
    recorded = True
    for name in RATES:
        got = _column(df, name, path)
        if got is None:
            recorded = False
            continue
        v, unit = got
        v = _fill_short_nans(v, name, path, max_nan_run, trial)
        data[name] = np.radians(v) if unit == "deg" else v
    have = [r for r in RATES if r in data]
    if len(have) == 1:
        raise _err(path, f"only `{have[0]}` is recorded: give both angular velocities or neither")
    for name in ANGLES + RATES:
        if name in flip and name in data:
            data[name] = -data[name]
    for name in ANGLES:
        col = f"{name}_deg" if units[name] == "deg" else name
        a = np.abs(data[name])
        i = int(np.nanargmax(a))
        # An angle column in radians with values beyond 2 pi is degrees without the suffix.
        if units[name] == "rad" and a[i] > 2 * math.pi:
            raise _err(
                path,
                f"column `{name}` (radians) reaches {data[name][i]:.1f} at row {i}: is it in degrees? "
                f"Name it `{name}_deg`",
            )
        if units[name] == "deg" and a[i] > 2 * math.pi:
            raise _err(
                path,
                f"column `{col}` row {i} is {math.degrees(data[name][i]):.6g} deg: a joint angle stays within 360 deg",
            )
    knee = np.degrees(data["theta_k"])
    span = float(np.nanmax(knee) - np.nanmin(knee))
    if units["theta_k"] == "deg" and 1e-9 < span < 2 * math.pi:
        raise _err(
            path,
            f"column `theta_k_deg` spans only {span:.2f} deg over the recording (a swing knee moves "
            "tens of degrees): is it in radians? Name it `theta_k`",
        )
    if not recorded:
        data["omega_h"] = savgol_velocity(t, data["theta_h"], trial, window_s, path)
        data["omega_k"] = savgol_velocity(t, data["theta_k"], trial, window_s, path)
    kk = np.degrees(data["theta_k"])
    if np.percentile(kk, 95) < 5.0 and np.percentile(kk, 5) < -20.0:
        warnings.warn(
            f"{path}: the knee angle is mostly negative (5th percentile "
            f"{np.percentile(kk, 5):.0f} deg): this model's knee flexion is negative? "
            "fpgait uses flexion positive; pass flip=['theta_k']",
            stacklevel=3,
        )
    valve = np.full(n, 0.5) if "valve" not in df.columns else np.asarray(df["valve"], dtype=np.float64)
    if not np.all(np.isfinite(valve)) or valve.min() < 0 or valve.max() > 1:
        raise _err(path, f"column `valve` must be finite and in [0, 1] (found {np.nanmin(valve)}..{np.nanmax(valve)})")
    speed = np.full(n, np.nan) if "speed" not in df.columns else np.asarray(df["speed"], dtype=np.float64)
    swing = _segment(df, path, t, data["theta_k"], trial, swing_threshold_deg)
    stride = _stride_ids(swing, trial)
    return Telemetry(
        time=t,
        theta_h=data["theta_h"],
        theta_k=data["theta_k"],
        omega_h=data["omega_h"],
        omega_k=data["omega_k"],
        valve=valve,
        speed=speed,
        trial=trial,
        swing=swing,
        stride=stride,
        velocity_source="recorded" if recorded else "savgol",
        metadata=dict(metadata),
    )


def _segment(df, path, t, theta_k, trial, threshold_deg) -> np.ndarray:
    if "phase" in df.columns:
        ph = df["phase"].astype(str).str.strip().str.lower().to_numpy()
        bad = ~np.isin(ph, ["swing", "stance"])
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise _err(path, f"column `phase` row {i} is {ph[i]!r}: expected 'swing' or 'stance'")
        return ph == "swing"
    if "event" in df.columns:
        ev = df["event"].fillna("").astype(str).str.strip().str.lower().to_numpy()
        bad = ~np.isin(ev, ["", "toe_off", "heel_strike", "nan"])
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise _err(path, f"column `event` row {i} is {ev[i]!r}: expected 'toe_off', 'heel_strike' or empty")
        swing = np.zeros(len(t), dtype=bool)
        state = False
        last = (None, -1)
        for i, e in enumerate(ev):
            if i > 0 and trial[i] != trial[i - 1]:
                state = False
                last = (None, -1)
            if e in ("toe_off", "heel_strike"):
                if last[0] == e:
                    raise _err(
                        path,
                        f"column `event` row {i} is {e!r} again after row {last[1]} with no "
                        f"{'heel_strike' if e == 'toe_off' else 'toe_off'} between: events out of order",
                    )
                last = (e, i)
            if e == "toe_off":
                state = True
            elif e == "heel_strike":
                state = False
            swing[i] = state
        return swing
    return detect_swing(t, theta_k, trial, threshold_deg=threshold_deg)


def _stride_ids(swing: np.ndarray, trial: np.ndarray) -> np.ndarray:
    start = swing & np.concatenate([[True], (~swing[:-1]) | (trial[1:] != trial[:-1])])
    ids = np.cumsum(start) - 1
    return np.where(swing, ids, -1)


def detect_swing(
    t: np.ndarray,
    theta_k: np.ndarray,
    trial: np.ndarray | None = None,
    *,
    threshold_deg: float | None = None,
    peak_min_deg: float = 35.0,
) -> np.ndarray:
    """Swing phases from the knee trace alone.

    Each swing has one large knee-flexion peak (above ``peak_min_deg``; the stance
    flexion peak is ~15–20 deg). A swing starts where the knee last rises through
    ``threshold_deg`` before that peak (toe-off happens at ~35–40 deg on the rise; default:
    halfway between the trial's 5th-percentile knee angle and the peak) and ends at the
    first local minimum of the knee angle after the peak (full extension just before heel
    strike). A heuristic for data without events; prefer recorded events.
    """
    if trial is None:
        trial = np.zeros(len(t), dtype=np.int64)
    k = np.degrees(theta_k)
    swing = np.zeros(len(t), dtype=bool)
    for tr in np.unique(trial):
        idx = np.flatnonzero(trial == tr)
        kt = k[idx]
        if len(kt) < 5:
            continue
        base = np.percentile(kt, 5)
        # Peaks: local maxima above peak_min_deg, at least 0.3 s apart.
        dt = np.median(np.diff(t[idx]))
        sep = max(1, int(0.3 / dt))
        cand = np.flatnonzero((kt[1:-1] >= kt[:-2]) & (kt[1:-1] > kt[2:]) & (kt[1:-1] > peak_min_deg)) + 1
        peaks = []
        for c in cand:
            if peaks and c - peaks[-1] < sep:
                if kt[c] > kt[peaks[-1]]:
                    peaks[-1] = c
                continue
            peaks.append(c)
        for pk in peaks:
            thr = threshold_deg if threshold_deg is not None else 0.5 * (base + kt[pk])
            s = pk
            while s > 0 and kt[s - 1] >= thr:
                s -= 1
            if s == 0:
                continue  # the trial starts inside a swing: incomplete
            e = pk
            while e + 1 < len(kt) and kt[e + 1] <= kt[e]:
                e += 1
            if e + 1 >= len(kt):
                continue  # ends inside a swing
            swing[idx[s : e + 1]] = True
    return swing


def savgol_velocity(t, theta, trial, window_s: float, path="telemetry") -> np.ndarray:
    """Angular velocity by a Savitzky–Golay differentiator (cubic, ``window_s`` wide),
    per trial. Needs uniform sampling within 1 %."""
    from scipy.signal import savgol_filter

    out = np.empty_like(theta)
    for tr in np.unique(trial):
        idx = np.flatnonzero(trial == tr)
        dts = np.diff(t[idx])
        dt = float(np.median(dts))
        if np.max(np.abs(dts - dt)) > 0.01 * dt:
            raise _err(
                path,
                f"trial {tr}: sampling is not uniform (steps {dts.min():.5g}..{dts.max():.5g} s); "
                "velocities can only be differentiated from uniformly sampled angles — resample or record rates",
            )
        win = max(5, int(round(window_s / dt)) | 1)
        if win > len(idx):
            raise _err(path, f"trial {tr} has {len(idx)} samples, fewer than the {win}-sample differentiator window")
        out[idx] = savgol_filter(theta[idx], win, 3, deriv=1, delta=dt, mode="interp")
    return out


def read_opensim(
    path: str | Path,
    *,
    hip: str = "hip_flexion_r",
    knee: str = "knee_angle_r",
    hip_velocity: str | None = None,
    knee_velocity: str | None = None,
    flip: Iterable[str] = (),
    window_s: float = 0.05,
    swing_threshold_deg: float | None = None,
) -> Telemetry:
    """Read an OpenSim ``.mot``/``.sto`` storage file.

    The header (up to ``endheader``) is parsed for ``inDegrees=yes|no``; a file without it
    is an error (OpenSim's own reader assumes nothing safe either). ``hip`` and ``knee``
    name the coordinate columns; optional ``*_velocity`` columns name recorded rates (in
    the file's angle unit per second). Sign conventions differ between models: pass
    ``flip=["theta_k"]`` for models whose knee flexion is negative (gait2392).
    """
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise _err(path, "no such file")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    except StopIteration:
        raise _err(path, "no `endheader` line: not an OpenSim storage file") from None
    header = {}
    for ln in lines[:end]:
        if "=" in ln:
            k, v = ln.split("=", 1)
            header[k.strip().lower()] = v.strip().lower()
    if "indegrees" not in header:
        raise _err(path, "header has no `inDegrees=yes|no`: the angle unit is unknown")
    if header["indegrees"] not in ("yes", "no"):
        raise _err(path, f"header `inDegrees={header['indegrees']}`: expected yes or no")
    deg = header["indegrees"] == "yes"
    names = lines[end + 1].split("\t") if "\t" in lines[end + 1] else lines[end + 1].split()
    names = [n.strip() for n in names]
    rows = [ln.split() for ln in lines[end + 2 :] if ln.strip()]
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError as e:
        raise _err(path, f"non-numeric data row: {e}") from None
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise _err(
            path,
            f"data rows have {arr.shape[1] if arr.ndim == 2 else '?'} values, the header names {len(names)} columns",
        )
    df = pd.DataFrame(arr, columns=names)
    need = {"time": "time", hip: "hip", knee: "knee"}
    for col, what in need.items():
        if col not in df.columns:
            raise _err(path, f"no column `{col}` ({what}); the file has {names} (pass {what}='name')")
    suf = "_deg" if deg else ""
    out = pd.DataFrame({"time": df["time"], f"theta_h{suf}": df[hip], f"theta_k{suf}": df[knee]})
    for col, dst in ((hip_velocity, "omega_h"), (knee_velocity, "omega_k")):
        if col is not None:
            if col not in df.columns:
                raise _err(path, f"no column `{col}` ({dst}); the file has {names}")
            out[dst + suf] = df[col]
    return _from_frame(
        out,
        path,
        flip=flip,
        window_s=window_s,
        max_nan_run=2,
        swing_threshold_deg=swing_threshold_deg,
        metadata={"source": "opensim", **header},
    )


def read_telemetry(path, **kwargs) -> Telemetry:
    """Read telemetry by extension: ``.csv``/``.parquet`` (:func:`read_table`),
    ``.mot``/``.sto`` (:func:`read_opensim`) or ``.c3d``
    (:func:`fpgait.identify.c3d.read_c3d`; a list of C3D files is read as one telemetry,
    a trial per file and side)."""
    if isinstance(path, (list, tuple)):
        if not path:
            raise TelemetryError("no telemetry file given")
        if not all(Path(p).suffix.lower() == ".c3d" for p in path):
            raise TelemetryError(f"several files are read together only as C3D files; got {[str(p) for p in path]}")
        suffix = ".c3d"
    else:
        suffix = Path(path).suffix.lower()
    if suffix == ".c3d":
        from .c3d import read_c3d

        # Options of the table readers that are empty are fine (the trainer passes them).
        kwargs = {k: v for k, v in kwargs.items() if not (k in ("flip", "columns") and not v)}
        unknown = set(kwargs) - {"sides", "valve", "speed", "window_s"}
        if unknown:
            raise TelemetryError(
                f"{sorted(unknown)}: not options of the C3D reader (sides, valve, speed, window_s); "
                "Plug-in Gait angles are flexion positive, as fpgait's"
            )
        return read_c3d(path, **kwargs)
    if suffix in (".mot", ".sto"):
        return read_opensim(path, **kwargs)
    return read_table(path, **kwargs)


def write_csv(tel: Telemetry, path: str | Path, metadata: Mapping | None = None, *, rates: bool = True) -> None:
    """Write telemetry in the schema, with a ``# fpgait-metadata:`` JSON first line;
    ``rates=False`` leaves the angular-velocity columns out."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(tel.metadata if metadata is None else metadata)
    frame = tel.to_frame()
    if not rates:
        frame = frame.drop(columns=list(RATES))
    with open(path, "w", encoding="utf-8") as f:
        f.write("# fpgait-metadata: " + json.dumps(meta) + "\n")
        frame.to_csv(f, index=False, float_format="%.8g")
