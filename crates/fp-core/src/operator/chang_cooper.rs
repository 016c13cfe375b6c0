//! Chang–Cooper drift–diffusion along a velocity axis, implicit Euler (stages 3, 4).
//!
//! **Equation.** `p_t + F_w = 0`, `F = (a - D_w) p - D p_w =: b p - D p_w`, zero flux at
//! both walls.
//!
//! **Discretization.** Face fluxes (Chang & Cooper 1970)
//!
//! ```text
//! F_{j+1/2} = D/dw [ f(w) p_j - f(-w) p_{j+1} ] = A p_j - B p_{j+1},
//! w = b dw / D,   f(w) = w / (1 - e^{-w}),   f(0) = 1,   f(w) - f(-w) = w,
//! ```
//!
//! with `b`, `D` at the face, and fully implicit Euler
//! `p_j^{n+1} + dt/dw (F_{j+1/2} - F_{j-1/2})^{n+1} = p_j^n`, one tridiagonal system per
//! line solved by [`thomas`](super::thomas). With `s = |w|`, `e = expm1(-s)`:
//! `A, B = |b| / (-e)` and `|b| (1 + e) / (-e)` (larger one on the upwind side), which is
//! finite and non-negative for `s -> 0` (`A = B = D/dw`), for large `s`, and for
//! `D -> 0` (pure upwind `A = max(b, 0)`, `B = max(-b, 0)`).
//!
//! **Stability, positivity, conservation.** The matrix is an M-matrix with unit column
//! sums for any `dt > 0`: the update is positive and conserves mass to round-off,
//! unconditionally. Zero-flux walls: the wall faces carry no flux.
//!
//! **Equilibrium.** `F = 0` at every face exactly when `p_{j+1}/p_j = A/B = e^{w}`, the
//! discrete Maxwell–Boltzmann state, which the scheme keeps stationary to round-off; for
//! `b = -gamma omega`, constant `D`, that state is the exact Gaussian sampled at centres.
//!
//! **Order.** Second order in `dw` where `|w| << 1`, first order (upwind) where `|w| >> 1`;
//! first order in time.
//!
//! References: J. S. Chang, G. Cooper, J. Comput. Phys. 6 (1970) 1–16; E. W. Larsen,
//! C. D. Levermore, G. C. Pomraning, J. G. Sanderson, J. Comput. Phys. 61 (1985) 359–390.

use super::thomas::solve_tridiagonal_batched;

/// Chang–Cooper face weights `(A, B)` with `F = A p_j - B p_{j+1}`.
#[inline(always)]
pub fn chang_cooper_weights(b: f64, d: f64, dw: f64) -> (f64, f64) {
    if b == 0.0 {
        let k = d / dw;
        return (k, k);
    }
    let ab = b.abs();
    let s = ab * dw / d; // +inf when d == 0
    let e = (-s).exp_m1(); // in [-1, 0)
    let big = ab / (-e);
    let small = big * (1.0 + e);
    if b > 0.0 {
        (big, small)
    } else {
        (small, big)
    }
}

/// Local Péclet number `w = b dw / D` (infinite where `D = 0`).
#[inline]
pub fn peclet(b: f64, d: f64, dw: f64) -> f64 {
    b * dw / d
}

/// Scratch buffers of the Chang–Cooper stage.
#[derive(Debug, Default, Clone)]
pub struct ChangCooperWork {
    sub: Vec<f64>,
    diag: Vec<f64>,
    sup: Vec<f64>,
    work: Vec<f64>,
}

/// One implicit Chang–Cooper step of length `dt` on an `(n x nb)` block along its outer
/// axis (zero-flux walls at both ends). `b` and `d` hold the effective drift and the
/// diffusion at the `n + 1` faces of each lane (`b[f * nb + l]`); wall faces are ignored.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn chang_cooper_implicit(
    p: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    d: &[f64],
    dw: f64,
    dt: f64,
    work: &mut ChangCooperWork,
) {
    assert_eq!(p.len(), n * nb, "chang_cooper: block length");
    assert!(b.len() >= (n + 1) * nb && d.len() >= (n + 1) * nb);
    if n < 2 || dt == 0.0 {
        return;
    }
    let len = n * nb;
    let lam = dt / dw;
    for v in [&mut work.sub, &mut work.diag, &mut work.sup, &mut work.work] {
        v.resize(len, 0.0);
    }
    let (sub, diag, sup) = (&mut work.sub, &mut work.diag, &mut work.sup);
    diag.fill(1.0);
    // Interior face f couples cells f-1 (row above) and f.
    for f in 1..n {
        for l in 0..nb {
            let (a, bw) = chang_cooper_weights(b[f * nb + l], d[f * nb + l], dw);
            let (la, lb) = (lam * a, lam * bw);
            // row f-1: outflow A p_{f-1}, inflow B p_f
            diag[(f - 1) * nb + l] += la;
            sup[(f - 1) * nb + l] = -lb;
            // row f: inflow A p_{f-1}, outflow B p_f
            diag[f * nb + l] += lb;
            sub[f * nb + l] = -la;
        }
    }
    for l in 0..nb {
        sub[l] = 0.0;
        sup[(n - 1) * nb + l] = 0.0;
    }
    solve_tridiagonal_batched(sub, diag, sup, p, n, nb, &mut work.work);
}
