//! Explicit cross diffusion `D34` in the velocity plane (stage 5).
//!
//! **Equation.** `p_t = 2 d^2 (D34 p) / (d omega_h d omega_k)`.
//!
//! **Discretization.** The paper's central mixed difference applied to `q = D34 p`:
//!
//! ```text
//! p_{i,j} += dt 2 [ q_{i+1,j+1} - q_{i+1,j-1} - q_{i-1,j+1} + q_{i-1,j-1} ] / (4 dwh dwk)
//! ```
//!
//! with `q = 0` beyond the velocity walls.
//!
//! **Stability.** The stage is sub-cycled into `n = ceil(2 max|D34| dt / (dwh dwk))` steps
//! so the total stencil weight per sub-step, `2 |D34| dt_sub / (dwh dwk)`, is at most 1.
//! The mixed difference is not monotone: on its own it can create small negative values,
//! and at the walls the truncated stencil moves mass in or out. Both are measured by the
//! solver (minimum density, mass before renormalization) and reported, never hidden.
//!
//! **Order.** Second order in the cell sizes, first order in time.
//!
//! Reference: the paper's stage equation; for the positivity issue of the mixed
//! derivative see J. Douglas, J. E. Gunn, Numer. Math. 6 (1964) 428–453 and the
//! discussion in W. Hundsdorfer, J. Verwer, *Numerical Solution of Time-Dependent
//! Advection–Diffusion–Reaction Equations*, Springer 2003, §III.

/// Order in the cell size this operator is built for: central mixed difference, second
/// order in the cell sizes; explicit Euler sub-steps, first order in time (the positive
/// diagonal part is SSP-RK2, second order).
pub const SPACE_ORDER: f64 = 2.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 1.0;

/// Number of explicit sub-steps for the largest `|D34|` of a plane.
#[inline]
pub fn cross_substeps(max_abs_d34: f64, dt: f64, dwh: f64, dwk: f64) -> usize {
    ((2.0 * max_abs_d34 * dt / (dwh * dwk)).ceil() as usize).max(1)
}

/// Apply the explicit cross-diffusion stage of length `dt` to one `(nwh x nwk)` plane
/// (`omega_k` contiguous), with `D34` at the cell centres. Returns the sub-step count
/// (0 when `D34` vanishes on the plane).
///
/// # Panics
/// If the slices do not have `nwh * nwk` entries.
#[track_caller]
pub fn cross_diffusion_explicit(
    p: &mut [f64],
    nwh: usize,
    nwk: usize,
    d34: &[f64],
    dwh: f64,
    dwk: f64,
    dt: f64,
    q: &mut Vec<f64>,
) -> usize {
    assert_eq!(p.len(), nwh * nwk);
    assert_eq!(d34.len(), nwh * nwk);
    let dmax = d34.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if dmax == 0.0 || nwh < 2 || nwk < 2 || dt == 0.0 {
        return 0;
    }
    let ns = cross_substeps(dmax, dt, dwh, dwk);
    let k = 2.0 * (dt / ns as f64) / (4.0 * dwh * dwk);
    // q with a ring of zeros: (nwh + 2) x (nwk + 2).
    let w = nwk + 2;
    q.clear();
    q.resize((nwh + 2) * w, 0.0);
    for _ in 0..ns {
        for i in 0..nwh {
            let row = &mut q[(i + 1) * w + 1..(i + 1) * w + 1 + nwk];
            let pr = &p[i * nwk..(i + 1) * nwk];
            let dr = &d34[i * nwk..(i + 1) * nwk];
            for j in 0..nwk {
                row[j] = dr[j] * pr[j];
            }
        }
        for i in 0..nwh {
            let up = &q[(i + 2) * w..(i + 3) * w];
            let dn = &q[i * w..(i + 1) * w];
            let pr = &mut p[i * nwk..(i + 1) * nwk];
            for j in 0..nwk {
                pr[j] += k * (up[j + 2] - up[j] - dn[j + 2] + dn[j]);
            }
        }
    }
    ns
}

/// Coefficients of the positive (diagonal) cross-diffusion splitting of one velocity
/// plane, from [`split_cross_diffusion`].
#[derive(Debug, Clone, Default)]
pub struct CrossSplit {
    /// `beta` at cells where `D34 > 0` (diffusion along the `(+1, +1)` diagonal), else 0.
    pub beta_pp: Vec<f64>,
    /// `beta` at cells where `D34 < 0` (along the `(+1, -1)` diagonal), else 0.
    pub beta_pm: Vec<f64>,
    /// What the diagonal cannot carry, `sign(D34) (|D34| - beta)`: handled by the central
    /// mixed difference ([`cross_diffusion_explicit`]); zero when the positivity
    /// condition holds.
    pub residual: Vec<f64>,
    /// Cells where the positivity condition failed (`residual != 0`).
    pub violations: usize,
    /// `beta` at every cell (scratch of the splitting).
    pub beta: Vec<f64>,
}

/// Positive splitting of the velocity-plane diffusion (`high_order` scheme):
///
/// ```text
/// D33 p_hh + 2 D34 p_hk + D44 p_kk
///   = (D33 - beta dwh/dwk) p_hh + (D44 - beta dwk/dwh) p_kk
///     + beta / (dwh dwk) * (second difference along the cell diagonal)
/// ```
///
/// with `beta = |D34|`, the diagonal being `(+1, +1)` for `D34 > 0` and `(+1, -1)` for
/// `D34 < 0` (Taylor expansion of the diagonal second difference). Every part is a
/// positive operator exactly when the reduced axis coefficients stay `>= 0`, i.e.
/// `|D34| <= D33 dwk/dwh` and `|D34| <= D44 dwh/dwk` (the noise correlation is not too
/// strong for the cell aspect ratio). Where that fails, `beta` is capped at the largest
/// admissible value and the rest goes to `residual`.
///
/// `dh`, `dk` (the axis diffusions at the faces, [`crate::model::PlaneCoeffs`] layout)
/// are reduced in place; `bh`, `bk` get the matching Itô correction
/// `+ (dwh/dwk) d beta / d omega_h` (zero when `D` does not vary with the velocities).
#[allow(clippy::too_many_arguments)]
pub fn split_cross_diffusion(
    nwh: usize,
    nwk: usize,
    d34: &[f64],
    bh: &mut [f64],
    dh: &mut [f64],
    bk: &mut [f64],
    dk: &mut [f64],
    dwh: f64,
    dwk: f64,
    out: &mut CrossSplit,
) {
    let pl = nwh * nwk;
    for v in [&mut out.beta_pp, &mut out.beta_pm, &mut out.residual] {
        v.clear();
        v.resize(pl, 0.0);
    }
    out.violations = 0;
    if nwh < 2 || nwk < 2 {
        return;
    }
    let (rh, rk) = (dwh / dwk, dwk / dwh);
    let beta = &mut out.beta;
    beta.clear();
    beta.resize(pl, 0.0);
    for i in 0..nwh {
        for j in 0..nwk {
            let c = i * nwk + j;
            let a = d34[c].abs();
            if a == 0.0 {
                continue;
            }
            let mut cap_h = f64::INFINITY;
            if i > 0 {
                cap_h = cap_h.min(dh[i * nwk + j]);
            }
            if i + 1 < nwh {
                cap_h = cap_h.min(dh[(i + 1) * nwk + j]);
            }
            let mut cap_k = f64::INFINITY;
            if j > 0 {
                cap_k = cap_k.min(dk[j * nwh + i]);
            }
            if j + 1 < nwk {
                cap_k = cap_k.min(dk[(j + 1) * nwh + i]);
            }
            let b = a.min(cap_h / rh).min(cap_k / rk).max(0.0);
            beta[c] = b;
            if b < a {
                out.residual[c] = d34[c].signum() * (a - b);
                out.violations += 1;
            }
            if d34[c] > 0.0 {
                out.beta_pp[c] = b;
            } else {
                out.beta_pm[c] = b;
            }
        }
    }
    reduce_axis_diffusions(nwh, nwk, beta, rh, beta, rk, bh, dh, bk, dk, dwh, dwk);
}

/// Take what another stencil carries out of the axis diffusions: at every interior face
/// the axis coefficient loses `scale * (r_- + r_+) / 2` (the face mean of the per-cell
/// reduction `scale * r`, clipped at 0) and the drift gains the Itô term
/// `scale * (r_+ - r_-) / dw` (zero when the reduction does not vary with the velocity).
/// `r_h`, `r_k` are per cell (`omega_k` contiguous); faces in
/// [`crate::model::PlaneCoeffs`] layout.
#[allow(clippy::too_many_arguments)]
pub(crate) fn reduce_axis_diffusions(
    nwh: usize,
    nwk: usize,
    r_h: &[f64],
    scale_h: f64,
    r_k: &[f64],
    scale_k: f64,
    bh: &mut [f64],
    dh: &mut [f64],
    bk: &mut [f64],
    dk: &mut [f64],
    dwh: f64,
    dwk: f64,
) {
    for f in 1..nwh {
        for l in 0..nwk {
            let (bm, bp) = (r_h[(f - 1) * nwk + l], r_h[f * nwk + l]);
            dh[f * nwk + l] = (dh[f * nwk + l] - scale_h * 0.5 * (bm + bp)).max(0.0);
            bh[f * nwk + l] += scale_h * (bp - bm) / dwh;
        }
    }
    for f in 1..nwk {
        for l in 0..nwh {
            let (bm, bp) = (r_k[l * nwk + f - 1], r_k[l * nwk + f]);
            dk[f * nwh + l] = (dk[f * nwh + l] - scale_k * 0.5 * (bm + bp)).max(0.0);
            bk[f * nwh + l] += scale_k * (bp - bm) / dwk;
        }
    }
}

/// Sub-steps the diagonal stage takes: `n = ceil(2 max beta dt / (dwh dwk))`.
pub fn diagonal_substeps(split: &CrossSplit, dt: f64, dwh: f64, dwk: f64) -> usize {
    let bmax = split
        .beta_pp
        .iter()
        .chain(&split.beta_pm)
        .fold(0.0f64, |m, &v| m.max(v));
    ((2.0 * bmax * dt / (dwh * dwk)).ceil() as usize).max(1)
}

/// The diagonal part of [`split_cross_diffusion`] for `dt` on one plane, in flux form:
/// between diagonal neighbours `x`, `y` the flux `dt / (dwh dwk) (beta_x p_x - beta_y p_y)`
/// moves mass from `x` to `y` (pairs beyond the walls do not exist: zero flux).
/// Time: SSP-RK2 (Heun), second order, sub-cycled so that every Euler stage keeps
/// `2 beta dt_sub / (dwh dwk) <= 1`, under which each stage — each cell loses at most
/// that fraction of its mass — and their convex combination are non-negative. Mass is
/// conserved to round-off. Returns the sub-step count (0 when `beta` vanishes).
///
/// Reference: the positive-stencil construction for mixed derivatives, e.g.
/// Hundsdorfer & Verwer (2003) §III.6.
#[allow(clippy::too_many_arguments)]
pub fn cross_diffusion_diagonal(
    p: &mut [f64],
    nwh: usize,
    nwk: usize,
    split: &CrossSplit,
    dwh: f64,
    dwk: f64,
    dt: f64,
    work: &mut Vec<f64>,
) -> usize {
    assert_eq!(p.len(), nwh * nwk);
    let any = split.beta_pp.iter().chain(&split.beta_pm).any(|&b| b > 0.0);
    if !any || nwh < 2 || nwk < 2 || dt == 0.0 {
        return 0;
    }
    let ns = diagonal_substeps(split, dt, dwh, dwk);
    let k = dt / ns as f64 / (dwh * dwk);
    let pl = nwh * nwk;
    work.clear();
    work.resize(3 * pl, 0.0);
    let (p0, rest) = work.split_at_mut(pl);
    let (p1, p2) = rest.split_at_mut(pl);
    let (bpp, bpm) = (&split.beta_pp, &split.beta_pm);
    let euler = |src: &[f64], dst: &mut [f64]| {
        dst.copy_from_slice(src);
        for i in 0..nwh - 1 {
            let (x0, y0) = (i * nwk, (i + 1) * nwk);
            let (top, bot) = dst[x0..y0 + nwk].split_at_mut(nwk);
            let (sx, sy) = (&src[x0..x0 + nwk], &src[y0..y0 + nwk]);
            // (+1, +1) pairs: (i, j) -- (i + 1, j + 1).
            let (bx, by) = (&bpp[x0..x0 + nwk], &bpp[y0..y0 + nwk]);
            for j in 0..nwk - 1 {
                let g = k * (bx[j] * sx[j] - by[j + 1] * sy[j + 1]);
                top[j] -= g;
                bot[j + 1] += g;
            }
            // (+1, -1) pairs: (i, j + 1) -- (i + 1, j).
            let (bx, by) = (&bpm[x0..x0 + nwk], &bpm[y0..y0 + nwk]);
            for j in 0..nwk - 1 {
                let g = k * (bx[j + 1] * sx[j + 1] - by[j] * sy[j]);
                top[j + 1] -= g;
                bot[j] += g;
            }
        }
    };
    for _ in 0..ns {
        p0.copy_from_slice(p);
        euler(p0, p1);
        euler(p1, p2);
        for ((x, &a), &c) in p.iter_mut().zip(p0.iter()).zip(p2.iter()) {
            *x = 0.5 * (a + c);
        }
    }
    ns
}
