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

/// Scratch buffers of the diffusion kernel.
#[derive(Debug, Default, Clone)]
pub struct DiffusionWork {
    rhs: Vec<f64>,
    g: Vec<f64>,
    theta: Vec<f64>,
}

/// The theta each lane of an `(n x nb)` block uses for step `dt` (see the module docs).
pub fn lane_theta(d: &[f64], n: usize, nb: usize, dw: f64, dt: f64, out: &mut Vec<f64>) {
    out.clear();
    out.resize(nb, 0.5);
    let lam = dt / (dw * dw);
    for i in 0..n {
        for l in 0..nb {
            let lo = if i == 0 { 0.0 } else { d[i * nb + l] };
            let hi = if i + 1 == n { 0.0 } else { d[(i + 1) * nb + l] };
            let s = lam * (lo + hi);
            if s > 2.0 {
                out[l] = out[l].max(1.0 - 1.0 / s);
            }
        }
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
    let DiffusionWork { rhs, g, theta } = work;
    lane_theta(d, n, nb, dw, dt, theta);
    rhs.resize(n * nb, 0.0);
    g.resize(n * nb, 0.0);
    // Face coefficient times lambda, walls zero.
    let face = |f: usize, l: usize| -> f64 {
        if f == 0 || f == n {
            0.0
        } else {
            lam * d[f * nb + l]
        }
    };
    // Explicit half.
    for i in 0..n {
        for l in 0..nb {
            let (lo, hi) = (face(i, l), face(i + 1, l));
            let pm = if i > 0 { p[(i - 1) * nb + l] } else { 0.0 };
            let pp = if i + 1 < n { p[(i + 1) * nb + l] } else { 0.0 };
            let x = p[i * nb + l];
            let e = 1.0 - theta[l];
            rhs[i * nb + l] = x + e * (hi * (pp - x) - lo * (x - pm));
        }
    }
    // Implicit half: -t lo p_{i-1} + (1 + t (lo + hi)) p_i - t hi p_{i+1} = rhs_i.
    for l in 0..nb {
        let t = theta[l];
        let hi = t * face(1, l);
        let m = 1.0 + hi;
        g[l] = hi / m;
        rhs[l] /= m;
    }
    for i in 1..n {
        for l in 0..nb {
            let t = theta[l];
            let (lo, hi) = (t * face(i, l), t * face(i + 1, l));
            let m = 1.0 + lo + hi - lo * g[(i - 1) * nb + l];
            g[i * nb + l] = hi / m;
            rhs[i * nb + l] = (rhs[i * nb + l] + lo * rhs[(i - 1) * nb + l]) / m;
        }
    }
    for i in (0..n - 1).rev() {
        for l in 0..nb {
            rhs[i * nb + l] += g[i * nb + l] * rhs[(i + 1) * nb + l];
        }
    }
    p.copy_from_slice(rhs);
}
