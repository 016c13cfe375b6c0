"""NumPy reference of the paper scheme (docs/method.md, "The schemes"), Lie splitting,
linear model.

The same scheme as fp-core, written the way a careful scientist would vectorize it:
every stage batched over all lines at once, the (time-independent) Chang–Cooper
tridiagonal coefficients and their Thomas factorization computed once, the substitution
sweeps vectorized over all lines.
It is the baseline of the criterion benchmark (`benches/operators.rs` runs it in the same
run and reports the ratio) and doubles as a parity check (`--check`).

Usage: python benches/numpy_scheme.py N [N ...] [--steps S] [--json]
"""

import argparse
import json
import math
import sys
import time

import numpy as np

K = (4.0, 2.25)
G = (0.8, 0.5)
D33, D34, D44 = 0.4, 0.1, 0.3
W_RANGE = (-5.0, 5.0)


def van_leer_times_delta(up, delta):
    prod = up * delta
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(prod > 0.0, 2.0 * prod / (up + delta), 0.0)
    return out


def _advect_one_sign(p, axis, cs, positive):
    """One TVD sub-step on a slab whose Courant numbers `cs` all have one sign."""
    ac = np.abs(cs)
    corr = 0.5 * ac * (1.0 - ac)
    pm1 = np.roll(p, 1, axis)
    delta = p - pm1
    if positive:
        donor, up = pm1, pm1 - np.roll(pm1, 1, axis)
    else:
        donor, up = p, np.roll(delta, -1, axis)
    g = van_leer_times_delta(up, delta)
    g *= corr
    g += cs * donor
    dg = np.roll(g, -1, axis)
    dg -= g
    p -= dg


def advect(p, axis, c, cfl=0.8):
    """Periodic TVD (van Leer) advection along `axis`; `c` broadcasts against p and
    varies along one velocity axis. The lines with positive and with negative speed are
    advanced as separate slabs (the centres are sorted, so each is a contiguous range),
    so every formula is evaluated for one direction only."""
    vax = next(a for a in range(p.ndim) if c.shape[a] > 1)
    cv = c.reshape(-1)
    n_sub = np.maximum(1, np.ceil(np.abs(c) / cfl)).astype(int)
    p = p.copy()
    for positive, idx in ((True, np.flatnonzero(cv > 0)), (False, np.flatnonzero(cv < 0))):
        if idx.size == 0:
            continue
        sl = [slice(None)] * p.ndim
        sl[vax] = slice(idx[0], idx[-1] + 1)
        sl = tuple(sl)
        slab, cslab, nslab = p[sl], c[sl], n_sub[sl]
        for s in range(int(nslab.max())):
            cs = np.where(nslab > s, cslab / nslab, 0.0)
            _advect_one_sign(slab, axis, cs, positive)
    return p


def cc_weights(b, d, dw):
    ab = np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ab * dw / d
        e = np.expm1(-s)
        big = np.where(b == 0.0, d / dw, ab / (-e))
        small = np.where(b == 0.0, d / dw, big * (1.0 + e))
    return np.where(b > 0, big, small), np.where(b > 0, small, big)


def cc_matrix(b_faces, d, dw, dt):
    """Tridiagonal coefficients (sub, diag, sup) along axis 0; b_faces holds the n - 1
    interior faces on axis 0."""
    a, bb = cc_weights(b_faces, d, dw)
    lam = dt / dw
    n = b_faces.shape[0] + 1
    shape = (n,) + b_faces.shape[1:]
    sub = np.zeros(shape)
    sup = np.zeros(shape)
    diag = np.ones(shape)
    diag[:-1] += lam * a
    sup[:-1] = -lam * bb
    diag[1:] += lam * bb
    sub[1:] = -lam * a
    return sub, diag, sup


def thomas_factor(sub, diag, sup):
    """The forward elimination of the Thomas algorithm along axis 0, once: the matrix does
    not change between steps, so `c'_j` and `1 / m_j` are kept (the same arithmetic as a
    fresh Thomas solve)."""
    n = diag.shape[0]
    cp = np.empty_like(diag)
    inv = np.empty_like(diag)
    inv[0] = 1.0 / diag[0]
    cp[0] = sup[0] * inv[0]
    for j in range(1, n):
        inv[j] = 1.0 / (diag[j] - sub[j] * cp[j - 1])
        cp[j] = sup[j] * inv[j]
    return sub, cp, inv


def thomas_solve(fac, rhs):
    """Forward and back substitution along axis 0 with a kept factorization, vectorized
    over all other axes (contiguous slices), in place."""
    sub, cp, inv = fac
    n = rhs.shape[0]
    x = rhs
    tmp = np.empty_like(rhs[0])
    x[0] *= inv[0]
    for j in range(1, n):
        np.multiply(sub[j], x[j - 1], out=tmp)
        x[j] -= tmp
        x[j] *= inv[j]
    for j in range(n - 2, -1, -1):
        np.multiply(cp[j], x[j + 1], out=tmp)
        x[j] -= tmp
    return x


class Scheme:
    def __init__(self, n, dt):
        self.n, self.dt = n, dt
        self.dth = 2 * math.pi / n
        self.dw = (W_RANGE[1] - W_RANGE[0]) / n
        th = -math.pi + (np.arange(n) + 0.5) * self.dth
        w = W_RANGE[0] + (np.arange(n) + 0.5) * self.dw
        wf = W_RANGE[0] + np.arange(1, n) * self.dw
        self.th, self.w = th, w
        # Chang–Cooper coefficients with the solved axis first: omega_h in a
        # (w_h, th_h, th_k, w_k) layout, omega_k in a (w_k, th_h, th_k, w_h) layout.
        b3 = -K[0] * th[None, :, None, None] - G[0] * wf[:, None, None, None]
        self.m3 = thomas_factor(
            *cc_matrix(np.ascontiguousarray(np.broadcast_to(b3, (n - 1, n, n, n))), D33, self.dw, dt)
        )
        b4 = -K[1] * th[None, None, :, None] - G[1] * wf[:, None, None, None]
        self.m4 = thomas_factor(
            *cc_matrix(np.ascontiguousarray(np.broadcast_to(b4, (n - 1, n, n, n))), D44, self.dw, dt)
        )
        self.ch = (w * dt / self.dth)[None, None, :, None]
        self.ck = (w * dt / self.dth)[None, None, None, :]
        self.n_cross = max(1, math.ceil(2 * abs(D34) * dt / (self.dw * self.dw)))

    def initial(self, mean, std):
        g = [np.exp(-0.5 * ((ax - m) / s) ** 2) for ax, m, s in zip((self.th, self.th, self.w, self.w), mean, std)]
        p = (
            g[0][:, None, None, None]
            * g[1][None, :, None, None]
            * g[2][None, None, :, None]
            * g[3][None, None, None, :]
        )
        return p / (p.sum() * self.dth**2 * self.dw**2)

    def step(self, p):
        p = advect(p, 0, self.ch)
        p = advect(p, 1, self.ck)
        # omega_h: solved axis first, then back
        q = np.ascontiguousarray(np.moveaxis(p, 2, 0))
        q = thomas_solve(self.m3, q)
        q = np.moveaxis(q, 0, 2)
        q = np.ascontiguousarray(np.moveaxis(q, 3, 0))
        q = thomas_solve(self.m4, q)
        p = np.ascontiguousarray(np.moveaxis(q, 0, 3))
        k = 2.0 * (self.dt / self.n_cross) / (4.0 * self.dw * self.dw)
        for _ in range(self.n_cross):
            q = np.pad(D34 * p, ((0, 0), (0, 0), (1, 1), (1, 1)))
            p = p + k * (q[:, :, 2:, 2:] - q[:, :, 2:, :-2] - q[:, :, :-2, 2:] + q[:, :, :-2, :-2])
        return p / (p.sum() * self.dth**2 * self.dw**2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sizes", type=int, nargs="+")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--dump", help="write the density after --steps steps to this .npy (parity check)")
    a = ap.parse_args()
    results = []
    for n in a.sizes:
        s = Scheme(n, a.dt)
        p = s.initial((0.3, -0.2, 0.0, 0.5), (0.45, 0.4, 0.6, 0.5))
        p = s.step(p)  # warm-up
        t0 = time.perf_counter()
        for _ in range(a.steps):
            p = s.step(p)
        el = (time.perf_counter() - t0) / a.steps
        results.append({"n": n, "cells": n**4, "seconds_per_step": el, "cell_updates_per_s": n**4 / el})
        if a.dump:
            np.save(a.dump, p)
    if a.json:
        print(json.dumps({"numpy": np.__version__, "results": results}))
    else:
        for r in results:
            print(f"n={r['n']}: {r['seconds_per_step']:.3f} s/step, {r['cell_updates_per_s']:.3e} cell updates/s")


if __name__ == "__main__":
    sys.exit(main())
