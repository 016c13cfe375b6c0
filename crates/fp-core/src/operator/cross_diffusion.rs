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

use super::same_value;
use crate::layout::{max_fixed_by, transpose};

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
    let dmax = max_fixed_by(d34, f64::abs);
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
            // Exact-length slices: the loop carries no bounds checks and vectorizes.
            let (up0, up2) = (&q[(i + 2) * w..][..nwk], &q[(i + 2) * w + 2..][..nwk]);
            let (dn0, dn2) = (&q[i * w..][..nwk], &q[i * w + 2..][..nwk]);
            let pr = &mut p[i * nwk..(i + 1) * nwk];
            for j in 0..nwk {
                pr[j] += k * (up2[j] - up0[j] - dn2[j] + dn0[j]);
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
    /// The `omega_k` faces' cap on `beta` at every cell (scratch).
    cap: Vec<f64>,
    /// A transposed plane (scratch).
    scratch: Vec<f64>,
    /// What [`split_cross_diffusion_cached`] needs to reuse the last split.
    uniform: Option<UniformSplit>,
}

/// The last split of [`split_cross_diffusion_cached`] when its inputs were uniform: the
/// key it was computed for and what it did to the face coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
struct UniformSplit {
    /// `(nwh, nwk)` and the bits of `dwh`, `dwk`, `D34`, the interior `dh` and `dk`.
    key: ([usize; 2], [u64; 5]),
    /// The reduced interior `dh`, `dk`.
    dh: f64,
    dk: f64,
    /// What was added to the interior `bh`, `bk` (the Itô term of a uniform `beta`).
    bh: f64,
    bk: f64,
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
    out.violations = 0;
    if nwh < 2 || nwk < 2 {
        for v in [&mut out.beta_pp, &mut out.beta_pm, &mut out.residual] {
            v.clear();
            v.resize(pl, 0.0);
        }
        return;
    }
    // Below, every value of every buffer is written before it is read.
    for v in [&mut out.beta_pp, &mut out.beta_pm, &mut out.residual] {
        v.resize(pl, 0.0);
    }
    let (rh, rk) = (dwh / dwk, dwk / dwh);
    let CrossSplit {
        beta_pp,
        beta_pm,
        residual,
        violations,
        beta,
        cap,
        scratch,
        uniform: _,
    } = out;
    // The cap from the omega_k faces, min(D44 at the cell's two faces) (one face at a
    // wall), row by row in the faces' layout (lanes along omega_h), then transposed to
    // the cells' layout.
    scratch.resize(pl, 0.0);
    for j in 0..nwk {
        let row = &mut scratch[j * nwh..(j + 1) * nwh];
        row.fill(f64::INFINITY);
        if j > 0 {
            min_into(row, &dk[j * nwh..(j + 1) * nwh]);
        }
        if j + 1 < nwk {
            min_into(row, &dk[(j + 1) * nwh..(j + 2) * nwh]);
        }
    }
    cap.resize(pl, 0.0);
    transpose(scratch, cap, nwk, nwh);
    beta.resize(pl, 0.0);
    // The omega_h faces' cap of one row of cells.
    let cap_h = &mut scratch[..nwk];
    let mut n_viol = 0usize;
    for i in 0..nwh {
        cap_h.fill(f64::INFINITY);
        if i > 0 {
            min_into(cap_h, &dh[i * nwk..(i + 1) * nwk]);
        }
        if i + 1 < nwh {
            min_into(cap_h, &dh[(i + 1) * nwk..(i + 2) * nwk]);
        }
        let r = i * nwk..(i + 1) * nwk;
        let (d, ck) = (&d34[r.clone()], &cap[r.clone()]);
        let (be, pp) = (&mut beta[r.clone()], &mut beta_pp[r.clone()]);
        let (pm, res) = (&mut beta_pm[r.clone()], &mut residual[r]);
        for l in 0..nwk {
            let a = d[l].abs();
            let b = a.min(cap_h[l] / rh).min(ck[l] / rk).max(0.0);
            // Cells without a cross term keep beta = 0.
            let some = a != 0.0;
            let short = some & (b < a);
            be[l] = if some { b } else { 0.0 };
            res[l] = if short { d[l].signum() * (a - b) } else { 0.0 };
            n_viol += usize::from(short);
            let up = d[l] > 0.0;
            pp[l] = if some & up { b } else { 0.0 };
            pm[l] = if some & !up { b } else { 0.0 };
        }
    }
    *violations = n_viol;
    reduce_axis_diffusions(
        nwh, nwk, beta, rh, beta, rk, bh, dh, bk, dk, dwh, dwk, scratch,
    );
}

/// [`split_cross_diffusion`], reusing the previous call's result on `out` when both
/// calls' coefficients are the same at every cell and interior face (additive noise: the
/// same `D` on every plane), bitwise the same.
///
/// The reuse reads the previous call's `beta_pp`, `beta_pm`, `residual` and `violations`
/// as they were left, so `out` must not be modified between calls; it is the crate's
/// scratch of one velocity pass.
#[allow(clippy::too_many_arguments)]
pub(crate) fn split_cross_diffusion_cached(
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
    let key = uniform_key(nwh, nwk, d34, dh, dk, dwh, dwk);
    if let (Some(key), Some(u)) = (key, out.uniform) {
        if u.key == key {
            dh[nwk..nwh * nwk].fill(u.dh);
            dk[nwh..nwk * nwh].fill(u.dk);
            bh[nwk..nwh * nwk].iter_mut().for_each(|b| *b += u.bh);
            bk[nwh..nwk * nwh].iter_mut().for_each(|b| *b += u.bk);
            return;
        }
    }
    split_cross_diffusion(nwh, nwk, d34, bh, dh, bk, dk, dwh, dwk, out);
    // Kept only when the result is uniform too (a uniform `beta`, so the Itô term is the
    // same at every face): then the faces' change is four numbers.
    out.uniform = key.and_then(|key| {
        // `reduce_axis_diffusions` adds `scale (r_+ - r_-) / dw` at every interior face,
        // formed here the same way from the two (equal) cell values beside it.
        let (r_lo, r_hi) = (same_value(&out.beta)?, out.beta[0]);
        Some(UniformSplit {
            key,
            dh: same_value(&dh[nwk..nwh * nwk])?,
            dk: same_value(&dk[nwh..nwk * nwh])?,
            bh: (dwh / dwk) * (r_hi - r_lo) / dwh,
            bk: (dwk / dwh) * (r_hi - r_lo) / dwk,
        })
    });
}

/// The key of [`split_cross_diffusion_cached`]'s reuse when a plane's coefficients are
/// uniform: the grid and the bits of `dwh`, `dwk`, `D34` and the interior `dh`, `dk`
/// (rows `1..n` of each axis' faces: the splitting neither reads nor changes the wall
/// rows).
#[allow(clippy::too_many_arguments)]
fn uniform_key(
    nwh: usize,
    nwk: usize,
    d34: &[f64],
    dh: &[f64],
    dk: &[f64],
    dwh: f64,
    dwk: f64,
) -> Option<([usize; 2], [u64; 5])> {
    if nwh < 2 || nwk < 2 {
        return None;
    }
    let bits = |xs: &[f64]| same_value(xs).map(f64::to_bits);
    Some((
        [nwh, nwk],
        [
            dwh.to_bits(),
            dwk.to_bits(),
            bits(&d34[..nwh * nwk])?,
            bits(&dh[nwk..nwh * nwk])?,
            bits(&dk[nwh..nwk * nwh])?,
        ],
    ))
}

/// `acc_l = min(acc_l, x_l)` with [`f64::min`]'s rule (a NaN loses).
#[inline]
fn min_into(acc: &mut [f64], x: &[f64]) {
    for (a, &v) in acc.iter_mut().zip(x) {
        *a = a.min(v);
    }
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
    scratch: &mut Vec<f64>,
) {
    for f in 1..nwh {
        let (rm, rp) = (&r_h[(f - 1) * nwk..f * nwk], &r_h[f * nwk..(f + 1) * nwk]);
        let (d, b) = (
            &mut dh[f * nwk..(f + 1) * nwk],
            &mut bh[f * nwk..(f + 1) * nwk],
        );
        for l in 0..nwk {
            let (bm, bp) = (rm[l], rp[l]);
            d[l] = (d[l] - scale_h * 0.5 * (bm + bp)).max(0.0);
            b[l] += scale_h * (bp - bm) / dwh;
        }
    }
    // The omega_k faces are rows of lanes along omega_h: r_k transposed to match.
    scratch.resize(nwh * nwk, 0.0);
    transpose(r_k, scratch, nwh, nwk);
    for f in 1..nwk {
        let (rm, rp) = (
            &scratch[(f - 1) * nwh..f * nwh],
            &scratch[f * nwh..(f + 1) * nwh],
        );
        let (d, b) = (
            &mut dk[f * nwh..(f + 1) * nwh],
            &mut bk[f * nwh..(f + 1) * nwh],
        );
        for l in 0..nwh {
            let (bm, bp) = (rm[l], rp[l]);
            d[l] = (d[l] - scale_k * 0.5 * (bm + bp)).max(0.0);
            b[l] += scale_k * (bp - bm) / dwk;
        }
    }
}

/// Sub-steps the diagonal stage takes: `n = ceil(2 max beta dt / (dwh dwk))`.
pub fn diagonal_substeps(split: &CrossSplit, dt: f64, dwh: f64, dwk: f64) -> usize {
    let bmax = max_fixed_by(&split.beta_pp, |v| v).max(max_fixed_by(&split.beta_pm, |v| v));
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
    // Every value is written before it is read.
    work.resize(2 * pl, 0.0);
    let (p1, p2) = work.split_at_mut(pl);
    let (bpp, bpm) = (&split.beta_pp, &split.beta_pm);
    let euler = |src: &[f64], dst: &mut [f64]| {
        dst.copy_from_slice(src);
        for i in 0..nwh - 1 {
            let (x0, y0) = (i * nwk, (i + 1) * nwk);
            let (top, bot) = dst[x0..y0 + nwk].split_at_mut(nwk);
            let (sx, sy) = (&src[x0..x0 + nwk], &src[y0..y0 + nwk]);
            // Every slice below has the length `m` of the pair loop, so the loops carry no
            // bounds checks and vectorize.
            let m = nwk - 1;
            // (+1, +1) pairs: (i, j) -- (i + 1, j + 1).
            let (bx, by) = (&bpp[x0..x0 + m], &bpp[y0 + 1..y0 + 1 + m]);
            let (sx0, sy1) = (&sx[..m], &sy[1..1 + m]);
            let (t, b) = (&mut top[..m], &mut bot[1..1 + m]);
            for j in 0..m {
                let g = k * (bx[j] * sx0[j] - by[j] * sy1[j]);
                t[j] -= g;
                b[j] += g;
            }
            // (+1, -1) pairs: (i, j + 1) -- (i + 1, j).
            let (bx, by) = (&bpm[x0 + 1..x0 + 1 + m], &bpm[y0..y0 + m]);
            let (sx1, sy0) = (&sx[1..1 + m], &sy[..m]);
            let (t, b) = (&mut top[1..1 + m], &mut bot[..m]);
            for j in 0..m {
                let g = k * (bx[j] * sx1[j] - by[j] * sy0[j]);
                t[j] -= g;
                b[j] += g;
            }
        }
    };
    // Heun in Shu–Osher form, p <- (p + E(E(p))) / 2; `p` is only read until the average.
    for _ in 0..ns {
        euler(p, p1);
        euler(p1, p2);
        for (x, &c) in p.iter_mut().zip(p2.iter()) {
            *x = 0.5 * (*x + c);
        }
    }
    ns
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The splitting cell by cell, as its doc states it (caps from the faces that
    /// exist, `beta = min(|D34|, caps)`, residual where it falls short), and the axis
    /// reduction face by face in the faces' own layout.
    #[allow(clippy::too_many_arguments)]
    fn split_by_cell(
        nwh: usize,
        nwk: usize,
        d34: &[f64],
        bh: &mut [f64],
        dh: &mut [f64],
        bk: &mut [f64],
        dk: &mut [f64],
        dwh: f64,
        dwk: f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>, usize) {
        let (rh, rk) = (dwh / dwk, dwk / dwh);
        let pl = nwh * nwk;
        let (mut pp, mut pm, mut res, mut beta) =
            (vec![0.0; pl], vec![0.0; pl], vec![0.0; pl], vec![0.0; pl]);
        let mut viol = 0;
        for i in 0..nwh {
            for j in 0..nwk {
                let c = i * nwk + j;
                let a = d34[c].abs();
                if a == 0.0 {
                    continue;
                }
                let mut cap_h = f64::INFINITY;
                for f in [i, i + 1] {
                    if f > 0 && f < nwh {
                        cap_h = cap_h.min(dh[f * nwk + j]);
                    }
                }
                let mut cap_k = f64::INFINITY;
                for f in [j, j + 1] {
                    if f > 0 && f < nwk {
                        cap_k = cap_k.min(dk[f * nwh + i]);
                    }
                }
                let b = a.min(cap_h / rh).min(cap_k / rk).max(0.0);
                beta[c] = b;
                if b < a {
                    res[c] = d34[c].signum() * (a - b);
                    viol += 1;
                }
                if d34[c] > 0.0 {
                    pp[c] = b;
                } else {
                    pm[c] = b;
                }
            }
        }
        for f in 1..nwh {
            for l in 0..nwk {
                let (bm, bp) = (beta[(f - 1) * nwk + l], beta[f * nwk + l]);
                dh[f * nwk + l] = (dh[f * nwk + l] - rh * 0.5 * (bm + bp)).max(0.0);
                bh[f * nwk + l] += rh * (bp - bm) / dwh;
            }
        }
        for f in 1..nwk {
            for l in 0..nwh {
                let (bm, bp) = (beta[l * nwk + f - 1], beta[l * nwk + f]);
                dk[f * nwh + l] = (dk[f * nwh + l] - rk * 0.5 * (bm + bp)).max(0.0);
                bk[f * nwh + l] += rk * (bp - bm) / dwk;
            }
        }
        (pp, pm, res, viol)
    }

    /// The row-wise (vectorized) splitting gives bitwise the cell-by-cell result on a
    /// plane that is not square, not a multiple of the vector width, and has cells with
    /// no cross term, both signs, and cells where the cap binds (violations).
    #[test]
    fn split_matches_the_cell_by_cell_definition_bitwise() {
        let (nwh, nwk) = (7, 5);
        let (dwh, dwk) = (0.3, 0.2);
        let pl = nwh * nwk;
        let d34: Vec<f64> = (0..pl)
            .map(|c| match c % 6 {
                0 => 0.0,
                1 => -0.04 - 0.001 * c as f64,
                2 => 0.5,
                _ => 0.01 * (c % 5) as f64 + 0.003,
            })
            .collect();
        let face = |len: usize, s: f64| -> Vec<f64> {
            (0..len)
                .map(|f| s * (0.05 + 0.01 * (f % 7) as f64))
                .collect()
        };
        let (bh0, dh0) = (face((nwh + 1) * nwk, -1.0), face((nwh + 1) * nwk, 1.0));
        let (bk0, dk0) = (face((nwk + 1) * nwh, 0.5), face((nwk + 1) * nwh, 1.3));
        let (mut bh, mut dh, mut bk, mut dk) = (bh0.clone(), dh0.clone(), bk0.clone(), dk0.clone());
        let mut split = CrossSplit::default();
        split_cross_diffusion(
            nwh, nwk, &d34, &mut bh, &mut dh, &mut bk, &mut dk, dwh, dwk, &mut split,
        );
        let (mut bh1, mut dh1, mut bk1, mut dk1) = (bh0, dh0, bk0, dk0);
        let (pp, pm, res, viol) = split_by_cell(
            nwh, nwk, &d34, &mut bh1, &mut dh1, &mut bk1, &mut dk1, dwh, dwk,
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            viol > 0 && viol < pl,
            "the case must have some violations: {viol}"
        );
        assert_eq!(split.violations, viol);
        assert_eq!(bits(&split.beta_pp), bits(&pp));
        assert_eq!(bits(&split.beta_pm), bits(&pm));
        assert_eq!(bits(&split.residual), bits(&res));
        for (a, b) in [(&bh, &bh1), (&dh, &dh1), (&bk, &bk1), (&dk, &dk1)] {
            assert_eq!(bits(a), bits(b));
        }
    }

    /// The cached split is the plain split bitwise, plane after plane on one scratch:
    /// uniform coefficients (the reuse), the same with other drifts and a cap that
    /// binds (violations), a plane that is not uniform in between (no reuse, and none
    /// of its values left for the next), and a uniform plane with NaN in a wall row
    /// (never read). Also checks that the reuse happens where it should.
    #[test]
    fn cached_split_is_the_plain_split_bitwise() {
        let (nwh, nwk) = (6, 9);
        let (dwh, dwk) = (0.3, 0.2);
        let pl = nwh * nwk;
        let fh = (nwh + 1) * nwk;
        let fk = (nwk + 1) * nwh;
        let ramp = |len: usize, s: f64| -> Vec<f64> {
            (0..len)
                .map(|f| s * (0.1 + 0.01 * (f % 5) as f64))
                .collect()
        };
        // (d34, dh, dk, drift scale, whether the split is reused)
        type Case = (Vec<f64>, Vec<f64>, Vec<f64>, f64, bool);
        let mut cases: Vec<Case> = vec![
            (vec![0.02; pl], vec![0.4; fh], vec![0.3; fk], 1.0, false),
            (vec![0.02; pl], vec![0.4; fh], vec![0.3; fk], -2.0, true),
            (vec![-0.9; pl], vec![0.4; fh], vec![0.3; fk], 1.0, false),
            (vec![-0.9; pl], vec![0.4; fh], vec![0.3; fk], 3.0, true),
            (ramp(pl, 0.1), vec![0.4; fh], vec![0.3; fk], 1.0, false),
            (vec![-0.9; pl], vec![0.4; fh], vec![0.3; fk], 1.0, false),
        ];
        let mut walls = (vec![-0.9; pl], vec![0.4; fh], vec![0.3; fk], 0.5, true);
        walls.1[..nwk].fill(f64::NAN);
        walls.2[nwk * nwh..].fill(f64::NAN);
        cases.push(walls);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut cached = CrossSplit::default();
        for (n, (d34, dh0, dk0, b, reused)) in cases.into_iter().enumerate() {
            let (bh0, bk0) = (ramp(fh, b), ramp(fk, -b));
            let (mut bh, mut dh, mut bk, mut dk) =
                (bh0.clone(), dh0.clone(), bk0.clone(), dk0.clone());
            let before = cached.uniform;
            split_cross_diffusion_cached(
                nwh,
                nwk,
                &d34,
                &mut bh,
                &mut dh,
                &mut bk,
                &mut dk,
                dwh,
                dwk,
                &mut cached,
            );
            assert_eq!(
                before.is_some() && before == cached.uniform,
                reused,
                "case {n}"
            );
            let (mut bh1, mut dh1, mut bk1, mut dk1) = (bh0, dh0, bk0, dk0);
            let mut plain = CrossSplit::default();
            split_cross_diffusion(
                nwh, nwk, &d34, &mut bh1, &mut dh1, &mut bk1, &mut dk1, dwh, dwk, &mut plain,
            );
            assert_eq!(cached.violations, plain.violations, "case {n}");
            assert_eq!(bits(&cached.beta_pp), bits(&plain.beta_pp), "case {n}");
            assert_eq!(bits(&cached.beta_pm), bits(&plain.beta_pm), "case {n}");
            assert_eq!(bits(&cached.residual), bits(&plain.residual), "case {n}");
            for (a, b) in [(&bh, &bh1), (&dh, &dh1), (&bk, &bk1), (&dk, &dk1)] {
                assert_eq!(bits(a), bits(b), "case {n}");
            }
        }
    }
}
