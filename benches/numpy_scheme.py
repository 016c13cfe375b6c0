"""NumPy implementation of the paper scheme (docs/method.md, "The schemes"), Lie splitting,
linear model.

The same scheme as fp-core, written the way a careful scientist would vectorize it:

* the density is held as `(omega_h, omega_k, theta_h, theta_k)`, so that both Thomas
  sweeps run over slices of the leading axes (contiguous, or 32 KB runs at 64^4) and no
  stage transposes the density;
* every stage is batched over all lines at once, with work arrays kept between steps
  (ufuncs write into them, so a step allocates no density-sized temporaries);
* the Chang–Cooper tridiagonal coefficients and their Thomas factorization are computed
  once, on the coordinates the linear model's drift depends on (a velocity's own face and
  its own angle) and broadcast over the others.

It is the baseline of the criterion benchmark (`benches/operators.rs` runs it in the same
run and reports the ratio) and doubles as a parity check (`tests/python`).
`Scheme.initial` and `Scheme.step` work on the held layout; `Scheme.density` gives the
user's `(theta_h, theta_k, omega_h, omega_k)` C order.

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

# Axes of the held layout.
WH, WK, TH, TK = 0, 1, 2, 3


def along(axis, sl, ndim=4):
    """The index tuple taking `sl` along `axis` and everything along the others."""
    idx = [slice(None)] * ndim
    idx[axis] = sl
    return tuple(idx)


class Advection:
    """Periodic TVD (van Leer) advection along an angle axis with a Courant number that
    varies along one velocity axis. The lines of positive and of negative speed are
    advanced as separate slabs (the centres are sorted, so each is a contiguous range of
    the velocity axis), so every formula is evaluated for one direction only. Each line is
    sub-cycled to `|c| <= cfl`.

    Per sub-step, on a slab padded with two periodic images on each side (`q`), the flux
    through the face below cell `j` is `F_j = c donor + 1/2 |c| (1 - |c|) phi(r) delta`, with
    `delta = p_j - p_{j-1}`, `up` the upwind neighbour difference and `phi(r) delta =
    2 up delta / (up + delta)` where `up delta > 0` (van Leer), else 0; then
    `p_j -= F_{j+1} - F_j`.
    """

    def __init__(self, shape, angle, vel, c, cfl=0.8):
        self.angle, self.vel = angle, vel
        n_sub = np.maximum(1, np.ceil(np.abs(c) / cfl)).astype(int)
        self.slabs = []
        for positive, idx in ((True, np.flatnonzero(c > 0)), (False, np.flatnonzero(c < 0))):
            if idx.size == 0:
                continue
            sl = slice(idx[0], idx[-1] + 1)
            cs, ns = c[sl], n_sub[sl]
            bshape = [1] * 4
            bshape[vel] = cs.size
            # Per sub-step: each line's Courant number, or 0 once its sub-steps are done.
            subs = []
            for s in range(int(ns.max())):
                cv = np.where(ns > s, cs / ns, 0.0).reshape(bshape)
                av = np.abs(cv)
                # The limited correction's factor, with van Leer's 2 folded in.
                subs.append((cv, av * (1.0 - av)))
            sshape = list(shape)
            sshape[vel] = cs.size
            # The padded slab, its differences and the fluxes of its n + 1 faces.
            pshape, dshape, fshape = list(sshape), list(sshape), list(sshape)
            pshape[angle] += 4
            dshape[angle] += 3
            fshape[angle] += 1
            self.slabs.append(
                {
                    "sl": along(vel, sl),
                    "positive": positive,
                    "subs": subs,
                    "q": np.empty(pshape),
                    "d": np.empty(dshape),
                    "f": np.empty(fshape),
                    "t": np.empty(fshape),
                    "m": np.empty(fshape, dtype=bool),
                }
            )

    def __call__(self, p):
        a = self.angle
        n = p.shape[a]
        for w in self.slabs:
            slab = p[w["sl"]]
            q, d, f, t, m = w["q"], w["d"], w["f"], w["t"], w["m"]
            for cv, corr2 in w["subs"]:
                # q_k = p_{k-2}: images p_{n-2}, p_{n-1} below, p_0, p_1 above.
                q[along(a, slice(2, n + 2))] = slab
                q[along(a, slice(0, 2))] = slab[along(a, slice(n - 2, n))]
                q[along(a, slice(n + 2, n + 4))] = slab[along(a, slice(0, 2))]
                # d_k = q_{k+1} - q_k = p_{k-1} - p_{k-2}.
                np.subtract(q[along(a, slice(1, None))], q[along(a, slice(None, -1))], out=d)
                # Faces below cells 0..n: delta = d_{j+1}; up = d_j (positive) or d_{j+2}.
                delta = d[along(a, slice(1, n + 2))]
                if w["positive"]:
                    up, donor = d[along(a, slice(0, n + 1))], q[along(a, slice(1, n + 2))]
                else:
                    up, donor = d[along(a, slice(2, n + 3))], q[along(a, slice(2, n + 3))]
                np.multiply(up, delta, out=t)
                np.greater(t, 0.0, out=m)
                np.add(up, delta, out=f)
                np.divide(t, f, out=t, where=m)
                np.multiply(t, m, out=t)
                t *= corr2
                np.multiply(donor, cv, out=f)
                f += t
                slab -= f[along(a, slice(1, n + 1))]
                slab += f[along(a, slice(0, n))]


def cc_weights(b, d, dw):
    ab = np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ab * dw / d
        e = np.expm1(-s)
        big = np.where(b == 0.0, d / dw, ab / (-e))
        small = np.where(b == 0.0, d / dw, big * (1.0 + e))
    return np.where(b > 0, big, small), np.where(b > 0, small, big)


def cc_matrix(b_faces, d, dw, dt):
    """Tridiagonal coefficients (sub, diag, sup) along axis 0; `b_faces` holds the n - 1
    interior faces on axis 0 (and broadcasts over the axes the drift does not depend on)."""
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


def thomas_solve(fac, x, axis, tmp):
    """Forward and back substitution along `axis` (0 or 1) with a kept factorization
    (its arrays indexed along their axis 0, broadcasting against a slice of `x`),
    vectorized over all other axes, in place; `tmp` is a work array of one slice."""
    sub, cp, inv = fac
    n = x.shape[axis]
    s = (lambda j: x[j]) if axis == 0 else (lambda j: x[:, j])
    s(0)[...] *= inv[0]
    for j in range(1, n):
        np.multiply(sub[j], s(j - 1), out=tmp)
        xj = s(j)
        xj -= tmp
        xj *= inv[j]
    for j in range(n - 2, -1, -1):
        np.multiply(cp[j], s(j + 1), out=tmp)
        s(j)[...] -= tmp


class Scheme:
    def __init__(self, n, dt):
        self.n, self.dt = n, dt
        self.dth = 2 * math.pi / n
        self.dw = (W_RANGE[1] - W_RANGE[0]) / n
        th = -math.pi + (np.arange(n) + 0.5) * self.dth
        w = W_RANGE[0] + (np.arange(n) + 0.5) * self.dw
        wf = W_RANGE[0] + np.arange(1, n) * self.dw
        self.th, self.w = th, w
        shape = (n, n, n, n)
        # omega_h: the drift depends on its face and theta_h. Indexed by the omega_h row,
        # a factor broadcasts against a slice (omega_k, theta_h, theta_k).
        b3 = -K[0] * th[None, None, :, None] - G[0] * wf[:, None, None, None]
        self.m3 = thomas_factor(*cc_matrix(b3, D33, self.dw, dt))
        # omega_k: its face and theta_k; against a slice (omega_h, theta_h, theta_k).
        b4 = -K[1] * th[None, None, None, :] - G[1] * wf[:, None, None, None]
        self.m4 = thomas_factor(*cc_matrix(b4, D44, self.dw, dt))
        self.adv_h = Advection(shape, TH, WH, w * dt / self.dth)
        self.adv_k = Advection(shape, TK, WK, w * dt / self.dth)
        self.n_cross = max(1, math.ceil(2 * abs(D34) * dt / (self.dw * self.dw)))
        self.tmp = np.empty((n, n, n))
        self.diff_h = np.empty(shape)

    def initial(self, mean, std):
        """The normalized Gaussian at the cell centres, in the held layout."""
        axes = (self.th, self.th, self.w, self.w)
        g = [np.exp(-0.5 * ((ax - m) / s) ** 2) for ax, m, s in zip(axes, mean, std)]
        p = g[2][:, None, None, None] * g[3][None, :, None, None]
        p = p * g[0][None, None, :, None] * g[1][None, None, None, :]
        return p / (p.sum() * self.dth**2 * self.dw**2)

    def density(self, p):
        """The held density `p` in C order `(theta_h, theta_k, omega_h, omega_k)`."""
        return np.ascontiguousarray(p.transpose(TH, TK, WH, WK))

    def cross(self, p):
        """Explicit central cross diffusion `2 D34 p_{omega_h omega_k}`, zero outside the
        velocity box, sub-cycled: `A_i = p_{i+1} - p_{i-1}` along omega_h, then
        `p_ij += k (A_{i,j+1} - A_{i,j-1})`."""
        k = 2.0 * D34 * (self.dt / self.n_cross) / (4.0 * self.dw * self.dw)
        a = self.diff_h
        for _ in range(self.n_cross):
            np.subtract(p[2:], p[:-2], out=a[1:-1])
            a[0] = p[1]
            np.negative(p[-2], out=a[-1])
            a *= k
            p[:, 1:-1] += a[:, 2:]
            p[:, 1:-1] -= a[:, :-2]
            p[:, 0] += a[:, 1]
            p[:, -1] -= a[:, -2]

    def step(self, p):
        """One Lie step, in place (and returned)."""
        self.adv_h(p)
        self.adv_k(p)
        thomas_solve(self.m3, p, WH, self.tmp)
        thomas_solve(self.m4, p, WK, self.tmp)
        self.cross(p)
        p *= 1.0 / (p.sum() * self.dth**2 * self.dw**2)
        return p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sizes", type=int, nargs="+")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--dump", help="write the density after --steps steps to this .npy (C order)")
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
            np.save(a.dump, s.density(p))
    if a.json:
        print(json.dumps({"numpy": np.__version__, "results": results}))
    else:
        for r in results:
            print(f"n={r['n']}: {r['seconds_per_step']:.3f} s/step, {r['cell_updates_per_s']:.3e} cell updates/s")


if __name__ == "__main__":
    sys.exit(main())
