"""The backward Kolmogorov risk from the binary and from Python, its store and figure;
the over-the-swing limit state and maximum-knee distribution of a solve."""

import json
import pathlib
import subprocess

import fpgait
import numpy as np
import xarray as xr

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"
CFG = DATA / "sweep_swing.toml"


def test_cli_and_python_risk_agree_and_the_store_opens(fpgait_bin, tmp_path):
    out = tmp_path / "cli"
    r = subprocess.run(
        [
            fpgait_bin,
            "risk",
            str(CFG),
            "--out",
            str(out),
            "--cells",
            "8,20,8,12",
            "--hip",
            "-0.17,3.5",
            "--hip=0.0,2.0",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "backward Kolmogorov on" in r.stderr
    ds = xr.open_zarr(out / "risk.zarr")
    assert ds["risk"].dims == ("theta_h", "theta_k", "omega_h", "omega_k")
    assert ds["risk_toe_off"].dims == ("hip_state", "theta_k", "omega_k") and ds.sizes["hip_state"] == 2
    # Each map is the 4D risk at its hip cell.
    for k in range(2):
        sel = ds["risk"].sel(theta_h=float(ds["hip_theta_h"][k]), omega_h=float(ds["hip_omega_h"][k]))
        assert np.array_equal(ds["risk_toe_off"][k].values, sel.values)
    rep = json.loads((out / "risk.json").read_text())
    # The knee axis ends at the band's upper edge, on a cell face.
    d = float(ds["theta_k"][1] - ds["theta_k"][0])
    assert abs(float(ds["theta_k"][-1]) + d / 2 - np.radians(65.0)) < 1e-12
    py = fpgait.risk(CFG, cells=[8, 20, 8, 12], hips=[(-0.17, 3.5), (0.0, 2.0)], threads=1)
    assert np.array_equal(py.to_xarray()["risk"].values, ds["risk"].values)
    assert py.report["probability_outside"] == rep["probability_outside"]
    figs = fpgait.report(out, formats=("png",))["figures"]
    assert [pathlib.Path(f).name for f in figs] == ["risky_toe_off_states_0.png", "risky_toe_off_states_1.png"]
    import matplotlib.image as mpimg

    img = mpimg.imread(figs[0])
    assert img.std() > 0.05


def test_risk_refuses_bad_input_with_one_line(fpgait_bin, tmp_path):
    r = subprocess.run(
        [fpgait_bin, "risk", str(CFG), "--out", str(tmp_path), "--cells", "8,8"], capture_output=True, text=True
    )
    assert r.returncode == 1 and "`--cells`" in r.stderr and "four" in r.stderr
    r = subprocess.run(
        [fpgait_bin, "risk", str(CFG), "--out", str(tmp_path), "--hip", "0.1"], capture_output=True, text=True
    )
    assert r.returncode == 1 and "`--hip`" in r.stderr and "THETA_H,OMEGA_H" in r.stderr
    cfg = tmp_path / "no_ls.toml"
    cfg.write_text(CFG.read_text().split("[analysis.limit_state]")[0])
    r = subprocess.run([fpgait_bin, "risk", str(cfg), "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 1 and "analysis.limit_state" in r.stderr and "Traceback" not in r.stderr


def test_over_swing_limit_state_and_max_knee_distribution_of_a_solve(tmp_path):
    text = CFG.read_text() + "\n[analysis.first_passage]\nlevels_deg = [40.0, 45.0, 55.0, 65.0]\n"
    s = fpgait.solve(text, threads=1).summary
    ov, fp = s["limit_state"]["over_swing"], s["first_passage"]
    assert ov["definition"] == "over_swing" and s["limit_state"]["definition"] == "at_peak_median"
    assert fp["levels_deg"] == [40.0, 45.0, 55.0, 65.0]
    # A CDF: increasing; the over-swing probability is made of the band-edge solves.
    assert all(a <= b for a, b in zip(fp["cdf"], fp["cdf"][1:]))
    p = dict(zip(fp["levels_deg"], fp["p_exceed"]))
    assert ov["p_above"] == p[65.0] and abs(ov["p_below"] - (1 - p[45.0])) < 1e-15
    from fpgait.report import verdict_line

    assert "over the swing" in verdict_line(s)
    # A level the knee axis cannot hold is refused by name.
    bad = CFG.read_text() + "\n[analysis.first_passage]\nlevels_deg = [-80.0]\n"
    try:
        fpgait.solve(bad, threads=1)
    except fpgait.FpError as e:
        assert "analysis.first_passage.levels_deg" in str(e)
    else:
        raise AssertionError("a level below the knee domain was accepted")
