"""The measurement errors of gait telemetry, estimated from the data: the angle sensor's
noise and the error of rates differentiated from the angles (docs/identification.md)."""

from __future__ import annotations

import math

import numpy as np


def _segments(tel, strides, min_len: int):
    for s in strides:
        idx = np.flatnonzero(tel.stride == s)
        if len(idx) >= min_len:
            yield idx


def angle_noise_std(model, tel, strides) -> float:
    """The angle sensor's noise ``s`` (rad) from the second differences of the angles on
    the swing of ``strides``: the residual ``r_n = (theta_{n+1} - 2 theta_n +
    theta_{n-1}) / h^2 - a(x_n)`` of ``model.accel`` (torch) is white noise twice
    differenced, ``(6, -4, 1) s^2 / h^4`` at lags 0, 1, 2, plus the averaged force, which
    has no lag-2 covariance when white and little when correlated over a few samples;
    so ``s^2 = h^4 C(2)``, both joints pooled. A start value for the fits that estimate
    it properly (:mod:`fpgait.identify.kalman`)."""
    import torch

    num, den = 0.0, 0
    h = None
    for idx in _segments(tel, strides, 8):
        h = float(np.median(np.diff(tel.time[idx])))
        th = tel.states[idx, :2]
        with torch.no_grad():
            a = model.accel(torch.as_tensor(tel.states[idx[1:-1]]), torch.as_tensor(tel.valve[idx[1:-1]])).numpy()
        r = (th[2:] - 2 * th[1:-1] + th[:-2]) / h**2 - a
        r = r - r.mean(axis=0)
        num += float(np.sum(r[2:] * r[:-2]))
        den += 2 * (len(r) - 2)
    if h is None:
        raise ValueError("no stride with at least 8 swing samples")
    return math.sqrt(max(num / den, 0.0)) * h * h


def velocity_error_std(tel, strides, sensor_std, window_s: float = 0.05) -> list[float]:
    """Standard deviation of the error of differentiated (Savitzky–Golay) rates, per joint,
    on the swing of ``strides``: from the difference to the central difference
    ``(theta_{n+1} - theta_{n-1}) / (2 h)`` (unbiased to ``O(h^2)``, with sensor noise
    variance ``s^2 / (2 h^2)``), ``var(e_SG) = var(w_SG - w_cd) - s^2 / (2 h^2) +
    2 s^2 sum_k c_k d_k`` with ``c`` the differentiator's and ``d`` the central
    difference's weights (their shared sensor noise). ``sensor_std``: the angles' noise
    (rad, per joint). Measured on synthetic telemetry: 0.179 / 0.182 rad/s estimated
    against 0.177 / 0.169 true."""
    from scipy.signal import savgol_coeffs

    out = []
    for j in range(2):
        diffs = []
        h = None
        for idx in _segments(tel, strides, 3):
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
