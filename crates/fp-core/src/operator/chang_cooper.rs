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

/// Order in the cell size this operator is built for: second order in the cell width where
/// the cell Peclet number is small (first order, upwind, where it is large); implicit
/// Euler, first order in time.
pub const SPACE_ORDER: f64 = 2.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 1.0;

/// `expm1(x)` for `x <= 0`, branch-free so that loops over faces vectorize.
///
/// Range reduction `x = k ln2 + r`, `|r| <= ln2 / 2` (Cody–Waite split of `ln2`), a
/// degree-13 Taylor polynomial `P(r) = expm1(r)` (truncation below 1e-17 relative), and
/// `expm1(x) = 2^k P(r) + (2^k - 1)`, which for `k = 0` is `P(x)` itself, so small
/// arguments keep full relative accuracy (no cancellation). Arguments below -700 (and
/// `-inf`, NaN) give `-1`. Accuracy against the C library: a few ulp (tested).
// The fdlibm constants are kept digit for digit; `max`/`min` (not `clamp`) so that NaN
// maps to -700 and the result to -1, as documented.
#[allow(clippy::excessive_precision, clippy::manual_clamp)]
#[inline(always)]
pub fn expm1_nonpositive(x: f64) -> f64 {
    const MAGIC: f64 = 6755399441055744.0; // 1.5 * 2^52: round-to-nearest trick
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.93147180369123816490e-01;
    const LN2_LO: f64 = 1.90821492927058770002e-10;
    let x = x.max(-700.0).min(0.0);
    let t = x * INV_LN2 + MAGIC;
    let k = t - MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // 2^k from the integer sitting in the low bits of t.
    let ki = t.to_bits().wrapping_sub(MAGIC.to_bits()) as i64;
    let two_k = f64::from_bits(((ki + 1023) as u64) << 52);
    const C: [f64; 13] = [
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
        1.0 / 6227020800.0,
        1.0 / 87178291200.0,
    ];
    let mut q = C[12];
    let mut i = 12;
    while i > 0 {
        i -= 1;
        q = q * r + C[i];
    }
    let p = r + r * r * q; // expm1(r)
    two_k * p + (two_k - 1.0)
}

/// Chang–Cooper face weights `(A, B)` with `F = A p_j - B p_{j+1}`.
///
/// With `s = |b| dw / D` and `e = expm1(-s)`: `(A, B) = (|b|/(-e), |b|(1+e)/(-e))` for
/// `b > 0`, swapped for `b < 0`, and `D/dw` for both when `b = 0`. Finite and
/// non-negative for every `b`, `D >= 0`, including `D = 0` (upwind).
#[inline(always)]
pub fn chang_cooper_weights(b: f64, d: f64, dw: f64) -> (f64, f64) {
    let ab = b.abs();
    let s = ab * dw / d; // +inf when d == 0, NaN when both vanish (handled below)
    let e = expm1_nonpositive(-s);
    let big = ab / (-e);
    let small = big * (1.0 + e);
    let central = d / dw;
    let (big, small) = if ab == 0.0 {
        (central, central)
    } else {
        (big, small)
    };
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
    /// `g_j = -c'_j` of the forward sweep, `n * nb`.
    g: Vec<f64>,
    /// `lambda A`, `lambda B` of the lower and upper face of the current row, `nb` each.
    a_lo: Vec<f64>,
    b_lo: Vec<f64>,
    a_hi: Vec<f64>,
    b_hi: Vec<f64>,
}

#[inline(always)]
fn face_weights(b: &[f64], d: &[f64], dw: f64, lam: f64, a_out: &mut [f64], b_out: &mut [f64]) {
    for (((&bi, &di), ao), bo) in b.iter().zip(d).zip(a_out.iter_mut()).zip(b_out.iter_mut()) {
        let (x, y) = chang_cooper_weights(bi, di, dw);
        *ao = lam * x;
        *bo = lam * y;
    }
}

/// One implicit Chang–Cooper step of length `dt` on an `(n x nb)` block along its outer
/// axis (zero-flux walls at both ends). `b` and `d` hold the effective drift and the
/// diffusion at the `n + 1` faces of each lane (`b[f * nb + l]`); wall faces are ignored.
///
/// The face weights are computed row by row inside the Thomas forward sweep (no
/// tridiagonal matrix is stored). With `a_f = lambda A_f`, `b_f = lambda B_f`,
/// `lambda = dt/dw`, row `j` reads `-a_j p_{j-1} + (1 + a_{j+1} + b_j) p_j - b_{j+1} p_{j+1}`
/// and the sweep is `m_j = 1 + a_{j+1} + b_j - a_j g_{j-1}`, `g_j = b_{j+1} / m_j`,
/// `y_j = (rhs_j + a_j y_{j-1}) / m_j`, then `x_j = y_j + g_j x_{j+1}`: the Thomas
/// algorithm of [`thomas`](super::thomas) specialised to this M-matrix (`m_j >= 1`,
/// `g_j >= 0`), vectorized over the lanes.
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
    let lam = dt / dw;
    work.g.resize(n * nb, 0.0);
    for v in [
        &mut work.a_lo,
        &mut work.b_lo,
        &mut work.a_hi,
        &mut work.b_hi,
    ] {
        v.clear();
        v.resize(nb, 0.0);
    }
    let ChangCooperWork {
        g,
        a_lo,
        b_lo,
        a_hi,
        b_hi,
    } = work;
    // Row 0: lower face is the wall (a_0 = b_0 = 0).
    face_weights(&b[nb..2 * nb], &d[nb..2 * nb], dw, lam, a_hi, b_hi);
    {
        let (g0, p0) = (&mut g[..nb], &mut p[..nb]);
        for l in 0..nb {
            let inv = 1.0 / (1.0 + a_hi[l]);
            g0[l] = b_hi[l] * inv;
            p0[l] *= inv;
        }
    }
    for j in 1..n {
        std::mem::swap(a_lo, a_hi);
        std::mem::swap(b_lo, b_hi);
        if j + 1 < n {
            face_weights(
                &b[(j + 1) * nb..(j + 2) * nb],
                &d[(j + 1) * nb..(j + 2) * nb],
                dw,
                lam,
                a_hi,
                b_hi,
            );
        } else {
            a_hi.fill(0.0);
            b_hi.fill(0.0);
        }
        let (gp, gc) = g[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        let (pp, pc) = p[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        for l in 0..nb {
            let m = 1.0 + a_hi[l] + b_lo[l] - a_lo[l] * gp[l];
            let inv = 1.0 / m;
            gc[l] = b_hi[l] * inv;
            pc[l] = (pc[l] + a_lo[l] * pp[l]) * inv;
        }
    }
    for j in (0..n - 1).rev() {
        let (pc, pn) = p[j * nb..(j + 2) * nb].split_at_mut(nb);
        let gj = &g[j * nb..(j + 1) * nb];
        for l in 0..nb {
            pc[l] += gj[l] * pn[l];
        }
    }
}
