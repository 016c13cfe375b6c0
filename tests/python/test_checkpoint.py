"""Long solves that survive faults: `fpgait solve` killed with SIGKILL at random
moments and resumed gives bitwise the store of a run that never stopped; SIGTERM stops
it with a checkpoint, a partial store xarray opens and a partial summary, and a resume
finishes it; a checkpoint of another config is refused with the key named."""

import json
import pathlib
import random
import signal
import subprocess
import time

import numpy as np
import pytest
import xarray as xr

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"


def _config(tmp_path, every="3"):
    """The small swing over 0.6 s (120 steps) with the limit state over the swing (two
    barrier solves: 360 steps in all), a checkpoint every `every`."""
    text = DATA.joinpath("small_swing.toml").read_text()
    text = text.replace("t_end = 0.1", "t_end = 0.6").replace("dt = 0.01", "dt = 0.005")
    text += f'definition = "over_swing"\n\n[output]\ncheckpoint_every = {every}\n'
    cfg = tmp_path / "swing.toml"
    cfg.write_text(text)
    return cfg


def _files(store: pathlib.Path) -> dict:
    """Every file of a store, by relative path, as bytes."""
    return {str(p.relative_to(store)): p.read_bytes() for p in sorted(store.rglob("*")) if p.is_file()}


def _summary(out: pathlib.Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    s.pop("timing")
    return s


def _wait_for(path: pathlib.Path, proc, timeout=60.0):
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.005)
    return True


def test_sigkill_at_random_steps_then_resume_is_bitwise(fpgait_bin, tmp_path):
    cfg = _config(tmp_path)
    ref = tmp_path / "ref"
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(ref), "--quiet"], check=True)
    want = _files(ref / "solution.zarr")
    assert not (ref / "checkpoint").exists()
    killed = 0
    for seed in (1, 2, 3):
        rng = random.Random(seed)
        out = tmp_path / f"run{seed}"
        resume = []
        # Up to two kills per seed, each at a random moment after a checkpoint exists.
        for _ in range(2):
            proc = subprocess.Popen([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet", *resume])
            if _wait_for(out / "checkpoint" / "state.safetensors", proc):
                time.sleep(rng.uniform(0.0, 0.3))
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
                killed += 1
            proc.wait()
            resume = ["--resume"] if (out / "checkpoint" / "state.safetensors").exists() else []
            if proc.returncode == 0:
                break
        if resume:
            subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet", "--resume"], check=True)
        assert _files(out / "solution.zarr") == want, f"seed {seed}"
        assert _summary(out) == _summary(ref)
        assert not (out / "checkpoint").exists(), "a finished solve removes its checkpoint"
        assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    assert killed >= 3, "the runs were killed mid-solve"


def test_kill_between_joined_strang_steps_then_resume_is_bitwise(fpgait_bin, tmp_path):
    """`high_order` joins its Strang steps between the saved frames (one every 12 steps
    here), so the checkpoints every 5 steps are mostly taken with the trailing angle
    half step owed: a run killed after one and resumed gives bitwise the store and the
    summary of a run that never stopped."""
    cfg = _config(tmp_path, every="5")
    cfg.write_text(cfg.read_text().replace("dt = 0.005", 'dt = 0.005\nscheme = "high_order"'))
    ref = tmp_path / "ref"
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(ref), "--quiet"], check=True)
    out = tmp_path / "run"
    proc = subprocess.Popen([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet"])
    assert _wait_for(out / "checkpoint" / "state.safetensors", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run was killed mid-solve"
    assert (out / "checkpoint" / "state.safetensors").exists()
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet", "--resume"], check=True)
    assert _files(out / "solution.zarr") == _files(ref / "solution.zarr")
    assert _summary(out) == _summary(ref)


def test_sigterm_stops_cleanly_with_a_partial_store_and_resumes(fpgait_bin, tmp_path):
    cfg = _config(tmp_path, every='"1 h"')  # no checkpoint but the one the stop writes
    ref = tmp_path / "ref"
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(ref), "--quiet"], check=True)
    out = tmp_path / "run"
    proc = subprocess.Popen([fpgait_bin, "solve", str(cfg), "--out", str(out)], stderr=subprocess.PIPE, text=True)
    # Stop it once frames are being written (the store exists inside the checkpoint).
    assert _wait_for(out / "checkpoint" / "solution.zarr" / "p_theta_k", proc)
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM at step" in err and f"--out {out} --resume" in err
    assert "Traceback" not in err and "panicked" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and 0 < s["step"] < s["total_steps"] == 360
    assert s["resume"].endswith(f"--out {out} --resume")
    ds = xr.open_zarr(out / "solution.zarr")
    assert ds.attrs["partial"]["step"] == s["step"]
    k = ds["p_theta_k"].values
    done = s["frames_written"]
    assert np.isfinite(k[:done]).all() and (done == k.shape[0] or np.isnan(k[done:]).all())
    ref_k = xr.open_zarr(ref / "solution.zarr")["p_theta_k"].values
    assert np.array_equal(k[:done], ref_k[:done])
    ds.close()
    # A fresh run without --resume refuses to throw the checkpoint away.
    r = subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 1 and "add --resume" in r.stderr
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet", "--resume"], check=True)
    assert _files(out / "solution.zarr") == _files(ref / "solution.zarr")
    assert "partial" not in xr.open_zarr(out / "solution.zarr").attrs


def _stopped_run(fpgait_bin, cfg, out):
    """`fpgait solve` stopped by SIGTERM once its first checkpoint exists."""
    proc = subprocess.Popen([fpgait_bin, "solve", str(cfg), "--out", str(out), "--quiet"])
    assert _wait_for(out / "checkpoint" / "state.safetensors", proc)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)


def test_resume_refuses_another_config_and_a_missing_checkpoint(fpgait_bin, tmp_path):
    cfg = _config(tmp_path)
    out = tmp_path / "run"
    _stopped_run(fpgait_bin, cfg, out)
    other = tmp_path / "other.toml"
    other.write_text(cfg.read_text().replace("valve = 0.5", "valve = 0.75"))
    r = subprocess.run([fpgait_bin, "solve", str(other), "--out", str(out), "--resume"], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "another config" in r.stderr and "`model.knee.valve` differs: 0.5 in the checkpoint, 0.75 now" in r.stderr
    # Changing how often checkpoints are written is allowed.
    again = tmp_path / "again.toml"
    again.write_text(cfg.read_text().replace("checkpoint_every = 3", 'checkpoint_every = "10 min"'))
    subprocess.run([fpgait_bin, "solve", str(again), "--out", str(out), "--quiet", "--resume"], check=True)
    r = subprocess.run(
        [fpgait_bin, "solve", str(cfg), "--out", str(tmp_path / "none"), "--resume"], capture_output=True, text=True
    )
    assert r.returncode == 1 and "no checkpoint in" in r.stderr and "run without --resume" in r.stderr


@pytest.mark.parametrize(
    "value, expect",
    [("0", "at least 1 step"), ('"10 parsecs"', '"10 parsecs": expected a number of steps'), ("true", "a wall time")],
)
def test_bad_checkpoint_every_is_refused_with_the_key(fpgait_bin, tmp_path, value, expect):
    cfg = _config(tmp_path, every=value)
    r = subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode != 0 and "checkpoint_every" in r.stderr and expect in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_the_checkpoint_is_a_safetensors_file_numpy_reads(fpgait_bin, tmp_path):
    from safetensors.numpy import load_file

    cfg = _config(tmp_path)
    out = tmp_path / "run"
    _stopped_run(fpgait_bin, cfg, out)
    t = load_file(out / "checkpoint" / "state.safetensors")
    assert t["p"].dtype == np.float64 and t["p"].size == 16 * 16 * 10 * 10
    assert t["progress"].dtype == np.uint8 and t["progress"].size > 0
    # The stop happened inside the solve: the density is a normalizable, finite state.
    assert np.isfinite(t["p"]).all() and t["p"].sum() > 0
