"""The Monte Carlo's defaults give the right verdict: the weak2 scheme with the automatic
step control on the swing example against a reference at a twentieth of the step, and
clear errors for bad scheme options."""

import json
import pathlib
import subprocess

import fpgait
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SWING = ROOT / "examples" / "swing.toml"


def test_swing_defaults_match_the_fine_reference():
    auto = fpgait.monte_carlo(SWING, paths=20000, seed=0)
    ref = fpgait.monte_carlo(SWING, paths=20000, seed=0, substeps=20)
    a, r = auto.max_knee, ref.max_knee
    print("default", a["probability_outside"], a.get("bias"), "reference dt/20", r["probability_outside"])
    assert abs(a["probability_outside"] - r["probability_outside"]) <= 2 * r["standard_error"]
    assert a["reached"] == r["reached"]
    sc = auto.summary["step_control"]
    assert sc["converged"] and sc["levels"][-1]["accepted"]
    for name, c in sc["levels"][-1]["checks"].items():
        assert c["bias"] + c["bias_se"] <= c["standard_error"] / 3, name
    assert a["bias"] == sc["bias"]["max_knee_outside"]
    assert auto.summary["scheme"] == "weak2" and auto.summary["substeps"] == sc["substeps"]
    # Euler-Maruyama at the config's step alone gives the other verdict.
    em = fpgait.monte_carlo(SWING, paths=20000, seed=0, scheme="em", substeps=1)
    print("EM at dt", em.max_knee["probability_outside"])
    assert em.max_knee["reached"] != r["reached"]


def test_bad_scheme_options_are_refused_clearly(fpgait_bin, tmp_path):
    with pytest.raises(fpgait.ConfigError, match=r'scheme = "rk4": expected one of "em", "weak2"'):
        fpgait.monte_carlo(SWING, paths=10, scheme="rk4")
    with pytest.raises(fpgait.ConfigError, match="substeps = 0"):
        fpgait.monte_carlo(SWING, paths=10, substeps=0)
    r = subprocess.run(
        [fpgait_bin, "mc", str(SWING), "--paths", "10", "--scheme", "rk4", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0 and '`--scheme` = "rk4": expected one of em, weak2' in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x").exists()


def test_fixed_step_and_no_correction_are_recorded(tmp_path):
    mc = fpgait.monte_carlo(SWING, paths=2000, substeps=2, crossing=False, scheme="em", out=tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["method"] == "euler_maruyama" and s["substeps"] == 2 and s["crossing_correction"] is False
    assert "step_control" not in s and "bias" not in s["max_knee"]
    assert mc.to_xarray().attrs["scheme"] == "em"
