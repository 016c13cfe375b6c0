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
    /// Anti-diffusive face fluxes, all faces (limited in place).
    ga: Vec<f64>,
    /// The limiter's ratio per cell, with a zero ghost row at each wall.
    ratio: Vec<f64>,
    /// Per face, the Courant number `c = dt_sub b / dw` and the weight `|c| / 2` (two
    /// rows per face; the same for every stage of the call).
    courant: Vec<f64>,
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
    let mut courant = std::mem::take(&mut work.courant);
    let ns = advect_drift_kept(p, n, nb, b, dw, dt, &mut courant, &mut None, work);
    work.courant = courant;
    ns
}

/// [`advect_drift`] with the Courant rows and sub-step count kept by the caller: formed
/// into `courant` when `substeps` is `None`, reused as they are otherwise. A caller that
/// advects twice with the same drifts and step (the two halves of a Strang step) forms
/// them once; bitwise the same as two calls of `advect_drift`.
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
    courant: &mut Vec<f64>,
    substeps: &mut Option<usize>,
    work: &mut DriftWork,
) -> usize {
    assert_eq!(p.len(), n * nb, "drift advection: block length");
    assert!(b.len() >= (n + 1) * nb, "drift advection: face drifts");
    if n < 2 || dt == 0.0 {
        return 0;
    }
    let ns = *substeps.get_or_insert_with(|| drift_courant(b, n, nb, dw, dt, courant));
    advect_drift_with(p, n, nb, ns, courant, work);
    ns
}

/// What [`advect_drift`] forms from the face drifts before it steps: the sub-step count
/// (returned) and, per interior face, the sub-step's Courant number `c = dt_sub b / dw`
/// and the weight `|c| / 2` (two rows per face, in `courant`). The same for every call
/// with the same drifts and step ([`advect_drift_kept`]).
fn drift_courant(
    b: &[f64],
    n: usize,
    nb: usize,
    dw: f64,
    dt: f64,
    courant: &mut Vec<f64>,
) -> usize {
    let ns = drift_substeps(b, n, nb, dw, dt);
    let lam = dt / ns as f64 / dw;
    courant.resize(2 * (n + 1) * nb, 0.0);
    for f in 1..n {
        let (c, h) = courant[2 * f * nb..2 * (f + 1) * nb].split_at_mut(nb);
        for ((c, h), &b) in c.iter_mut().zip(h).zip(&b[f * nb..(f + 1) * nb]) {
            *c = lam * b;
            *h = 0.5 * c.abs();
        }
    }
    ns
}

/// [`advect_drift`]'s `ns` sub-steps with the Courant rows of [`drift_courant`]
/// (`n >= 2`).
fn advect_drift_with(
    p: &mut [f64],
    n: usize,
    nb: usize,
    ns: usize,
    courant: &[f64],
    work: &mut DriftWork,
) {
    debug_assert!(n >= 2 && courant.len() >= 2 * (n + 1) * nb);
    let DriftWork {
        p1,
        q,
        gl,
        ga,
        ratio,
        courant: _,
    } = work;
    p1.resize(n * nb, 0.0);
    q.resize(n * nb, 0.0);
    for _ in 0..ns {
        // p1 = E(p); p = (p + E(p1)) / 2.
        euler_stage(p, p1, n, nb, courant, gl, ga, ratio);
        super::fct::limit_then_apply(p1, ga, ratio, n, nb, None);
        euler_stage(p1, q, n, nb, courant, gl, ga, ratio);
        super::fct::limit_then_apply(q, ga, ratio, n, nb, Some(p));
    }
}

/// The first pass of one limited forward-Euler stage `E(p)`, face by face: the donor-cell
/// and anti-diffusive fluxes of face `f`, then cell `f - 1` (both its faces known): its
/// donor-cell value into `out` and its limiter ratio into `ratio` row `f`. The second
/// pass, [`super::fct::limit_then_apply`], limits the fluxes `ga` and applies them.
#[allow(clippy::too_many_arguments)]
fn euler_stage(
    p: &[f64],
    out: &mut [f64],
    n: usize,
    nb: usize,
    courant: &[f64],
    gl: &mut Vec<f64>,
    ga: &mut Vec<f64>,
    ratio: &mut Vec<f64>,
) {
    // The wall faces carry no flux and the cells beyond them drain nothing (ratio 0).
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
            let (cf, hf) = courant[2 * f * nb..2 * (f + 1) * nb].split_at(nb);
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
                let c = cf[l];
                // All four cells are loaded and the upwind side is picked afterwards (a
                // blend): written as a choice of which cells to load, the loop compiled to
                // masked loads.
                let (xm2, xm1, x0, xp1) = (pm2[l], pm1[l], p0[l], pp1[l]);
                let pos = c > 0.0;
                let donor = if pos { xm1 } else { x0 };
                let up = if pos { xm1 - xm2 } else { xp1 - x0 };
                g[l] = c * donor;
                a[l] = hf[l] * (A3 * (x0 - xm1) + B3 * up);
            }
            g
        } else {
            &gz[..nb]
        };
        let x = &p[(f - 1) * nb..f * nb];
        let y = &mut out[(f - 1) * nb..f * nb];
        let r = &mut ratio[f * nb..(f + 1) * nb];
        let (g_prev, a_prev, a_cur) = (&g_prev[..nb], &a_prev[..nb], &a_cur[..nb]);
        for l in 0..nb {
            let v = x[l] - (g_cur[l] - g_prev[l]);
            y[l] = v;
            r[l] = super::fct::drain_ratio(v, a_prev[l], a_cur[l]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{drift_substeps, DRIFT_CFL};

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
