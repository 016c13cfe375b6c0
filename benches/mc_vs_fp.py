"""Monte Carlo speed and accuracy per cost, in one run:

1. paths per second of `fpgait.monte_carlo` against a vectorized NumPy Euler–Maruyama
   loop of the same SDE (linear reference oscillator, same dt, same wrapping/reflection
   and histogramming);
2. wall time to reach a given L1 accuracy of the knee marginal at t_end, by FP
   (`high_order` and `paper`) and by MC, against the exact Gaussian marginal.

Run: `make bench` (or `.venv/bin/python benches/mc_vs_fp.py`). Prints Markdown tables.
torchsde and JAX are not dependencies of this project (`make bench` installs JAX when the
package index has it); their rows are skipped with a message when not installed.
"""

from __future__ import annotations

import math
import time

import fpgait
import numpy as np
import xarray  # noqa: F401  (imported up front so no timing includes its import)

K, G = (4.0, 2.25), (0.8, 0.5)
D = np.array([[0.4, 0.1], [0.1, 0.3]])
MEAN = np.array([0.3, -0.2, 0.0, 0.5])
STD = np.array([0.45, 0.4, 0.6, 0.5])
T_END, DT = 0.5, 0.005


def config(n: int, scheme: str, dt: float = DT) -> dict:
    return {
        "grid": {
            "n": [n] * 4,
            "omega_h": [-5.0, 5.0],
            "omega_k": [-5.0, 5.0],
            "theta_h": [-2.5, 2.5],
            "theta_k": [-2.5, 2.5],
        },
        "model": {"kind": "linear", "stiffness": list(K), "damping": list(G)},
        "noise": {"kind": "white", "diffusion": D.tolist()},
        "initial": {"kind": "gaussian", "mean": MEAN.tolist(), "std": STD.tolist()},
        "time": {"t_end": T_END, "dt": dt, "scheme": scheme, "save_every": T_END},
    }


def numpy_em(paths: int, n: int, seed: int = 0) -> np.ndarray:
    """Vectorized Euler–Maruyama with the same boundaries; returns the knee histogram
    density at t_end on the n-cell window grid."""
    rng = np.random.default_rng(seed)
    x = MEAN + STD * rng.standard_normal((paths, 4))
    L = np.linalg.cholesky(2 * D)
    alive = np.ones(paths, bool)
    steps = round(T_END / DT)
    sq = math.sqrt(DT)
    for _ in range(steps):
        z = rng.standard_normal((paths, 2)) @ L.T
        a3 = -K[0] * x[:, 0] - G[0] * x[:, 2]
        a4 = -K[1] * x[:, 1] - G[1] * x[:, 3]
        x[:, 0] += x[:, 2] * DT
        x[:, 1] += x[:, 3] * DT
        x[:, 2] += a3 * DT + sq * z[:, 0]
        x[:, 3] += a4 * DT + sq * z[:, 1]
        for c in (2, 3):
            x[:, c] = np.where(x[:, c] > 5.0, 10.0 - x[:, c], x[:, c])
            x[:, c] = np.where(x[:, c] < -5.0, -10.0 - x[:, c], x[:, c])
        alive &= (np.abs(x[:, 0]) < 2.5) & (np.abs(x[:, 1]) < 2.5)
    h, _ = np.histogram(x[alive, 1], bins=n, range=(-2.5, 2.5))
    return h / (paths * 5.0 / n)


def jax_em(paths: int, n: int, seed: int = 0):
    """The same Euler–Maruyama loop in JAX, the way a performance-minded JAX user writes
    it: float64, the whole ensemble as arrays, `lax.scan` over the steps under `jit`
    (compiled once before timing). Returns `(wall seconds of the run after the compile,
    knee histogram density)`; raises ImportError when JAX is not installed."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    steps = round(T_END / DT)
    sq = math.sqrt(DT)
    chol = jnp.asarray(np.linalg.cholesky(2 * D))

    def reflect(w):
        return jnp.where(w > 5.0, 10.0 - w, jnp.where(w < -5.0, -10.0 - w, w))

    def step(state, key):
        x, alive = state
        z = jax.random.normal(key, (paths, 2), dtype=jnp.float64) @ chol.T
        th = x[:, 0] + x[:, 2] * DT
        tk = x[:, 1] + x[:, 3] * DT
        wh = reflect(x[:, 2] + (-K[0] * x[:, 0] - G[0] * x[:, 2]) * DT + sq * z[:, 0])
        wk = reflect(x[:, 3] + (-K[1] * x[:, 1] - G[1] * x[:, 3]) * DT + sq * z[:, 1])
        alive = alive & (jnp.abs(th) < 2.5) & (jnp.abs(tk) < 2.5)
        return (jnp.stack([th, tk, wh, wk], axis=1), alive), None

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        x0 = jnp.asarray(MEAN) + jnp.asarray(STD) * jax.random.normal(k0, (paths, 4), dtype=jnp.float64)
        (x, alive), _ = jax.lax.scan(step, (x0, jnp.ones(paths, bool)), jax.random.split(k1, steps))
        return x, alive

    run(jax.random.PRNGKey(seed + 1))[0].block_until_ready()  # compile
    t0 = time.perf_counter()
    x, alive = run(jax.random.PRNGKey(seed))
    x = np.asarray(x.block_until_ready())
    wall = time.perf_counter() - t0
    alive = np.asarray(alive)
    h, _ = np.histogram(x[alive, 1], bins=n, range=(-2.5, 2.5))
    return wall, h / (paths * 5.0 / n)


def exact_knee(n: int) -> np.ndarray:
    """Cell averages of the exact Gaussian knee marginal at t_end."""
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1
    A[2, 0], A[2, 2], A[3, 1], A[3, 3] = -K[0], -G[0], -K[1], -G[1]
    DD = np.zeros((4, 4))
    DD[2:, 2:] = D
    m, S = MEAN.copy(), np.diag(STD**2)
    h = 1e-4

    def f(m, S):
        return (A @ m, A @ S + S @ A.T + 2 * DD)

    for _ in range(round(T_END / h)):
        k1 = f(m, S)
        k2 = f(m + h / 2 * k1[0], S + h / 2 * k1[1])
        k3 = f(m + h / 2 * k2[0], S + h / 2 * k2[1])
        k4 = f(m + h * k3[0], S + h * k3[1])
        m = m + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        S = S + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    mu, sd = m[1], math.sqrt(S[1, 1])
    edges = np.linspace(-2.5, 2.5, n + 1)
    cdf = np.array([0.5 * (1 + math.erf((e - mu) / (sd * math.sqrt(2)))) for e in edges])
    return np.diff(cdf) / (5.0 / n)


def l1(a: np.ndarray, b: np.ndarray, n: int) -> float:
    return float(np.abs(a - b).sum() * 5.0 / n)


def main() -> None:
    n_hist = 24
    print("## Monte Carlo paths per second (linear 2-DOF, dt = 5 ms, 100 steps)\n")
    print("| implementation | paths | wall (s) | paths/s | ratio |\n|---|---|---|---|---|")
    paths = 200_000
    # Warm-up: the first call imports the store readers and starts the thread pool.
    fpgait.monte_carlo(config(n_hist, "paper"), paths=1000, seed=1, scheme="em", substeps=1)
    t0 = time.perf_counter()
    mc = fpgait.monte_carlo(config(n_hist, "paper"), paths=paths, seed=1, scheme="em", substeps=1)
    t_rs = time.perf_counter() - t0
    t0 = time.perf_counter()
    numpy_em(paths, n_hist)
    t_np = time.perf_counter() - t0
    print(f"| fpgait (Rust, {mc.summary['threads']} threads) | {paths} | {t_rs:.2f} | {paths / t_rs:.3e} | 1 |")
    print(f"| NumPy vectorized | {paths} | {t_np:.2f} | {paths / t_np:.3e} | {t_np / t_rs:.1f}x slower |")
    # A million paths (10^8 path steps): the engine without and with the crossing
    # correction, against a jitted JAX loop of the same SDE.
    big = 1_000_000
    for crossing in (False, True):
        t0 = time.perf_counter()
        fpgait.monte_carlo(config(n_hist, "paper"), paths=big, seed=1, scheme="em", substeps=1, crossing=crossing)
        t_big = time.perf_counter() - t0
        label = "with" if crossing else "without"
        rate = big * round(T_END / DT) / t_big
        print(
            f"| fpgait, {label} crossing correction | {big} | {t_big:.2f} | {big / t_big:.3e} ({rate:.2e} path-steps/s) | |"
        )
        if not crossing:
            t_rs_big = t_big
    try:
        t_jax, _ = jax_em(big, n_hist)
        rate = big * round(T_END / DT) / t_jax
        print(
            f"| JAX jit + lax.scan, float64 | {big} | {t_jax:.2f} | {big / t_jax:.3e} ({rate:.2e} path-steps/s) "
            f"| fpgait (no crossing correction) {t_jax / t_rs_big:.2f}x faster |"
        )
    except ImportError:
        print("| JAX | not installed here (`pip install jax`): skipped | | | |")
    try:
        import torchsde  # noqa: F401

        print("| torchsde | (not benchmarked in this script yet) | | | |")
    except ImportError:
        print("| torchsde | not installed here: skipped | | | |")

    print("\n## Wall time to an L1 accuracy of the knee marginal at t = 0.5 s (vs exact)\n")
    print("| method | resolution | L1 error | wall (s) |\n|---|---|---|---|")
    for scheme in ("high_order", "paper"):
        for n in (12, 16, 24, 32):
            t0 = time.perf_counter()
            sol = fpgait.solve(config(n, scheme))
            w = time.perf_counter() - t0
            pk = sol.to_xarray()["p_theta_k"].isel(time=-1).values
            print(f"| FP {scheme} | {n}^4 cells | {l1(pk, exact_knee(n), n):.4f} | {w:.2f} |")
    for paths in (10_000, 100_000, 1_000_000):
        t0 = time.perf_counter()
        mc = fpgait.monte_carlo(config(n_hist, "paper"), paths=paths, seed=2, scheme="em", substeps=1)
        w = time.perf_counter() - t0
        pk = mc.to_xarray()["p_theta_k"].isel(time=-1).values
        print(
            f"| MC Euler-Maruyama | {paths} paths, {n_hist} bins | {l1(pk, exact_knee(n_hist), n_hist):.4f} | {w:.2f} |"
        )


if __name__ == "__main__":
    main()
