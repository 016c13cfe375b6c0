"""Hostile telemetry and configs: a corpus of bad files (truncated, empty, not UTF-8,
wrong units, mixed trials, duplicate times, huge values, events out of order, ...) each
refused with one message naming the file, the column and the row, with nothing written
by `fpgait identify`; and property-based tests (hypothesis) that the telemetry reader and
the `fpgait.config` builders only ever raise their own errors."""

import math
import subprocess
import sys
import warnings

import fpgait
import numpy as np
import pandas as pd
import pytest
from fpgait import config as fc
from fpgait.identify import telemetry
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

RATE = 200.0


def _gait(n_strides=2):
    t = np.arange(int(n_strides * 1.1 * RATE)) / RATE
    ph = (t / 1.1) % 1.0
    hip = 20 * np.sin(2 * np.pi * ph)
    knee = 15 * np.exp(-(((ph - 0.15) / 0.06) ** 2)) + 60 * np.exp(-(((ph - 0.72) / 0.09) ** 2)) + 3
    return pd.DataFrame({"time": t, "theta_h_deg": hip, "theta_k_deg": knee})


def _text(df):
    return df.to_csv(index=False)


def _corpus():
    """(name, file bytes, pieces the message must hold)."""
    good = _text(_gait())
    out = []

    def case(name, data, *pieces):
        out.append((name, data.encode() if isinstance(data, str) else data, pieces))

    case("empty", "", "the file is empty")
    case("header_only", good.splitlines()[0] + "\n", "only 0 rows")
    lines = good.splitlines()
    case("truncated", "\n".join(lines[:200]) + "\n" + lines[200].rsplit(",", 1)[0], "line 201", "truncated")
    bad_utf8 = good.encode().replace(b"\n0.005,", b"\n0.005,\xff", 1)
    case("not_utf8", bad_utf8, "not UTF-8", "line 3", "0xff")
    b = _gait()
    b.loc[120, "theta_k_deg"] = 1e300
    case("huge_value", _text(b), "`theta_k_deg` row 120", "360 deg")
    b = _gait()
    b["theta_k_deg"] = np.radians(b["theta_k_deg"])
    case("radians_in_degree_column", _text(b), "`theta_k_deg`", "is it in radians")
    b = _gait().rename(columns={"theta_h_deg": "theta_h"})
    case("degrees_in_radian_column", _text(b), "`theta_h` (radians)", "row ", "is it in degrees")
    b = _gait()
    b["time"] *= 1000.0
    case("milliseconds", _text(b), "column `time`", "milliseconds")
    b = _gait()
    b.loc[60, "time"] = b.loc[59, "time"]
    case("duplicate_time", _text(b), "column `time`", "row 60")
    b = _gait()
    b["trial"] = np.where((np.arange(len(b)) // 100) % 2 == 0, "a", "b")
    case("mixed_trials", _text(b), "column `trial` row 200", "'a' appears again")
    b = _gait()
    b["event"] = ""
    b.loc[[10, 20], "event"] = "heel_strike"
    case("events_out_of_order", _text(b), "column `event` row 20", "out of order")
    b = _gait().astype({"theta_k_deg": str})
    b.loc[33, "theta_k_deg"] = "12,5"
    case("decimal_comma", _text(b), "`theta_k_deg` row 33", "'12,5'")
    b = _gait()
    b.loc[5, "time"] = np.inf
    case("infinite_time", _text(b), "column `time` row 5")
    b = _gait()
    b.loc[100:110, "theta_h_deg"] = np.nan
    case("long_gap", _text(b), "column `theta_h`", "rows 100..110")
    b = _gait().assign(valve=2.0)
    case("valve_out_of_range", _text(b), "column `valve`")
    b = _gait().drop(columns=["theta_k_deg"])
    case("missing_knee", _text(b), "missing column `theta_k_deg`")
    return out


CORPUS = _corpus()


@pytest.mark.parametrize("name, data, pieces", CORPUS, ids=[c[0] for c in CORPUS])
def test_bad_telemetry_is_refused_with_file_column_and_row(tmp_path, name, data, pieces):
    p = tmp_path / f"{name}.csv"
    p.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(telemetry.TelemetryError) as e:
            telemetry.read_telemetry(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: "), msg
    for piece in pieces:
        assert piece in msg, (piece, msg)
    assert "\n" not in msg and "Traceback" not in msg


@pytest.mark.parametrize("name, data, pieces", CORPUS[:6], ids=[c[0] for c in CORPUS[:6]])
def test_identify_writes_nothing_for_bad_telemetry(tmp_path, name, data, pieces):
    p = tmp_path / f"{name}.csv"
    p.write_bytes(data)
    out = tmp_path / "out"
    prior = tmp_path / "prior.toml"
    prior.write_text("")
    r = subprocess.run(
        [sys.executable, "-m", "fpgait.cli", "identify", str(p), "--prior", str(prior), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert str(p) in r.stderr and pieces[0] in r.stderr, r.stderr
    assert not out.exists()


def test_a_file_without_its_last_newline_warns():
    good = _text(_gait()).rstrip("\n")
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = f"{d}/nonl.csv"
        open(p, "w").write(good)
        with pytest.warns(UserWarning, match="no newline after the last row"):
            telemetry.read_telemetry(p)


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
values = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(1e300), st.just(-0.0))


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    rows=st.integers(min_value=0, max_value=40),
    cols=st.lists(
        st.sampled_from(
            ["time", "theta_h_deg", "theta_k_deg", "theta_h", "omega_h", "omega_k_deg", "valve", "trial", "event", "x"]
        ),
        min_size=1,
        max_size=6,
        unique=True,
    ),
    data=st.data(),
)
def test_any_table_gives_telemetry_or_a_telemetry_error(tmp_path, rows, cols, data):
    frame = {}
    for c in cols:
        if c == "event":
            frame[c] = data.draw(
                st.lists(st.sampled_from(["", "toe_off", "heel_strike", "jump"]), min_size=rows, max_size=rows)
            )
        elif c == "trial":
            frame[c] = data.draw(st.lists(st.sampled_from(["a", "b", "c"]), min_size=rows, max_size=rows))
        elif c == "time" and data.draw(st.booleans()):
            frame[c] = list(np.arange(rows) / RATE)
        else:
            frame[c] = data.draw(st.lists(values, min_size=rows, max_size=rows))
    p = tmp_path / "h.csv"
    pd.DataFrame(frame).to_csv(p, index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            tel = telemetry.read_telemetry(p)
        except telemetry.TelemetryError as e:
            assert str(e).startswith(f"{p}: ")
            return
    assert len(tel.time) == rows and np.isfinite(tel.theta_k).all()


@settings(deadline=None)
@given(
    n=st.lists(st.integers(min_value=-2, max_value=40), min_size=1, max_size=5),
    omega=st.tuples(finite, finite),
    valve=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(0.5)),
    dt=st.one_of(st.floats(min_value=-1.0, max_value=1.0), st.just(0.01)),
    std=st.lists(st.one_of(finite, st.just(math.nan)), min_size=0, max_size=5),
)
def test_config_builders_give_a_problem_or_a_config_error(n, omega, valve, dt, std):
    cfg = fc.Config(
        grid=fc.Grid(n=n, omega_h=omega, omega_k=(-12.0, 12.0)),
        model=fc.TwoLink(preset="adult", knee=fc.Knee(valve=valve)),
        noise=fc.TorqueNoise(torque_std=(0.5, 0.25)),
        initial=fc.Gaussian(mean=(-0.17, 0.7, 3.5, 6.0), std=std),
        time=fc.Time(t_end=0.05, dt=dt),
    )
    try:
        fpgait.check(cfg.to_dict())
    except fpgait.ConfigError as e:
        msg = str(e)
        assert msg and "Traceback" not in msg and "panicked" not in msg
