"""C3D in: files written here by the reader library itself (ezc3d), read back through
fpgait's reader: angles and events identical, the pelvis tilt turned into the thigh
angle, both sides as trials, and clear errors for files without what fpgait needs."""

import numpy as np
import pytest

ezc3d = pytest.importorskip("ezc3d")

from fpgait.identify import telemetry  # noqa: E402
from fpgait.identify.c3d import read_c3d  # noqa: E402

RATE = 100.0


def _gait_angles(n_frames, rate=RATE, phase=0.0):
    """Plug-in-Gait-like sagittal angles (deg): hip, knee with a swing peak, pelvis tilt."""
    t = np.arange(n_frames) / rate
    ph = (t / 1.1 + phase) % 1.0
    hip = 20 * np.sin(2 * np.pi * ph) + 10
    knee = 15 * np.exp(-(((ph - 0.15) / 0.06) ** 2)) + 60 * np.exp(-(((ph - 0.72) / 0.09) ** 2)) + 3
    pelvis = 10 + 2 * np.sin(4 * np.pi * ph)
    return t, hip, knee, pelvis


def write_c3d(path, *, labels=None, rate=RATE, n_frames=440, events=True, first_frame=0, prefix=""):
    """A C3D file with {L,R}{Hip,Knee,Pelvis}Angles (X = sagittal) and Foot Off / Foot
    Strike events of both feet at the swing of each 1.1 s stride; returns the angles."""
    c = ezc3d.c3d()
    sides = {"L": 0.0, "R": 0.5}
    names, data, truth = [], [], {}
    for s, phase in sides.items():
        t, hip, knee, pelvis = _gait_angles(n_frames, rate, phase)
        for what, v in (("Hip", hip), ("Knee", knee), ("Pelvis", pelvis)):
            names.append(f"{prefix}{s}{what}Angles")
            xyz = np.zeros((4, n_frames))
            xyz[0] = v
            xyz[1] = 1.0  # frontal, transverse: not read
            xyz[3] = 1.0
            data.append(xyz)
            truth[f"{s}{what}"] = v
    if labels is not None:
        names = labels(names)
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([rate])
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c["data"]["points"] = np.stack(data, axis=1)
    c["header"]["points"]["first_frame"] = first_frame
    ev = []
    if events:
        for s, phase in sides.items():
            ctx = "Left" if s == "L" else "Right"
            for k in range(5):
                # Foot off at phase 0.60 and strike at 0.88 of each stride (in this trace's phase).
                for lab, p in (("Foot Off", 0.60), ("Foot Strike", 0.88)):
                    tt = ((k + p - phase) % 5) * 1.1
                    frame = round(tt * rate)
                    if 2 <= frame < n_frames - 2:
                        ev.append((lab, ctx, (first_frame + frame) / rate))
        for lab, ctx, tt in ev:
            c.add_event([0.0, tt], context=ctx, label=lab)
    c.write(str(path))
    return truth, ev


def test_c3d_round_trip_angles_events_and_pelvis(tmp_path):
    p = tmp_path / "walk.c3d"
    truth, ev = write_c3d(p, prefix="Subject01:")
    raw = ezc3d.c3d(str(p))
    assert raw["parameters"]["POINT"]["LABELS"]["value"][0].startswith("Subject01:")
    tel = read_c3d(p)
    assert tel.metadata["source"] == "c3d" and len(tel.metadata["trials"]) == 2
    for k, side in enumerate(("L", "R")):
        sel = tel.trial == k
        # The angles come back identical (C3D stores float32): the knee as is, the thigh
        # from the vertical as hip flexion minus the pelvic tilt.
        np.testing.assert_allclose(np.degrees(tel.theta_k[sel]), truth[f"{side}Knee"], rtol=0, atol=2e-5)
        np.testing.assert_allclose(
            np.degrees(tel.theta_h[sel]), truth[f"{side}Hip"] - truth[f"{side}Pelvis"], rtol=0, atol=2e-5
        )
        assert "PelvisAngles" in tel.metadata["trials"][k]["thigh_angle"]
        # Every swing starts at a Foot Off frame and ends just before the next Foot Strike.
        ctx = "Left" if side == "L" else "Right"
        offs = sorted(round(t * RATE) for lab, c, t in ev if c == ctx and lab == "Foot Off")
        strikes = sorted(round(t * RATE) for lab, c, t in ev if c == ctx and lab == "Foot Strike")
        idx = np.flatnonzero(sel)
        starts = [int(seg[0] - idx[0]) for seg in tel.segments() if tel.trial[seg[0]] == k]
        ends = [int(seg[-1] - idx[0]) for seg in tel.segments() if tel.trial[seg[0]] == k]
        assert starts == [f for f in offs if any(s > f for s in strikes)]
        assert all(e + 1 in strikes for e in ends)
    assert tel.velocity_source == "savgol"
    # Reading through read_telemetry, and a list of files as one telemetry.
    q = tmp_path / "walk2.c3d"
    write_c3d(q)
    both = telemetry.read_telemetry([p, q], sides=("left",))
    assert int(both.trial.max()) == 1 and len(both.segments()) == 2 * len(
        [s for s in tel.segments() if tel.trial[s[0]] == 0]
    )


def test_c3d_without_pelvis_and_with_a_first_frame_offset(tmp_path):
    p = tmp_path / "nopelvis.c3d"
    truth, ev = write_c3d(
        p, labels=lambda names: [n.replace("PelvisAngles", "PelvisTilt_unused") for n in names], first_frame=120
    )
    tel = read_c3d(p, sides=("right",))
    np.testing.assert_allclose(np.degrees(tel.theta_h), truth["RHip"], rtol=0, atol=2e-5)
    assert "pelvis taken as upright" in tel.metadata["trials"][0]["thigh_angle"]
    # Event times count from the recording's first frame: the swings land on the same frames.
    offs = sorted(round(t * RATE) - 120 for lab, c, t in ev if c == "Right" and lab == "Foot Off")
    assert [int(s[0]) for s in tel.segments()][0] in offs


def test_bad_c3d_gets_a_clear_error(tmp_path):
    err = telemetry.TelemetryError
    p = tmp_path / "nolabels.c3d"
    write_c3d(p, labels=lambda names: [f"Marker{i}" for i in range(len(names))])
    with pytest.raises(err) as e:
        read_c3d(p)
    msg = str(e.value)
    assert str(p) in msg and "no point `LHipAngles`" in msg and "angle outputs in the file: none" in msg
    p = tmp_path / "noevents.c3d"
    write_c3d(p, events=False)
    with pytest.raises(err, match=r"noevents\.c3d: no EVENT group"):
        read_c3d(p)
    p = tmp_path / "slow.c3d"
    write_c3d(p, rate=20.0, n_frames=88)
    with pytest.raises(err, match=r"slow\.c3d: POINT:RATE = 20 Hz: expected the point rate in Hz, at least 50"):
        read_c3d(p)
    with pytest.raises(err, match="no such file"):
        read_c3d(tmp_path / "missing.c3d")
    bad = tmp_path / "text.c3d"
    bad.write_text("not a c3d file\n")
    with pytest.raises(err, match=r"text\.c3d: not a readable C3D file"):
        read_c3d(bad)
    with pytest.raises(err, match="sides"):
        read_c3d(tmp_path / "walk.c3d", sides=("middle",))


def test_telemetry_check_reads_c3d_and_the_lab_config_is_valid(tmp_path):
    import json
    import pathlib
    import subprocess
    import sys

    from fpgait.identify.train import load_train_config

    p = tmp_path / "walk01.c3d"
    write_c3d(p)
    r = subprocess.run(
        [sys.executable, "-m", "fpgait.cli", "telemetry", "check", str(p)], capture_output=True, text=True, check=True
    )
    got = json.loads(r.stdout)
    assert got["trials"] == 2 and got["strides"] >= 4 and got["velocity_source"] == "savgol"
    root = pathlib.Path(__file__).resolve().parents[2]
    cfg = load_train_config(root / "examples" / "train_lab.toml")
    assert "speed" not in cfg["solve"] and cfg["data"]["telemetry"].endswith(".c3d")
