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

pub use crate::special::expm1_nonpositive;

/// Chang–Cooper face weights `(A, B)` with `F = A p_j - B p_{j+1}`.
///
/// With `s = |b| dw / D` and `e = expm1(-s)`: `(A, B) = (|b|/(-e), |b|(1+e)/(-e))` for
/// `b > 0`, swapped for `b < 0`, and `D/dw` for both when `b = 0`. Finite and
/// non-negative for every `b`, `D >= 0`, including `D = 0` (upwind).
#[inline(always)]
pub fn chang_cooper_weights(b: f64, d: f64, dw: f64) -> (f64, f64) {
    scaled_weights(b, d, dw / d, 1.0, 1.0 / dw)
}

/// `lambda (A, B)` of [`chang_cooper_weights`] from `dw / D` (so that a caller with one `D`
/// for many faces divides once) and `lambda / dw`.
#[inline(always)]
fn scaled_weights(b: f64, d: f64, dw_over_d: f64, lam: f64, lam_over_dw: f64) -> (f64, f64) {
    let ab = b.abs();
    // +inf when d == 0, NaN when both vanish (handled below).
    let s = ab * dw_over_d;
    let e = expm1_nonpositive(-s);
    let big = (lam * ab) / (-e);
    let small = big * (1.0 + e);
    let central = lam_over_dw * d;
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
    /// The face weights of a one-off call (see [`chang_cooper_matrix`]).
    faces: Vec<f64>,
    /// The solve's `g_j`, `n * nb`.
    g: Vec<f64>,
}

/// Length of the stored matrix of an `(n x nb)` block ([`chang_cooper_matrix`]):
/// `lambda A` and `lambda B` at the `n + 1` faces.
pub const fn matrix_len(n: usize, nb: usize) -> usize {
    2 * (n + 1) * nb
}

/// `lambda (A, B)` at the faces `b.len()` of one block (see [`chang_cooper_weights`]):
/// one division per face; with `inv_d = Some(1/D)` (the same `D` at every face) the
/// Péclet number needs none.
#[inline(always)]
fn face_weights(
    b: &[f64],
    d: &[f64],
    inv_d: Option<f64>,
    dw: f64,
    lam: f64,
    wa: &mut [f64],
    wb: &mut [f64],
) {
    let lam_over_dw = lam / dw;
    let weights =
        |bi: f64, di: f64, dw_over_d: f64| scaled_weights(bi, di, dw_over_d, lam, lam_over_dw);
    let it = b.iter().zip(d).zip(wa.iter_mut().zip(wb.iter_mut()));
    match inv_d {
        Some(r) => {
            let dw_over_d = dw * r;
            for ((&bi, &di), (a, w)) in it {
                (*a, *w) = weights(bi, di, dw_over_d);
            }
        }
        None => {
            for ((&bi, &di), (a, w)) in it {
                (*a, *w) = weights(bi, di, dw / di);
            }
        }
    }
}

/// One implicit Chang–Cooper step of length `dt` on an `(n x nb)` block along its outer
/// axis (zero-flux walls at both ends). `b` and `d` hold the effective drift and the
/// diffusion at the `n + 1` faces of each lane (`b[f * nb + l]`); wall faces are ignored.
///
/// [`chang_cooper_matrix`] then [`chang_cooper_solve`], with the face weights in `work`;
/// a caller whose coefficients and `dt` do not change between steps can keep the face
/// weights and call [`chang_cooper_solve`] alone, with bitwise the same result.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[allow(clippy::too_many_arguments)]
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
    if n < 2 || dt == 0.0 {
        return;
    }
    let mut faces = std::mem::take(&mut work.faces);
    faces.resize(matrix_len(n, nb), 0.0);
    chang_cooper_matrix(n, nb, b, d, dw, dt, &mut faces);
    chang_cooper_solve(p, n, nb, &faces, work);
    work.faces = faces;
}

/// The implicit Chang–Cooper matrix of an `(n x nb)` block (see
/// [`chang_cooper_implicit`] for `b`, `d`), as its face weights into `out` ([`matrix_len`]
/// values: `[a | b]`, `a_f = lambda A_f` and `b_f = lambda B_f` at the `n + 1` faces, walls
/// zero, lane-fastest; `lambda = dt/dw`). Row `j` of the matrix reads
/// `-a_j p_{j-1} + (1 + a_{j+1} + b_j) p_j - b_{j+1} p_{j+1}`.
///
/// One flat loop over the interior faces: an `expm1` and one division each (none for the
/// Péclet number when `D` is the same at every face, as for additive noise).
///
/// # Panics
/// If the slices do not match `n`, `nb`, or `n < 2`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn chang_cooper_matrix(
    n: usize,
    nb: usize,
    b: &[f64],
    d: &[f64],
    dw: f64,
    dt: f64,
    out: &mut [f64],
) {
    assert!(n >= 2, "chang_cooper: at least two cells");
    assert!(b.len() >= (n + 1) * nb && d.len() >= (n + 1) * nb);
    assert_eq!(out.len(), matrix_len(n, nb), "chang_cooper: matrix length");
    let lam = dt / dw;
    let nf = (n + 1) * nb;
    let (wa, wb) = out.split_at_mut(nf);
    // Interior faces 1..n; the wall faces carry no flux.
    let interior = nb..n * nb;
    let inv_d = super::same_value(&d[interior.clone()]).map(|d0| 1.0 / d0);
    face_weights(
        &b[interior.clone()],
        &d[interior.clone()],
        inv_d,
        dw,
        lam,
        &mut wa[interior.clone()],
        &mut wb[interior],
    );
    wa[..nb].fill(0.0);
    wb[..nb].fill(0.0);
    wa[n * nb..nf].fill(0.0);
    wb[n * nb..nf].fill(0.0);
}

/// Solve the implicit Chang–Cooper system of an `(n x nb)` block in place, given its face
/// weights `faces` from [`chang_cooper_matrix`]: the Thomas algorithm of
/// [`thomas`](super::thomas) specialised to this M-matrix and vectorized over the lanes.
/// The forward sweep forms the pivots `m_j = 1 + a_{j+1} + b_j - a_j g_{j-1}` (`m_j >= 1`),
/// `g_j = b_{j+1} / m_j` (`g_j >= 0`) and `y_j = (p_j + a_j y_{j-1}) / m_j`; the back
/// substitution `x_j = y_j + g_j x_{j+1}`. One division and eight additions and
/// multiplications per cell.
///
/// The pivots are formed at every call rather than stored with the weights: a kept matrix
/// is then two numbers per face instead of three per cell, and the solve of a large grid,
/// which streams the kept matrices from memory, reads a third fewer bytes for one division
/// per cell (`docs/method.md`, "The schemes", stage 3).
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn chang_cooper_solve(
    p: &mut [f64],
    n: usize,
    nb: usize,
    faces: &[f64],
    work: &mut ChangCooperWork,
) {
    assert_eq!(p.len(), n * nb, "chang_cooper: block length");
    assert_eq!(
        faces.len(),
        matrix_len(n, nb),
        "chang_cooper: matrix length"
    );
    let (wa, wb) = faces.split_at((n + 1) * nb);
    let g = &mut work.g;
    g.resize(n * nb, 0.0);
    // Row 0 (lower face is the wall: a_0 = b_0 = 0).
    for (((pc, gc), &ah), &bh) in p[..nb]
        .iter_mut()
        .zip(g[..nb].iter_mut())
        .zip(&wa[nb..2 * nb])
        .zip(&wb[nb..2 * nb])
    {
        let r = 1.0 / (1.0 + ah);
        *gc = bh * r;
        *pc *= r;
    }
    for j in 1..n {
        let (pp, pc) = p[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        let (gp, gc) = g[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        let (a_lo, a_hi) = wa[j * nb..(j + 2) * nb].split_at(nb);
        let (b_lo, b_hi) = wb[j * nb..(j + 2) * nb].split_at(nb);
        for (((((((pc, &pp), gc), &gp), &al), &ah), &bl), &bh) in pc
            .iter_mut()
            .zip(pp.iter())
            .zip(gc.iter_mut())
            .zip(gp.iter())
            .zip(a_lo)
            .zip(a_hi)
            .zip(b_lo)
            .zip(b_hi)
        {
            let m = 1.0 + ah + bl - al * gp;
            let r = 1.0 / m;
            *gc = bh * r;
            *pc = (*pc + al * pp) * r;
        }
    }
    for j in (0..n - 1).rev() {
        let (pc, pn) = p[j * nb..(j + 2) * nb].split_at_mut(nb);
        for ((pc, &pn), &gj) in pc.iter_mut().zip(pn.iter()).zip(&g[j * nb..(j + 1) * nb]) {
            *pc += gj * pn;
        }
    }
}

/// Length of a kept matrix whose lanes all have the same face weights, kept as one lane's
/// ([`shared_weights`]): `lambda A` and `lambda B` at the `n + 1` faces.
pub const fn shared_matrix_len(n: usize) -> usize {
    2 * (n + 1)
}

/// Whether every lane of the face weights `faces` ([`chang_cooper_matrix`], `nb` lanes)
/// has lane 0's weights, bitwise: then the block's lines share one matrix, which
/// [`shared_weights`] keeps in [`shared_matrix_len`] values. A drift and diffusion along
/// one velocity that do not depend on the other velocity give such blocks (the linear
/// oscillator's, a diffusion that depends on the angles alone).
pub fn lanes_share_weights(faces: &[f64], nb: usize) -> bool {
    faces
        .chunks_exact(nb)
        .all(|row| row.iter().all(|v| v.to_bits() == row[0].to_bits()))
}

/// Lane 0's face weights of `faces` (`[a | b]`, `n + 1` each, [`shared_matrix_len`]
/// values) into `out`: the whole matrix of a block whose lanes share it
/// ([`lanes_share_weights`]).
///
/// # Panics
/// If the slices do not match `n`, `nb`.
pub fn shared_weights(faces: &[f64], n: usize, nb: usize, out: &mut [f64]) {
    assert_eq!(
        faces.len(),
        matrix_len(n, nb),
        "chang_cooper: matrix length"
    );
    assert_eq!(
        out.len(),
        shared_matrix_len(n),
        "chang_cooper: shared length"
    );
    for (o, row) in out.iter_mut().zip(faces.chunks_exact(nb)) {
        *o = row[0];
    }
}

/// [`chang_cooper_solve`] for a block whose lanes share one matrix, given as one lane's
/// face weights ([`shared_weights`]). The pivots `m_j`, their reciprocals and the
/// back-substitution factors `g_j` are then the same in every lane, so they are formed
/// once per row and the lanes do two multiplications and two additions per cell: the same
/// operations on the same values as [`chang_cooper_solve`] on the full matrix, so bitwise
/// its result, without streaming a kept matrix (2 numbers per face and lane) from memory.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn chang_cooper_solve_shared(
    p: &mut [f64],
    n: usize,
    nb: usize,
    faces: &[f64],
    work: &mut ChangCooperWork,
) {
    assert_eq!(p.len(), n * nb, "chang_cooper: block length");
    assert_eq!(
        faces.len(),
        shared_matrix_len(n),
        "chang_cooper: shared length"
    );
    let (wa, wb) = faces.split_at(n + 1);
    let g = &mut work.g;
    g.resize(n, 0.0);
    // Row 0 (lower face is the wall: a_0 = b_0 = 0).
    let r = 1.0 / (1.0 + wa[1]);
    g[0] = wb[1] * r;
    for pc in &mut p[..nb] {
        *pc *= r;
    }
    for j in 1..n {
        let (al, ah, bl, bh) = (wa[j], wa[j + 1], wb[j], wb[j + 1]);
        let m = 1.0 + ah + bl - al * g[j - 1];
        let r = 1.0 / m;
        g[j] = bh * r;
        let (pp, pc) = p[(j - 1) * nb..(j + 1) * nb].split_at_mut(nb);
        for (pc, &pp) in pc.iter_mut().zip(pp.iter()) {
            *pc = (*pc + al * pp) * r;
        }
    }
    for j in (0..n - 1).rev() {
        let gj = g[j];
        let (pc, pn) = p[j * nb..(j + 2) * nb].split_at_mut(nb);
        for (pc, &pn) in pc.iter_mut().zip(pn.iter()) {
            *pc += gj * pn;
        }
    }
}
