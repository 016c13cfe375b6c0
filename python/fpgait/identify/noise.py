"""The noise of an identified swing leg: white or coloured, its intensity and correlation
time, by the exact Gaussian likelihood of the drift residuals (docs/identification.md,
"Noise").

Model. The velocity noise is a force ``f`` with ``d omega = (a(x) + f) dt``:

* white: ``E f(t) f(t+s) = 2 D delta(s)`` (the Fokker–Planck model);
* coloured: ``E f(t) f(t+s) = (D / tau_c) exp(-|s| / tau_c)``, an Ornstein–Uhlenbeck
  force (what ``noise.kind = "colored"`` simulates); its integral is the same ``2 D``, so
  ``D`` is one intensity for both and white is the limit ``tau_c -> 0``.

Residuals, per joint, on each swing of the telemetry (``h`` the sampling interval):

* with recorded rates (gyroscopes), ``r_n = (omega_{n+1} - omega_{n-1}) / (2 h) - a(x_n)``:
  the force averaged by a box of width ``2 h``, plus the rate sensor's noise ``e``
  differenced, ``(e_{n+1} - e_{n-1}) / (2 h)``;
* with angles only, ``r_n = (theta_{n+1} - 2 theta_n + theta_{n-1}) / h^2 - a(x_n)``: the
  force averaged by the tent ``(h - |s|) / h^2`` (exact for ``theta'' = a + f``), plus the
  angle sensor's noise ``e`` twice differenced. No smoothed velocity enters the noise
  term, so the differentiator does not bias the intensity (it only enters ``a(x_n)``).

Both kernels are centred on ``t_n``, where the drift is evaluated: the drift's change
across the interval, ``J (omega(s) - omega_n)``, is odd about ``t_n`` to first order and
averages out (a one-sided ``(omega_{n+1} - omega_n) / h`` keeps it, and with a stiff knee
valve, ``|J| h ~ 0.3``, loses a quarter of the intensity).

Both residual series are stationary Gaussian with a closed-form autocovariance in
``(D, tau_c, s)`` (``s`` the sensor's noise std, estimated): the force part is
``int R_K(u) C_f(k h + u) du`` with ``R_K`` the kernel's autocorrelation (by quadrature
on the lags where kernels overlap, in closed form beyond, where the OU covariance
factorizes), the sensor part ``(1/2, 0, -1/4) s^2 / h^2`` (rates) or
``(6, -4, 1) s^2 / h^4`` (angles). The log-likelihood of each stride's series is evaluated exactly (Toeplitz
covariance, Cholesky) and summed over strides; the parameters are found by Nelder–Mead on
their logarithms (Nelder–Mead). Coloured vs white is a likelihood-ratio test: ``tau_c = 0`` is on the
boundary, so ``2 (l_c - l_w)`` is asymptotically ``1/2 chi2_0 + 1/2 chi2_1`` (S. G. Self,
K.-Y. Liang, J. Am. Stat. Assoc. 82 (1987) 605–610). The intensity is an average over
the swing (the two-link ``D`` varies with the knee angle); the trainer applies it as a
per-joint gain on the network's state-dependent diffusion.

Limits (stated, not hidden): the drift is fitted first, by the white one-step
likelihood, and held fixed here (a two-step estimator); model error of the drift that is
smooth in time shows up as coloured noise.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .whiteness import chi2_sf

#: Quadrature points per sampling interval for the overlapping-kernel lags.
_QUAD = 400
#: Nelder–Mead on the log-parameters (robust on these few-parameter, badly scaled
#: likelihoods where a finite-difference quasi-Newton stalls): 1e-4 in log-parameters.
_NM = {"xatol": 1e-4, "fatol": 1e-3, "maxiter": 800}


def _kernel(source: str, h: float) -> tuple[np.ndarray, float, int]:
    """Samples of the averaging kernel on a midpoint grid, the grid step, and the number
    of lags on which two kernels overlap."""
    m = 2 * _QUAD
    u = (np.arange(m) + 0.5) / m * 2 * h - h
    if source == "rates":
        return np.full(m, 0.5 / h), 2 * h / m, 2
    if source == "angles":
        return (h - np.abs(u)) / h**2, 2 * h / m, 2
    raise ValueError(f"source = {source!r}: expected 'rates' or 'angles'")


def force_acov(source: str, h: float, lags: int, tau: float | None) -> np.ndarray:
    """Autocovariance ``k = 0 .. lags - 1`` of the kernel-averaged force of unit intensity
    (``D = 1``): white when ``tau`` is None, else OU with correlation time ``tau``."""
    out = np.zeros(lags)
    if tau is None:
        white = {"rates": [1.0 / h, 0.5 / h], "angles": [4.0 / (3.0 * h), 1.0 / (3.0 * h)]}[source]
        out[: min(lags, len(white))] = white[:lags]
        return out
    k, du, overlap = _kernel(source, h)
    r = np.correlate(k, k, mode="full") * du  # R_K on offsets (j - (m - 1)) du
    m = len(k)
    off = (np.arange(2 * m - 1) - (m - 1)) * du
    for lag in range(min(lags, overlap)):
        out[lag] = np.sum(r * np.exp(-np.abs(lag * h + off) / tau)) * du / tau
    if lags > overlap:
        q = -math.expm1(-h / tau)  # 1 - exp(-h / tau)
        lag = np.arange(overlap, lags)
        if source == "rates":
            q2 = -math.expm1(-2 * h / tau)
            out[overlap:] = (tau / (2 * h)) ** 2 * q2**2 * np.exp((2 - lag) * h / tau) / tau
        else:
            out[overlap:] = (tau / h) ** 4 * q**4 * np.exp((2 - lag) * h / tau) / tau
    return out


def sensor_acov(source: str, h: float, lags: int) -> np.ndarray:
    """Autocovariance of the differenced sensor noise of unit variance."""
    base = {"rates": np.array([0.5, 0.0, -0.25]) / h**2, "angles": np.array([6.0, -4.0, 1.0]) / h**4}[source]
    out = np.zeros(lags)
    out[: min(lags, len(base))] = base[:lags]
    return out


def residual_series(model, tel, strides, source: str) -> tuple[list[np.ndarray], float]:
    """Per-stride residuals ``(m, 2)`` (hip, knee) of ``model.accel`` (torch) on the swing
    of ``strides``, and the sampling interval; see the module doc for the two sources."""
    import torch

    out = []
    hs = []
    for s in strides:
        idx = np.flatnonzero(tel.stride == s)
        if len(idx) < 6:
            continue
        t = tel.time[idx]
        h = float(np.median(np.diff(t)))
        if np.max(np.abs(np.diff(t) - h)) > 0.01 * h:
            continue  # the residual model needs uniform sampling within a stride
        x = torch.as_tensor(tel.states[idx])
        u = torch.as_tensor(tel.valve[idx])
        with torch.no_grad():
            a = model.accel(x, u).numpy()
        if source == "rates":
            w = tel.states[idx, 2:]
            r = (w[2:] - w[:-2]) / (2 * h) - a[1:-1]
        else:
            th = tel.states[idx, :2]
            r = (th[2:] - 2 * th[1:-1] + th[:-2]) / h**2 - a[1:-1]
        out.append(r)
        hs.append(h)
    if not out:
        raise ValueError("no stride with at least 6 uniformly sampled swing samples")
    h = float(np.median(hs))
    return out, h


def _loglik(series: list[np.ndarray], acov: np.ndarray) -> float:
    """Exact Gaussian log-likelihood of zero-mean series under one Toeplitz covariance,
    strides of equal length stacked for one batched Cholesky."""
    from scipy.linalg import toeplitz

    total = 0.0
    by_len: dict[int, list[np.ndarray]] = {}
    for r in series:
        by_len.setdefault(len(r), []).append(r)
    for m, rs in by_len.items():
        cov = toeplitz(acov[:m])
        try:
            c = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return -math.inf
        y = np.stack(rs, axis=1)  # (m, count)
        z = np.linalg.solve(c, y)
        logdet = 2.0 * np.sum(np.log(np.diag(c)))
        total += -0.5 * (np.sum(z * z) + y.shape[1] * (logdet + m * math.log(2 * math.pi)))
    return total


@dataclass
class JointFit:
    """One joint's fit: intensity ``D`` (rad^2/s^3), correlation time (s; None = white),
    the sensor noise std (rad or rad/s), and the log-likelihood."""

    diffusion: float
    tau_c: float | None
    sensor_std: float
    loglik: float


def _fit(series, source: str, h: float, colored: bool, start: JointFit | None = None) -> JointFit:
    from scipy.optimize import minimize

    lags = max(len(r) for r in series)
    fa_w = force_acov(source, h, lags, None)
    sa = sensor_acov(source, h, lags)
    # Start: the intensity from the long-run variance (the sensor part sums to zero over
    # all lags), the sensor noise from the lag-0 excess.
    y = np.concatenate(series)
    var = float(np.var(y))
    if start is None:
        d0 = max(var * h / 4.0, 1e-8)
        s0 = math.sqrt(max(var - 2 * d0 * fa_w[0], 0.05 * var) / sa[0])
        start = JointFit(d0, None, s0, math.nan)

    def unpack(p):
        return math.exp(p[0]), math.exp(p[1]), (math.exp(p[2]) if colored else None)

    def nll(p):
        d, s, tau = unpack(p)
        fa = fa_w if tau is None else force_acov(source, h, lags, tau)
        ll = _loglik(series, d * fa + s * s * sa)
        return -ll if math.isfinite(ll) else 1e300

    p0 = [math.log(start.diffusion), math.log(start.sensor_std)]
    bounds = [(math.log(start.diffusion) - 12, math.log(start.diffusion) + 12), (-30.0, 5.0)]
    if colored:
        p0.append(math.log(start.tau_c if start.tau_c else 2.0 * h))
        bounds.append((math.log(h / 5.0), math.log(2.0)))
    res = minimize(nll, p0, method="Nelder-Mead", bounds=bounds, options=_NM)
    d, s, tau = unpack(res.x)
    return JointFit(d, tau, s, -float(res.fun))


@dataclass
class NoiseFit:
    """White and coloured fits of both joints, the test between them, and the choice."""

    source: str
    dt: float
    samples: int
    strides: int
    white: dict
    colored: dict
    likelihood_ratio: float
    p_value: float
    kind: str
    tau_c: float | None
    diffusion: list
    verdict: str

    def to_dict(self) -> dict:
        return asdict(self)


def fit_noise(series: list[np.ndarray], source: str, h: float, *, alpha: float = 0.01) -> NoiseFit:
    """Fit white and coloured noise (one ``tau_c`` shared by both joints) to residual
    ``series`` (from :func:`residual_series`) and choose by the likelihood-ratio test at
    level ``alpha``; coloured also needs ``tau_c >= h / 2`` (shorter correlation is not
    resolved by the sampling and is white for the solver)."""
    from scipy.optimize import minimize

    mean = np.mean(np.concatenate(series), axis=0)
    per = [[r[:, j] - mean[j] for r in series] for j in range(2)]
    white = [_fit(per[j], source, h, False) for j in range(2)]
    col1 = [_fit(per[j], source, h, True, white[j]) for j in range(2)]
    # One tau_c for both joints (the solver has one): profile it over the two joints.
    lags = max(len(r) for r in series)
    sa = sensor_acov(source, h, lags)

    def joint_nll(p):
        tau = math.exp(p[4])
        fa = force_acov(source, h, lags, tau)
        ll = sum(_loglik(per[j], math.exp(p[j]) * fa + math.exp(2 * p[2 + j]) * sa) for j in range(2))
        return -ll if math.isfinite(ll) else 1e300

    tau0 = math.exp(np.mean([math.log(c.tau_c) for c in col1]))
    p0 = [math.log(c.diffusion) for c in col1] + [math.log(c.sensor_std) for c in col1] + [math.log(tau0)]
    bounds = [(v - 8, v + 8) for v in p0[:4]] + [(math.log(h / 5.0), math.log(2.0))]
    res = minimize(joint_nll, p0, method="Nelder-Mead", bounds=bounds, options={**_NM, "maxiter": 1500})
    dc = [math.exp(res.x[0]), math.exp(res.x[1])]
    sc = [math.exp(res.x[2]), math.exp(res.x[3])]
    tau = math.exp(res.x[4])
    ll_c = -float(res.fun)
    ll_w = white[0].loglik + white[1].loglik
    lr = max(0.0, 2.0 * (ll_c - ll_w))
    p = 0.5 * chi2_sf(lr, 1) if lr > 0 else 1.0
    colored = p < alpha and tau >= 0.5 * h
    unit = "rad" if source == "angles" else "rad/s"
    if colored:
        verdict = (
            f"coloured noise: tau_c = {tau * 1e3:.1f} ms, likelihood ratio {lr:.1f} over white (p = {p:.1e}); "
            f'the solve config uses noise.kind = "colored"'
        )
    else:
        why = f"p = {p:.2g}" if p >= alpha else f"tau_c = {tau * 1e3:.2g} ms is below half the sampling interval"
        verdict = f"white noise is adequate ({why}): the solve config uses noise.kind = \"white\""
    n = sum(len(r) for r in series)
    return NoiseFit(
        source=source,
        dt=h,
        samples=int(n),
        strides=len(series),
        white={
            "loglik": ll_w,
            "diffusion": [w.diffusion for w in white],
            "sensor_std": [w.sensor_std for w in white],
            "sensor_unit": unit,
        },
        colored={
            "loglik": ll_c,
            "diffusion": dc,
            "tau_c": tau,
            "sensor_std": sc,
            "sensor_unit": unit,
            "per_joint_tau_c": [c.tau_c for c in col1],
        },
        likelihood_ratio=lr,
        p_value=p,
        kind="colored" if colored else "white",
        tau_c=tau if colored else None,
        diffusion=dc if colored else [w.diffusion for w in white],
        verdict=verdict,
    )



def velocity_error_std(tel, strides, sensor_std, window_s: float = 0.05) -> list[float]:
    """Standard deviation of the error of differentiated (Savitzky–Golay) rates, per joint,
    on the swing of ``strides``: from the difference to the central difference
    ``(theta_{n+1} - theta_{n-1}) / (2 h)`` (unbiased to ``O(h^2)``, with sensor noise
    variance ``s^2 / (2 h^2)``), ``var(e_SG) = var(w_SG - w_cd) - s^2 / (2 h^2) +
    2 s^2 sum_k c_k d_k`` with ``c`` the differentiator's and ``d`` the central
    difference's weights (their shared sensor noise). ``sensor_std``: the angles' noise
    (rad, from :func:`fit_noise`)."""
    from scipy.signal import savgol_coeffs

    out = []
    for j in range(2):
        diffs = []
        h = None
        for s in strides:
            idx = np.flatnonzero(tel.stride == s)
            if len(idx) < 3:
                continue
            h = float(np.median(np.diff(tel.time[idx])))
            th = tel.states[idx, j]
            cd = (th[2:] - th[:-2]) / (2 * h)
            diffs.append(tel.states[idx[1:-1], 2 + j] - cd)
        if h is None:
            raise ValueError("no stride with at least 3 swing samples")
        win = max(5, int(round(window_s / h)) | 1)
        c = savgol_coeffs(win, 3, deriv=1, delta=h, use="dot")
        mid = win // 2
        shared = (c[mid + 1] - c[mid - 1]) / (2 * h)
        s2 = float(sensor_std[j]) ** 2
        v = float(np.var(np.concatenate(diffs))) - s2 / (2 * h * h) + 2 * s2 * shared
        out.append(math.sqrt(max(v, 0.0)))
    return out
