"""Residual whiteness (paper §4): is the white-noise Fokker–Planck model adequate, or
does the noise have memory that calls for the telegraph (coloured-noise) model?

Given residuals `r_n` (what is left of the velocity increments after the identified
drift is subtracted, sampled every `dt`), this module computes

* the sample autocorrelation `rho_k` (mean removed, biased estimator);
* the Ljung–Box statistic `Q = n (n + 2) sum_{k=1}^{h} rho_k^2 / (n - k)`, chi-squared with
  `h` degrees of freedom under whiteness (G. M. Ljung, G. E. P. Box, Biometrika 65 (1978)
  297–303);
* a spectral distance to white noise: Bartlett's cumulative-periodogram statistic
  `D = max_k |C_k - k/m|` with its Kolmogorov–Smirnov p-value (M. S. Bartlett, 1955;
  Brockwell & Davis, *Time Series: Theory and Methods*, 1991, §10.2);
* a fit of the exponential autocorrelation of Ornstein–Uhlenbeck (coloured) noise,
  `C(tau) = (D / tau_c) exp(-|tau| / tau_c)`, by least squares on `ln rho_k` over the
  lags where `rho_k` is clearly positive;

and a verdict: white (use `noise.kind = "white"`) or coloured with the fitted `tau_c`
(use `noise.kind = "colored"`, `noise.tau_c`). Only NumPy is needed; the chi-squared
tail is the regularized incomplete gamma function, computed here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def autocorrelation(x, max_lag: int) -> np.ndarray:
    """`rho_0 .. rho_max_lag` of a 1D series (mean removed, normalized by `n c_0`)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"residuals must be a 1D series, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise ValueError(f"residuals contain a non-finite value at index {bad}")
    n = x.size
    if max_lag < 1 or max_lag >= n:
        raise ValueError(f"max_lag = {max_lag}: expected 1 <= max_lag < len(residuals) = {n}")
    y = x - x.mean()
    c0 = float(y @ y)
    if c0 == 0.0:
        raise ValueError("residuals are constant: autocorrelation undefined")
    # FFT-based, zero-padded to avoid circular wrap.
    f = np.fft.rfft(y, 2 * n)
    acov = np.fft.irfft(f * np.conj(f), 2 * n)[: max_lag + 1]
    return acov / c0


def _gammaincc(a: float, x: float) -> float:
    """Regularized upper incomplete gamma `Q(a, x)` (series for x < a + 1, Lentz's
    continued fraction otherwise; Numerical Recipes §6.2)."""
    if x <= 0.0:
        return 1.0
    gln = math.lgamma(a)
    if x < a + 1.0:
        term = 1.0 / a
        s = term
        ap = a
        for _ in range(10_000):
            ap += 1.0
            term *= x / ap
            s += term
            if abs(term) < abs(s) * 1e-16:
                break
        return max(0.0, 1.0 - s * math.exp(-x + a * math.log(x) - gln))
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return math.exp(-x + a * math.log(x) - gln) * h


def chi2_sf(q: float, dof: int) -> float:
    """`P(chi2_dof > q)`."""
    return _gammaincc(0.5 * dof, 0.5 * q)


def ljung_box(x, lags: int) -> tuple[float, float]:
    """Ljung–Box `(Q, p-value)` over lags `1..lags`."""
    n = np.asarray(x).size
    rho = autocorrelation(x, lags)[1:]
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - k)))
    return q, chi2_sf(q, lags)


def cumulative_periodogram_test(x) -> tuple[float, float]:
    """Bartlett's statistic `D` (max deviation of the normalized cumulative periodogram
    from the white-noise line) and its asymptotic Kolmogorov–Smirnov p-value."""
    y = np.asarray(x, dtype=np.float64)
    y = y - y.mean()
    per = np.abs(np.fft.rfft(y)) ** 2
    per = per[1:]  # drop the mean
    if y.size % 2 == 0:
        per = per[:-1]  # and the Nyquist term
    m = per.size
    if m < 2:
        raise ValueError("series too short for a periodogram test")
    c = np.cumsum(per) / per.sum()
    d = float(np.max(np.abs(c - np.arange(1, m + 1) / m)))
    lam = (math.sqrt(m) + 0.12 + 0.11 / math.sqrt(m)) * d
    p = 2.0 * sum((-1) ** (j - 1) * math.exp(-2.0 * j * j * lam * lam) for j in range(1, 101))
    return d, float(min(1.0, max(0.0, p)))


def fit_exponential_acf(rho: np.ndarray, dt: float, min_rho: float = 0.1) -> float:
    """`tau_c` of `rho(tau) = exp(-tau / tau_c)` by least squares on `ln rho_k` (through
    the origin) over the leading lags with `rho_k > min_rho`; NaN if fewer than 2 such
    lags."""
    k = []
    for j in range(1, len(rho)):
        if rho[j] <= min_rho:
            break
        k.append(j)
    if len(k) < 2:
        return float("nan")
    t = np.asarray(k, dtype=float) * dt
    y = np.log(rho[k])
    slope = float(np.sum(t * y) / np.sum(t * t))
    return -1.0 / slope if slope < 0 else float("nan")


@dataclass
class WhitenessReport:
    n: int
    dt: float
    lags: int
    acf: list
    ljung_box_q: float
    ljung_box_p: float
    periodogram_d: float
    periodogram_p: float
    tau_c: float
    diffusion: float
    white: bool
    verdict: str
    config: dict

    def to_dict(self) -> dict:
        return asdict(self)


def whiteness(residuals, dt: float, *, lags: int = 20, alpha: float = 0.01) -> WhitenessReport:
    """Test the residuals for whiteness at level `alpha` (both the Ljung–Box and the
    periodogram test must not reject), fit `tau_c`, and return the verdict and the
    `[noise]` settings to use. `residuals` are per-sample noise values (e.g. velocity
    increments minus the drift, divided by `dt`); `dt` is their sampling interval (s)."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt}: expected a sampling interval > 0 in s")
    if not (0 < alpha < 1):
        raise ValueError(f"alpha = {alpha}: expected a level in (0, 1)")
    x = np.asarray(residuals, dtype=np.float64)
    rho = autocorrelation(x, lags)
    q, p_lb = ljung_box(x, lags)
    d, p_cp = cumulative_periodogram_test(x)
    white = p_lb >= alpha and p_cp >= alpha
    tau = fit_exponential_acf(rho, dt)
    var = float(np.var(x))
    if white:
        # White noise sampled at dt: var = 2 D / dt for increments divided by dt.
        diff = 0.5 * var * dt
        verdict = (
            f"residuals are white at level {alpha:g} (Ljung-Box p = {p_lb:.3f}, periodogram p = {p_cp:.3f}): "
            "the white-noise Fokker-Planck model is adequate"
        )
        cfg = {"noise": {"kind": "white"}}
    else:
        diff = var * tau if math.isfinite(tau) else float("nan")
        verdict = f"residuals are correlated (Ljung-Box p = {p_lb:.2e}, periodogram p = {p_cp:.2e}); " + (
            f"exponential autocorrelation with tau_c = {tau:.4g} s: use the telegraph model "
            f'(noise.kind = "colored", noise.tau_c = {tau:.4g})'
            if math.isfinite(tau)
            else "no exponential fit (autocorrelation not positive and decaying): the noise model needs more than a correlation time"
        )
        cfg = {"noise": {"kind": "colored", "tau_c": tau}} if math.isfinite(tau) else {}
    return WhitenessReport(
        n=int(x.size),
        dt=dt,
        lags=lags,
        acf=rho.tolist(),
        ljung_box_q=q,
        ljung_box_p=p_lb,
        periodogram_d=d,
        periodogram_p=p_cp,
        tau_c=tau,
        diffusion=diff,
        white=white,
        verdict=verdict,
        config=cfg,
    )


def main(argv=None) -> int:
    """`fpgait whiteness FILE.csv --dt DT [--column NAME] [--lags H] [--alpha A] [--json OUT]`."""
    import argparse
    import json
    import pathlib

    ap = argparse.ArgumentParser(
        prog="fpgait whiteness",
        description="Test residuals for whiteness; recommend the white-noise FP or the telegraph model.",
    )
    ap.add_argument("file", help="CSV with a header row (or a one-column text file) of residuals")
    ap.add_argument("--dt", type=float, required=True, help="sampling interval of the residuals (s)")
    ap.add_argument("--column", help="column name (default: the first column)")
    ap.add_argument("--lags", type=int, default=20)
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--json", help="also write the report as JSON")
    a = ap.parse_args(argv)
    path = pathlib.Path(a.file)
    if not path.exists():
        print(f"fpgait whiteness: file not found: {path}")
        return 1
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    names = data.dtype.names
    if names is None:
        series = np.loadtxt(path, dtype=float, ndmin=1)
    else:
        col = a.column or names[0]
        if col not in names:
            print(f"fpgait whiteness: column {col!r} not in {path}; columns are {', '.join(names)}")
            return 1
        series = np.asarray(data[col], dtype=float)
    try:
        rep = whiteness(series, a.dt, lags=a.lags, alpha=a.alpha)
    except ValueError as e:
        print(f"fpgait whiteness: {e}")
        return 1
    print(rep.verdict)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rep.to_dict(), indent=2) + "\n")
    return 0
