//! Implicit central diffusion along a velocity axis, theta-method (the diffusion half of
//! stages 3 and 4 of the `high_order` scheme).
//!
//! **Equation.** `p_t = (D p_w)_w` with `D >= 0` given at the faces, zero flux at both
//! walls (the Itô drift correction `-D_w` is carried by the drift stage).
//!
//! **Discretization.** `(L p)_i = [D_{i+1/2} (p_{i+1} - p_i) - D_{i-1/2} (p_i - p_{i-1})] / dw^2`
//! (second order), wall faces carrying nothing, and the theta-method
//! `(I - theta dt L) p^{n+1} = (I + (1 - theta) dt L) p^n`, one tridiagonal system per
//! line (Thomas algorithm, no pivoting needed: the matrix is strictly diagonally
//! dominant). `theta = 1/2` (Crank–Nicolson, second order in time) on every line where
//! that keeps the explicit half positive; on a line where
//! `dt (D_{i-1/2} + D_{i+1/2}) / dw^2 > 2` for some cell, `theta` is raised to
//! `1 - dw^2 / (dt max_i (D_{i-1/2} + D_{i+1/2}))`, which is the smallest value that keeps
//! it positive (towards implicit Euler for very large steps).
//!
//! **Positivity, conservation.** `I - theta dt L` is an M-matrix (inverse non-negative)
//! and `I + (1 - theta) dt L` is non-negative by the choice of `theta`, so `p >= 0` is kept
//! for every `dt`; both have unit column sums, so mass is conserved to round-off.
//!
//! References: J. Crank, P. Nicolson, Proc. Camb. Phil. Soc. 43 (1947) 50–67;
//! W. Hundsdorfer, J. Verwer, *Numerical Solution of Time-Dependent
//! Advection–Diffusion–Reaction Equations*, Springer 2003, §I.2 and §IV.

/// Order in the cell size this operator is built for: central second differences, second
/// order in space; Crank–Nicolson, second order in time where it keeps positivity (first
/// order on the lines that need a larger theta).
pub const SPACE_ORDER: f64 = 2.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 2.0;

/// Scratch buffers of the diffusion kernel.
#[derive(Debug, Default, Clone)]
pub struct DiffusionWork {
    rhs: Vec<f64>,
    g: Vec<f64>,
    theta: Vec<f64>,
    zeros: Vec<f64>,
}

/// The theta each lane of an `(n x nb)` block uses for step `dt` (see the module docs).
pub fn lane_theta(d: &[f64], n: usize, nb: usize, dw: f64, dt: f64, out: &mut Vec<f64>) {
    // Largest lambda (D_lo + D_hi) per lane, row by row (vectorizes); walls carry nothing.
    out.clear();
    out.resize(nb, 0.0);
    let lam = dt / (dw * dw);
    for i in 0..n {
        let (lo, hi) = (&d[i * nb..(i + 1) * nb], &d[(i + 1) * nb..(i + 2) * nb]);
        // Wall rows are never read (they may hold anything).
        if i == 0 {
            for (o, &h) in out.iter_mut().zip(hi) {
                *o = o.max(lam * h);
            }
        } else if i + 1 == n {
            for (o, &l) in out.iter_mut().zip(lo) {
                *o = o.max(lam * l);
            }
        } else {
            for ((o, &l), &h) in out.iter_mut().zip(lo).zip(hi) {
                *o = o.max(lam * (l + h));
            }
        }
    }
    for o in out.iter_mut() {
        *o = if *o > 2.0 { 1.0 - 1.0 / *o } else { 0.5 };
    }
}

/// One theta-method step of length `dt` on an `(n x nb)` block along its outer axis, with
/// `d[f * nb + l]` the diffusion at face `f` (`0..=n`, walls ignored).
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn diffuse_implicit(
    p: &mut [f64],
    n: usize,
    nb: usize,
    d: &[f64],
    dw: f64,
    dt: f64,
    work: &mut DiffusionWork,
) {
    assert_eq!(p.len(), n * nb, "diffusion: block length");
    assert!(d.len() >= (n + 1) * nb, "diffusion: face coefficients");
    if n < 2 || dt == 0.0 {
        return;
    }
    let lam = dt / (dw * dw);
    let DiffusionWork {
        rhs,
        g,
        theta,
        zeros,
    } = work;
    lane_theta(d, n, nb, dw, dt, theta);
    rhs.resize(n * nb, 0.0);
    g.resize(n * nb, 0.0);
    zeros.clear();
    zeros.resize(nb, 0.0);
    // Face `f` coefficients (times lambda are applied in the loops); walls read zeros.
    let face = |f: usize| -> &[f64] {
        if f == 0 || f == n {
            zeros
        } else {
            &d[f * nb..(f + 1) * nb]
        }
    };
    // Explicit half: rhs = p + (1 - theta) dt L p.
    for i in 0..n {
        let (lo, hi) = (face(i), face(i + 1));
        let x = &p[i * nb..(i + 1) * nb];
        let pm = if i > 0 { &p[(i - 1) * nb..i * nb] } else { x };
        let pp = if i + 1 < n {
            &p[(i + 1) * nb..(i + 2) * nb]
        } else {
            x
        };
        let r = &mut rhs[i * nb..(i + 1) * nb];
        for l in 0..nb {
            let e = lam * (1.0 - theta[l]);
            r[l] = x[l] + e * (hi[l] * (pp[l] - x[l]) - lo[l] * (x[l] - pm[l]));
        }
    }
    // Implicit half: -t lo p_{i-1} + (1 + t (lo + hi)) p_i - t hi p_{i+1} = rhs_i,
    // forward sweep g_i = t hi / m_i, y_i = (rhs_i + t lo y_{i-1}) / m_i.
    {
        let hi = face(1);
        for l in 0..nb {
            let th = lam * theta[l] * hi[l];
            let inv = 1.0 / (1.0 + th);
            g[l] = th * inv;
            rhs[l] *= inv;
        }
    }
    for i in 1..n {
        let (lo, hi) = (face(i), face(i + 1));
        let (gp, gc) = g[(i - 1) * nb..(i + 1) * nb].split_at_mut(nb);
        let (yp, yc) = rhs[(i - 1) * nb..(i + 1) * nb].split_at_mut(nb);
        for l in 0..nb {
            let t = lam * theta[l];
            let (a, c) = (t * lo[l], t * hi[l]);
            let inv = 1.0 / (1.0 + a + c - a * gp[l]);
            gc[l] = c * inv;
            yc[l] = (yc[l] + a * yp[l]) * inv;
        }
    }
    // Back substitution straight into `p`: p_i = y_i + g_i p_{i+1}.
    p[(n - 1) * nb..].copy_from_slice(&rhs[(n - 1) * nb..]);
    for i in (0..n - 1).rev() {
        let (pc, pn) = p[i * nb..(i + 2) * nb].split_at_mut(nb);
        let (yc, gi) = (&rhs[i * nb..(i + 1) * nb], &g[i * nb..(i + 1) * nb]);
        for l in 0..nb {
            pc[l] = yc[l] + gi[l] * pn[l];
        }
    }
}
