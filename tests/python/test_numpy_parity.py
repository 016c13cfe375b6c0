"""The NumPy reference of the benchmark (benches/numpy_scheme.py) implements the same
scheme as fp-core: a few Lie steps agree with `fpgait solve` to round-off-level
differences (the only deliberate difference is the periodic image used for the initial
Gaussian's tails, ~1e-11 of the peak here)."""

import importlib.util
import subprocess

import numpy as np
import xarray as xr
from conftest import ROOT

CONFIG = """
[grid]
n = [{n}, {n}, {n}, {n}]
omega_h = [-5.0, 5.0]
omega_k = [-5.0, 5.0]
[model]
kind = "linear"
stiffness = [4.0, 2.25]
damping = [0.8, 0.5]
[noise]
diffusion = [[0.4, 0.1], [0.1, 0.3]]
[initial]
mean = [0.3, -0.2, 0.0, 0.5]
std = [0.45, 0.4, 0.6, 0.5]
[time]
t_end = 0.03
dt = 0.01
save_every = 0.03
[output]
full_density = true
"""


def load_reference():
    spec = importlib.util.spec_from_file_location("numpy_scheme", ROOT / "benches" / "numpy_scheme.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_numpy_reference_matches_rust(fpgait_bin, tmp_path):
    n = 12
    cfg = tmp_path / "parity.toml"
    cfg.write_text(CONFIG.format(n=n))
    subprocess.run([fpgait_bin, "solve", str(cfg), "--out", str(tmp_path / "out"), "--quiet"], check=True)
    rust = xr.open_zarr(tmp_path / "out" / "solution.zarr")["p"].values[-1]
    ref = load_reference()
    s = ref.Scheme(n, 0.01)
    p = s.initial((0.3, -0.2, 0.0, 0.5), (0.45, 0.4, 0.6, 0.5))
    for _ in range(3):
        p = s.step(p)
    p = s.density(p)
    peak = np.abs(rust).max()
    assert np.abs(p - rust).max() <= 1e-9 * peak
