"""C3D files of gait laboratories (Vicon Nexus / Plug-in Gait, Qualisys) as telemetry.

Read with ezc3d (the pyomeca reader; ``pip install 'fpgait[identify]'``). What is read:

* the model outputs ``{S}HipAngles`` and ``{S}KneeAngles`` (``S`` = ``L`` or ``R``; a
  subject prefix ``Name:`` is accepted), component X = the sagittal angle in degrees,
  flexion positive (Plug-in Gait's convention, also the knee's);
* ``{S}PelvisAngles`` X (anterior tilt positive), when present, to turn the
  pelvis-relative hip flexion into the thigh angle from the vertical that the model uses:
  ``theta_h = hip flexion - pelvic tilt`` (an anteriorly tilted pelvis reads as hip
  flexion with the thigh vertical). Without it the pelvis is taken as upright (tilt 0;
  typically 5–15 deg anterior in walking, so ``theta_h`` is then that much too flexed) and
  the telemetry's metadata says so;
* ``POINT:RATE`` (Hz) and the header's first frame;
* the EVENT group: ``Foot Off`` starts a swing, ``Foot Strike`` ends it, by context
  (``Left`` / ``Right``); an event at time ``t`` (s, ``TIMES`` = minutes and seconds) is
  at frame ``round(t rate) - first_frame`` of the data.

Each file and side is one trial. There are no rates in such files: velocities are
differentiated from the angles (Savitzky–Golay), and the trainer uses the angle-based
transition and noise fit (docs/identification.md, "Without gyroscopes").
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..exceptions import TelemetryError

SIDES = {"left": "L", "right": "R"}
#: The slowest point rate that resolves a swing (about 0.4 s) by enough samples.
MIN_RATE_HZ = 50.0


def _err(path, msg: str) -> TelemetryError:
    return TelemetryError(f"{path}: {msg}")


def _label_index(labels: Sequence[str], want: str) -> int | None:
    for i, lab in enumerate(labels):
        if lab.strip() == want or lab.strip().split(":")[-1] == want:
            return i
    return None


def _events(c, path) -> dict[str, list[tuple[str, float]]]:
    """``{"L": [("off", t), ("strike", t), ...], "R": [...]}``, sorted by time."""
    groups = c["parameters"]
    if "EVENT" not in groups or "LABELS" not in groups["EVENT"]:
        raise _err(path, "no EVENT group: the swing phases need Foot Strike / Foot Off events (mark them in Nexus)")
    ev = groups["EVENT"]
    labels = [str(v).strip() for v in ev["LABELS"]["value"]]
    contexts = [str(v).strip() for v in ev.get("CONTEXTS", {}).get("value", [""] * len(labels))]
    times = np.asarray(ev["TIMES"]["value"], dtype=np.float64)
    times = times.reshape(2, -1) if times.ndim == 2 or times.size == 2 * len(labels) else times
    t = 60.0 * times[0] + times[1] if times.ndim == 2 else times
    out: dict[str, list[tuple[str, float]]] = {"L": [], "R": []}
    for lab, ctx, ti in zip(labels, contexts, t):
        kind = {"foot off": "off", "foot strike": "strike"}.get(lab.lower())
        side = {"left": "L", "right": "R"}.get(ctx.lower())
        if kind and side:
            out[side].append((kind, float(ti)))
    if not out["L"] and not out["R"]:
        found = sorted({f"{c} {lab}".strip() for lab, c in zip(labels, contexts)})
        raise _err(
            path,
            f"no Foot Strike / Foot Off events with a Left or Right context (events found: {found or 'none'})",
        )
    for s in out:
        out[s].sort(key=lambda e: e[1])
    return out


def read_c3d(
    paths: str | Path | Iterable[str | Path],
    *,
    sides: Sequence[str] = ("left", "right"),
    valve: float = 0.5,
    speed: float | None = None,
    window_s: float = 0.05,
):
    """Telemetry (:class:`fpgait.identify.telemetry.Telemetry`) from one or more C3D
    files: one trial per file and side in ``sides``; ``valve`` and ``speed`` label every
    sample (C3D has no such channels)."""
    import pandas as pd

    from .._extras import require
    from .telemetry import _from_frame

    ezc3d = require("ezc3d", "reading C3D files")
    if isinstance(paths, (str, Path)):
        paths = [paths]
    bad = [s for s in sides if s not in SIDES]
    if bad or not sides:
        raise TelemetryError(f"sides = {list(sides)}: expected 'left' and/or 'right'")
    frames = []
    meta_files = []
    for path in map(Path, paths):
        if not path.exists():
            raise _err(path, "no such file")
        try:
            c = ezc3d.c3d(str(path))
        except Exception as e:  # the reader's own parse errors
            raise _err(path, f"not a readable C3D file ({type(e).__name__}: {e})") from None
        point = c["parameters"]["POINT"]
        rate = float(np.asarray(point["RATE"]["value"]).ravel()[0]) if "RATE" in point else math.nan
        if not (math.isfinite(rate) and rate >= MIN_RATE_HZ):
            raise _err(
                path,
                f"POINT:RATE = {rate:g} Hz: expected the point rate in Hz, at least {MIN_RATE_HZ:g} "
                "(gait labs record at 100-200 Hz)",
            )
        labels = [str(v) for v in point["LABELS"]["value"]]
        data = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, labels, frames)
        first = int(c["header"]["points"]["first_frame"])
        n = data.shape[2]
        t = (first + np.arange(n)) / rate
        events = _events(c, path)
        for side in sides:
            s = SIDES[side]
            idx = {}
            for what in ("Hip", "Knee", "Pelvis"):
                idx[what] = _label_index(labels, f"{s}{what}Angles")
            for what in ("Hip", "Knee"):
                if idx[what] is None:
                    angles = [lab for lab in labels if lab.split(":")[-1].endswith("Angles")]
                    raise _err(
                        path,
                        f"no point `{s}{what}Angles` ({side} {what.lower()} angles, sagittal = X); "
                        f"angle outputs in the file: {angles or 'none'} (run the Plug-in Gait model, "
                        f"or choose sides=)",
                    )
            if not events[s]:
                raise _err(path, f"no {side} Foot Strike / Foot Off events")
            hip = data[0, idx["Hip"]]
            knee = data[0, idx["Knee"]]
            if idx["Pelvis"] is not None:
                thigh = hip - data[0, idx["Pelvis"]]
                thigh_from = f"{s}HipAngles - {s}PelvisAngles (sagittal)"
            else:
                thigh = hip
                thigh_from = f"{s}HipAngles (no {s}PelvisAngles: pelvis taken as upright)"
            event = np.full(n, "", dtype=object)
            for kind, te in events[s]:
                i = int(round(te * rate)) - first
                if 0 <= i < n:
                    event[i] = "toe_off" if kind == "off" else "heel_strike"
            frames.append(
                pd.DataFrame(
                    {
                        "trial": f"{path.name}:{side}",
                        "time": t,
                        "theta_h_deg": thigh,
                        "theta_k_deg": knee,
                        "event": event,
                        "valve": float(valve),
                        "speed": np.nan if speed is None else float(speed),
                    }
                )
            )
            meta_files.append({"file": str(path), "side": side, "rate_hz": rate, "thigh_angle": thigh_from})
    df = pd.concat(frames, ignore_index=True)
    return _from_frame(
        df,
        ", ".join(str(p) for p in paths),
        flip=(),
        window_s=window_s,
        max_nan_run=2,
        swing_threshold_deg=None,
        metadata={"source": "c3d", "trials": meta_files},
    )
