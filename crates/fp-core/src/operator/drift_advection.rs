//! Third-order upwind-biased drift advection along a velocity axis, SSP-RK2, positive
//! (the drift half of stages 3 and 4 of the `high_order` scheme).
//!
//! **Equation.** `p_t + (b p)_w = 0` with the effective drift `b = a - d_w D` given at the
//! faces (it varies along the line), zero flux through both walls.
//!
//! **Discretization.** Method of lines: `dp_i/dt = -(F_{i+1/2} - F_{i-1/2}) / dw` with
//! `F = b p_face` and the face value of the kappa = 1/3 upwind-biased reconstruction
//! (van Leer's kappa scheme, third order for smooth `p`):
//!
//! ```text
//! p_face = p_up + 1/2 [ 2/3 (p_down - p_up) + 1/3 (upwind difference) ]
//! ```
//!
//! (`p_up`, `p_down` the cells upwind and downwind of the face; beside a wall the missing
//! upwind neighbour is taken equal to the wall cell). Time: Heun's method in Shu–Osher
//! form (SSP-RK2), `p1 = E(p)`, `p2 = E(p1)`, `p <- (p + p2) / 2`, second order.
//!
//! **Positivity and conservation.** Each Euler stage `E` is the donor-cell (upwind) update
//! plus anti-diffusive fluxes limited as in [`remap`](super::remap) (Zalesak FCT with the
//! lower bound 0): the donor update is non-negative when every cell's outflow Courant
//! number `dt/dw (max(b_{i+1/2}, 0) + max(-b_{i-1/2}, 0))` is at most 1, so every stage,
//! and the convex SSP combination, is non-negative. The stage is sub-cycled to keep that
//! number below `0.8`. Fluxes telescope and the walls carry none: mass is conserved to
//! round-off. Non-negativity with conservation bounds the L1 norm, so the scheme is
//! stable; the limiter is inactive wherever the density is well above zero, so smooth
//! peaks are not clipped.
//!
//! References: B. van Leer, J. Comput. Phys. 32 (1979) 101–136 (kappa schemes);
//! C.-W. Shu, S. Osher, J. Comput. Phys. 77 (1988) 439–471 (SSP Runge–Kutta);
//! S. T. Zalesak, J. Comput. Phys. 31 (1979) 335–362.

use super::fct::{drain_ratio, limit_face_then_cell};
use crate::layout::max_into_by;

/// Order in the cell size this operator is built for: the kappa = 1/3 reconstruction is
/// third order in space, SSP-RK2 second order in time, where the positivity limiter is
/// inactive.
pub const SPACE_ORDER: f64 = 3.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 2.0;

/// Largest outflow Courant number of a sub-step.
pub const DRIFT_CFL: f64 = 0.8;

/// Scratch buffers of the drift-advection kernel.
#[derive(Debug, Default, Clone)]
pub struct DriftWork {
    /// The first stage's result `E(p)`.
    p1: Vec<f64>,
    /// The second stage's donor-cell values (its anti-diffusive fluxes go straight into
    /// Heun's average in `p`).
    q: Vec<f64>,
    /// Donor-cell fluxes of the previous and the current face (two rows).
    gl: Vec<f64>,
    /// Anti-diffusive face fluxes, all faces (limited in place, a face once both its cells'
    /// ratios are known).
    ga: Vec<f64>,
    /// The limiter's ratio per cell, with a zero ghost row at each wall.
    ratio: Vec<f64>,
    /// Per row of `ratio`, whether any of its ratios is not 1.
    limited: Vec<bool>,
}

/// Number of sub-steps the stage takes for `dt` on an `(n x nb)` block with face drifts
/// `b` (`(n + 1) * nb`, wall rows ignored).
pub fn drift_substeps(b: &[f64], n: usize, nb: usize, dw: f64, dt: f64) -> usize {
    // Outflow of cell i: max(b_{i+1}, 0) (not at the upper wall) + max(-b_i, 0) (not at
    // the lower wall); taken row by row into eight running maxima so the loop
    // vectorizes ([`max_into_by`]). Wall rows are never read (they may hold anything).
    let mut m8 = [0.0f64; 8];
    for i in 0..n {
        let (lo, hi) = (&b[i * nb..(i + 1) * nb], &b[(i + 1) * nb..(i + 2) * nb]);
        if i == 0 {
            max_into_by(&mut m8, hi, hi, |_, h| h);
        } else if i + 1 == n {
            max_into_by(&mut m8, lo, lo, |l, _| -l);
        } else {
            max_into_by(&mut m8, lo, hi, |l, h| h.max(0.0) + (-l).max(0.0));
        }
    }
    let cmax = m8.iter().fold(0.0f64, |m, &v| m.max(v));
    ((cmax * dt / dw / DRIFT_CFL).ceil() as usize).max(1)
}

/// Advect an `(n x nb)` block along its outer axis for `dt` with face drifts `b`
/// (`b[f * nb + l]`, faces `0..=n`, the wall faces `0` and `n` ignored). Returns the
/// number of sub-steps.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[track_caller]
pub fn advect_drift(
    p: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    dw: f64,
    dt: f64,
    work: &mut DriftWork,
) -> usize {
    advect_drift_kept(p, n, nb, b, dw, dt, &mut None, work)
}

/// [`advect_drift`] with the sub-step count kept by the caller: formed from the drifts
/// ([`drift_substeps`]) when `substeps` is `None`, reused as it is otherwise. A caller
/// that advects twice with the same drifts and step (the two halves of a Strang step)
/// forms it once; bitwise the same as two calls of `advect_drift`.
///
/// # Panics
/// If the slices do not match `n`, `nb`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub(crate) fn advect_drift_kept(
    p: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    dw: f64,
    dt: f64,
    substeps: &mut Option<usize>,
    work: &mut DriftWork,
) -> usize {
    assert_eq!(p.len(), n * nb, "drift advection: block length");
    assert!(b.len() >= (n + 1) * nb, "drift advection: face drifts");
    if n < 2 || dt == 0.0 {
        return 0;
    }
    let ns = *substeps.get_or_insert_with(|| drift_substeps(b, n, nb, dw, dt));
    // The sub-step's Courant number at a face is `c = lam b`, its weight `|c| / 2`;
    // formed where they are used, from the drifts.
    let lam = dt / ns as f64 / dw;
    let DriftWork {
        p1,
        q,
        gl,
        ga,
        ratio,
        limited,
    } = work;
    p1.resize(n * nb, 0.0);
    q.resize(n * nb, 0.0);
    for _ in 0..ns {
        // p1 = E(p); p = (p + E(p1)) / 2.
        euler_stage(p, p1, None, n, nb, b, lam, gl, ga, ratio, limited);
        euler_stage(p1, q, Some(p), n, nb, b, lam, gl, ga, ratio, limited);
    }
    ns
}

/// One limited forward-Euler stage `E(p)` (Zalesak, lower bound 0) in one pass over the
/// faces. At face `f`: its donor-cell and anti-diffusive fluxes, then cell `f - 1` (both
/// its faces known): its donor-cell value into `out` and its limiter ratio into `ratio`
/// row `f`; then face `f - 1`, whose two cells' ratios are known, is limited, and cell
/// `f - 2`, both of whose faces are, updated ([`super::fct::limit_face_then_cell`]), the
/// same step as the remap's limiter takes: into `out`, or with
/// `average` into Heun's average (`out` then keeps the donor values). Each value gets the
/// operations, in the order, of the textbook two-pass stage (all fluxes and ratios, then
/// all limits and updates; tested bitwise), while the rows passed between them are still
/// in the first-level cache.
///
/// The Courant numbers `c = lam b` and weights `|c| / 2` are formed from the face drifts
/// where they are used. `limited[f]` tells whether any ratio of row `f` is not 1; a face
/// between two rows where none is (in a smooth density most rows) is left as it is (a
/// product by 1). The ratios themselves are always divided out: skipping the division on
/// such rows took a second loop, which cost more than it saved where most rows are limited.
#[allow(clippy::too_many_arguments)]
fn euler_stage(
    p: &[f64],
    out: &mut [f64],
    mut average: Option<&mut [f64]>,
    n: usize,
    nb: usize,
    b: &[f64],
    lam: f64,
    gl: &mut Vec<f64>,
    ga: &mut Vec<f64>,
    ratio: &mut Vec<f64>,
    limited: &mut Vec<bool>,
) {
    // The wall faces carry no flux and the cells beyond them drain nothing (ratio 0).
    limited.clear();
    limited.resize(n + 2, true);
    gl.resize(3 * nb, 0.0);
    gl.fill(0.0);
    ga.resize((n + 1) * nb, 0.0);
    ga[..nb].fill(0.0);
    ga[n * nb..].fill(0.0);
    ratio.resize((n + 2) * nb, 0.0);
    ratio[..nb].fill(0.0);
    ratio[(n + 1) * nb..].fill(0.0);
    const A3: f64 = 2.0 / 3.0;
    const B3: f64 = 1.0 / 3.0;
    // gl rows: 0 and 1 alternate as the previous and current face; 2 stays zero (face n).
    for f in 1..=n {
        let (g01, gz) = gl.split_at_mut(2 * nb);
        let (g0, g1) = g01.split_at_mut(nb);
        let (g_prev, g_cur) = if f % 2 == 1 { (&*g0, g1) } else { (&*g1, g0) };
        let (a_lo, a_hi) = ga.split_at_mut(f * nb);
        let a_prev = &a_lo[(f - 1) * nb..];
        let a_cur = &mut a_hi[..nb];
        let g_cur: &[f64] = if f < n {
            let bf = &b[f * nb..(f + 1) * nb];
            let pm1 = &p[(f - 1) * nb..f * nb];
            let p0 = &p[f * nb..(f + 1) * nb];
            let pm2 = if f >= 2 {
                &p[(f - 2) * nb..(f - 1) * nb]
            } else {
                pm1
            };
            let pp1 = if f + 1 < n {
                &p[(f + 1) * nb..(f + 2) * nb]
            } else {
                p0
            };
            let (g, a) = (&mut g_cur[..nb], &mut *a_cur);
            let (pm2, pp1) = (&pm2[..nb], &pp1[..nb]);
            for l in 0..nb {
                let c = lam * bf[l];
                // All four cells are loaded and the upwind side is picked afterwards by a
                // bit mask (a blend): written as a choice, even of values, the loop
                // compiled to masked loads.
                let (xm2, xm1, x0, xp1) = (pm2[l], pm1[l], p0[l], pp1[l]);
                let pos = 0u64.wrapping_sub(u64::from(c > 0.0));
                let pick =
                    |a: f64, b: f64| f64::from_bits((a.to_bits() & pos) | (b.to_bits() & !pos));
                let donor = pick(xm1, x0);
                let up = pick(xm1 - xm2, xp1 - x0);
                g[l] = c * donor;
                a[l] = (0.5 * c.abs()) * (A3 * (x0 - xm1) + B3 * up);
            }
            g
        } else {
            &gz[..nb]
        };
        let x = &p[(f - 1) * nb..f * nb];
        let y = &mut out[(f - 1) * nb..f * nb];
        let r = &mut ratio[f * nb..(f + 1) * nb];
        let (g_prev, a_prev, a_cur) = (&g_prev[..nb], &a_prev[..nb], &a_cur[..nb]);
        // Whether any ratio of the row is not 1, alongside the ratios.
        let mut any = false;
        for l in 0..nb {
            let v = x[l] - (g_cur[l] - g_prev[l]);
            y[l] = v;
            r[l] = drain_ratio(v, a_prev[l], a_cur[l]);
            any |= r[l] != 1.0;
        }
        limited[f] = any;
        // Face f - 1 has both its cells' ratios now, and cell f - 2 both its faces.
        let limit = limited[f - 1] || limited[f];
        limit_face_then_cell(out, average.as_deref_mut(), ga, ratio, nb, f - 1, limit);
    }
    limit_face_then_cell(out, average, ga, ratio, nb, n, true);
}

#[cfg(test)]
mod tests {
    use super::{advect_drift, drift_substeps, DriftWork, DRIFT_CFL};
    use crate::operator::fct::drain_ratio;

    /// One limited Euler stage of one lane in the textbook order (all fluxes, all
    /// ratios, all limits, then the cells), `u` the lane's cells, `b` its face drifts.
    fn reference_stage(u: &[f64], b: &[f64], lam: f64) -> Vec<f64> {
        let n = u.len();
        let (mut g, mut a) = (vec![0.0; n + 1], vec![0.0; n + 1]);
        for f in 1..n {
            let c = lam * b[f];
            let (xm1, x0) = (u[f - 1], u[f]);
            let xm2 = if f >= 2 { u[f - 2] } else { xm1 };
            let xp1 = if f + 1 < n { u[f + 1] } else { x0 };
            let (donor, up) = if c > 0.0 {
                (xm1, xm1 - xm2)
            } else {
                (x0, xp1 - x0)
            };
            g[f] = c * donor;
            a[f] = (0.5 * c.abs()) * (2.0 / 3.0 * (x0 - xm1) + 1.0 / 3.0 * up);
        }
        let v: Vec<f64> = (0..n).map(|i| u[i] - (g[i + 1] - g[i])).collect();
        // Ratio of cell i at r[i + 1]; the cells beyond the walls drain nothing.
        let mut r = vec![0.0; n + 2];
        for i in 0..n {
            r[i + 1] = drain_ratio(v[i], a[i], a[i + 1]);
        }
        for f in 0..=n {
            a[f] *= if a[f] > 0.0 { r[f] } else { r[f + 1] };
        }
        (0..n)
            .map(|i| (v[i] - (a[i + 1] - a[i])).max(0.0))
            .collect()
    }

    /// The one-pass kernel (fluxes and Courant numbers formed where they are used, faces
    /// between two rows of ratio 1 left unscaled) is bitwise the textbook SSP-RK2 Zalesak
    /// stage, lane by lane: a density with a smooth bump and an empty region (rows the
    /// limiter works on and rows it leaves alone), drifts of both signs, one and several
    /// sub-steps.
    #[test]
    fn kernel_is_the_textbook_limited_scheme_bitwise() {
        let (n, nb, dw) = (24, 11, 0.25);
        let p0: Vec<f64> = (0..n * nb)
            .map(|c| {
                let (i, l) = ((c / nb) as f64, (c % nb) as f64);
                let r2 = ((i - 9.0) / 3.0).powi(2) + ((l - 5.0) / 2.5).powi(2);
                if i < 16.0 {
                    (-r2).exp()
                } else {
                    0.0
                }
            })
            .collect();
        let b: Vec<f64> = (0..(n + 1) * nb)
            .map(|f| 2.0 * ((f / nb) as f64 * 0.37 + (f % nb) as f64).sin())
            .collect();
        for dt in [0.02, 0.3] {
            let mut p = p0.clone();
            let mut w = DriftWork::default();
            let ns = advect_drift(&mut p, n, nb, &b, dw, dt, &mut w);
            assert_eq!(ns, drift_substeps(&b, n, nb, dw, dt));
            let lam = dt / ns as f64 / dw;
            for l in 0..nb {
                let bl: Vec<f64> = (0..=n).map(|f| b[f * nb + l]).collect();
                let mut u: Vec<f64> = (0..n).map(|i| p0[i * nb + l]).collect();
                for _ in 0..ns {
                    let q = reference_stage(&reference_stage(&u, &bl, lam), &bl, lam);
                    u = u.iter().zip(&q).map(|(&x, &y)| 0.5 * (x + y)).collect();
                }
                for i in 0..n {
                    let got = p[i * nb + l];
                    assert_eq!(got.to_bits(), u[i].to_bits(), "dt {dt} lane {l} cell {i}");
                }
            }
            // The last stage met both kinds of rows.
            let rows = &w.limited[1..=n];
            assert!(
                rows.iter().any(|&x| x) && rows.iter().any(|&x| !x),
                "dt {dt}"
            );
        }
        assert!(drift_substeps(&b, n, nb, dw, 0.3) > 1);
    }

    /// The sub-step count is that of the largest cell outflow, cell by cell, whatever
    /// the wall rows hold (NaN here) and for rows that are not a multiple of eight long.
    #[test]
    fn substeps_follow_the_largest_cell_outflow() {
        let (n, nb, dw) = (6, 13, 0.1);
        let mut b: Vec<f64> = (0..(n + 1) * nb)
            .map(|i| 3.0 * ((i as f64) * 0.61).sin())
            .collect();
        b[..nb].fill(f64::NAN);
        b[n * nb..].fill(f64::NAN);
        let mut cmax = 0.0f64;
        for i in 0..n {
            for l in 0..nb {
                let up = if i + 1 < n {
                    b[(i + 1) * nb + l].max(0.0)
                } else {
                    0.0
                };
                let down = if i > 0 {
                    (-b[i * nb + l]).max(0.0)
                } else {
                    0.0
                };
                cmax = cmax.max(up + down);
            }
        }
        assert!(cmax > 3.0, "{cmax}");
        for dt in [1e-4, 0.01, 0.05, 0.3] {
            let want = ((cmax * dt / dw / DRIFT_CFL).ceil() as usize).max(1);
            assert_eq!(drift_substeps(&b, n, nb, dw, dt), want, "dt = {dt}");
        }
        assert!(drift_substeps(&b, n, nb, dw, 0.3) > 10);
    }
}
