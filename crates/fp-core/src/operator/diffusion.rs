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
    /// One lane's faces, `n + 1` values (the uniform path's theta).
    column: Vec<f64>,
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
    // The same `D` at every interior face (additive noise): every lane solves the same
    // system, so its pivots are formed once per row.
    if let Some(d0) = super::same_value(&d[nb..n * nb]) {
        diffuse_uniform(p, n, nb, d0, dw, dt, work);
    } else {
        diffuse_lanes(p, n, nb, d, dw, dt, work);
    }
}

/// Rows `i - 1`, `i`, `i + 1` of an `(n x nb)` block, row `i` itself standing in for a
/// neighbour beyond a wall (whose face carries nothing).
#[inline(always)]
fn row_and_neighbours(p: &[f64], n: usize, nb: usize, i: usize) -> (&[f64], &[f64], &[f64]) {
    let x = &p[i * nb..(i + 1) * nb];
    let pm = if i > 0 { &p[(i - 1) * nb..i * nb] } else { x };
    let pp = if i + 1 < n {
        &p[(i + 1) * nb..(i + 2) * nb]
    } else {
        x
    };
    (pm, x, pp)
}

/// [`diffuse_implicit`] lane by lane: each lane's theta, pivots and factors of its own.
fn diffuse_lanes(
    p: &mut [f64],
    n: usize,
    nb: usize,
    d: &[f64],
    dw: f64,
    dt: f64,
    work: &mut DiffusionWork,
) {
    let lam = dt / (dw * dw);
    let DiffusionWork {
        rhs,
        g,
        theta,
        zeros,
        ..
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
    // Explicit half: rhs = p + (1 - theta) dt L p. Implicit half:
    // -t lo p_{i-1} + (1 + t (lo + hi)) p_i - t hi p_{i+1} = rhs_i, forward sweep
    // g_i = t hi / m_i, y_i = (rhs_i + t lo y_{i-1}) / m_i. Both in one pass over the rows
    // (the sweep of row i needs row i - 1 of the sweep and row i of the explicit half).
    for i in 0..n {
        let (lo, hi) = (face(i), face(i + 1));
        let (pm, x, pp) = row_and_neighbours(p, n, nb, i);
        let ex = |l: usize| {
            let e = lam * (1.0 - theta[l]);
            x[l] + e * (hi[l] * (pp[l] - x[l]) - lo[l] * (x[l] - pm[l]))
        };
        if i == 0 {
            let (gc, yc) = (&mut g[..nb], &mut rhs[..nb]);
            for l in 0..nb {
                let th = lam * theta[l] * hi[l];
                let inv = 1.0 / (1.0 + th);
                gc[l] = th * inv;
                yc[l] = ex(l) * inv;
            }
        } else {
            let (gp, gc) = g[(i - 1) * nb..(i + 1) * nb].split_at_mut(nb);
            let (yp, yc) = rhs[(i - 1) * nb..(i + 1) * nb].split_at_mut(nb);
            for l in 0..nb {
                let t = lam * theta[l];
                let (a, c) = (t * lo[l], t * hi[l]);
                let inv = 1.0 / (1.0 + a + c - a * gp[l]);
                gc[l] = c * inv;
                yc[l] = (ex(l) + a * yp[l]) * inv;
            }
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

/// [`diffuse_implicit`] with the same `D = d0` at every interior face: the theta, the
/// pivots `m_i` and the factors `g_i` are the same in every lane, so they are formed once
/// per row (one division per row instead of one per cell); each lane then runs the
/// substitutions. Every value is computed by the same operations as in the general loop,
/// so the result is bitwise the same (tested).
fn diffuse_uniform(
    p: &mut [f64],
    n: usize,
    nb: usize,
    d0: f64,
    dw: f64,
    dt: f64,
    work: &mut DiffusionWork,
) {
    let lam = dt / (dw * dw);
    let DiffusionWork {
        rhs,
        g,
        theta,
        column,
        ..
    } = work;
    // The theta of one lane, which every lane shares.
    column.clear();
    column.resize(n + 1, d0);
    lane_theta(column, n, 1, dw, dt, theta);
    let theta = theta[0];
    let e = lam * (1.0 - theta);
    let t = lam * theta;
    let face = |f: usize| if f == 0 || f == n { 0.0 } else { d0 };
    rhs.resize(n * nb, 0.0);
    // One factor per row here. Each row's explicit half and its forward sweep in one
    // pass (the sweep of row i needs rows i - 1 of the sweep and i of the explicit half).
    g.resize(n, 0.0);
    for i in 0..n {
        let (lo, hi) = (face(i), face(i + 1));
        let (pm, x, pp) = row_and_neighbours(p, n, nb, i);
        if i == 0 {
            let th = t * face(1);
            let inv = 1.0 / (1.0 + th);
            g[0] = th * inv;
            for (((r, &x), &pm), &pp) in rhs[..nb].iter_mut().zip(x).zip(pm).zip(pp) {
                *r = (x + e * (hi * (pp - x) - lo * (x - pm))) * inv;
            }
        } else {
            let (a, c) = (t * face(i), t * face(i + 1));
            let inv = 1.0 / (1.0 + a + c - a * g[i - 1]);
            g[i] = c * inv;
            let (yp, yc) = rhs[(i - 1) * nb..(i + 1) * nb].split_at_mut(nb);
            for ((((r, &x), &pm), &pp), &yp) in yc.iter_mut().zip(x).zip(pm).zip(pp).zip(&*yp) {
                *r = (x + e * (hi * (pp - x) - lo * (x - pm)) + a * yp) * inv;
            }
        }
    }
    p[(n - 1) * nb..].copy_from_slice(&rhs[(n - 1) * nb..]);
    for i in (0..n - 1).rev() {
        let (pc, pn) = p[i * nb..(i + 2) * nb].split_at_mut(nb);
        let gi = g[i];
        for ((pc, &yc), &pn) in pc.iter_mut().zip(&rhs[i * nb..(i + 1) * nb]).zip(pn.iter()) {
            *pc = yc + gi * pn;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pivot-per-row path gives bitwise what the lane-by-lane path gives for a
    /// uniform `D`, for a theta of 1/2 and for a raised theta (a step past the explicit
    /// half's positivity limit), on a ragged block.
    #[test]
    fn uniform_path_is_bitwise_the_lane_path() {
        let (n, nb, dw) = (23usize, 7usize, 0.3);
        let d = vec![0.37; (n + 1) * nb];
        let p0: Vec<f64> = (0..n * nb)
            .map(|c| {
                (-(((c / nb) as f64 - 9.0) / 4.0).powi(2)).exp() * (1.0 + 0.1 * (c % nb) as f64)
            })
            .collect();
        for dt in [0.01, 5.0] {
            let lam = dt / (dw * dw);
            let (mut a, mut b) = (p0.clone(), p0.clone());
            diffuse_implicit(&mut a, n, nb, &d, dw, dt, &mut DiffusionWork::default());
            diffuse_lanes(&mut b, n, nb, &d, dw, dt, &mut DiffusionWork::default());
            // dt = 5 is past the limit `lam (D + D) <= 2`, so theta is raised there.
            assert_eq!(lam * (0.37 + 0.37) > 2.0, dt > 1.0);
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "dt {dt}: the uniform path differs"
            );
            assert!(
                a.iter().zip(&p0).any(|(x, y)| x != y),
                "dt {dt}: nothing diffused"
            );
        }
    }
}
