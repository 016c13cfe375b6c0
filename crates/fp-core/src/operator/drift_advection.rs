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

use super::fct::{blend, drain_ratio, limit, settle};
use crate::lanes::group;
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
    let p1 = &mut work.p1;
    p1.resize(n * nb, 0.0);
    for _ in 0..ns {
        // p1 = E(p); p = (p + E(p1)) / 2.
        euler_stage::<false>(p, p1, n, nb, b, lam);
        euler_stage::<true>(p1, p, n, nb, b, lam);
    }
    ns
}

/// One limited forward-Euler stage `E(p)` (Zalesak, lower bound 0) into `dst`, or with
/// `AVERAGE` into Heun's average `dst = (dst + E(p)) / 2`: the lanes in groups of
/// [`GROUP`], each walking once down the faces ([`walk`]).
fn euler_stage<const AVERAGE: bool>(
    p: &[f64],
    dst: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    lam: f64,
) {
    let mut l = 0;
    while l + GROUP <= nb {
        walk::<GROUP, AVERAGE>(p, dst, n, nb, l, b, lam);
        l += GROUP;
    }
    while l < nb {
        walk::<1, AVERAGE>(p, dst, n, nb, l, b, lam);
        l += 1;
    }
}

/// Lanes a [`walk`] holds in registers: one AVX2 vector. Groups of two vectors spilled
/// registers and were slower in a whole step; narrower groups wait on the division.
const GROUP: usize = 4;

/// The stage of [`euler_stage`] on lanes `l..l + G`, in one walk down the faces with
/// everything passed between faces in registers. At face `f`: its donor-cell flux
/// `g_f = c p_donor` and anti-diffusive flux `a_f` (`c = lam b_f`, formed here); then
/// cell `f - 1`, both of whose faces are known: its donor value
/// `v = p - (g_f - g_{f-1})` and limiter ratio `R` ([`drain_ratio`]); then, one face
/// behind (so that the division just issued is not waited on), face `f - 2`, whose cells'
/// ratios are known: `A = a R` with the ratio of the cell it drains; then cell `f - 3`,
/// both of whose faces are final: `max(v - (A_{f-2} - A_{f-3}), 0)`. The
/// walls carry no flux and the cells beyond them drain nothing (ratio 0). Each value gets
/// the operations, in the order, of the textbook two-pass stage (all fluxes and ratios,
/// then all limits and updates; tested bitwise), and each lane those of every other group
/// width.
#[inline(always)]
#[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
fn walk<const G: usize, const AVERAGE: bool>(
    p: &[f64],
    dst: &mut [f64],
    n: usize,
    nb: usize,
    l: usize,
    b: &[f64],
    lam: f64,
) {
    const A3: f64 = 2.0 / 3.0;
    const B3: f64 = 1.0 / 3.0;
    let load = |v: &[f64], r: usize| -> [f64; G] { group(v, r * nb + l) };
    // Face f's cells f - 2 .. f + 1 (beside a wall the missing upwind neighbour is the
    // wall cell): at face 1, cell 0 twice.
    let (mut xm2, mut xm1, mut x0) = (load(p, 0), load(p, 0), load(p, 1));
    let zero = [0.0f64; G];
    // Face f - 1's fluxes, the ratios of cells f - 2 (a ghost at f = 1) and the donor
    // value and limited flux of the cell and face before.
    let (mut g_prev, mut a_prev, mut r_prev) = (zero, zero, zero);
    let (mut v_prev, mut lim_prev) = (zero, zero);
    // The same one face further back.
    let (mut a_pp, mut r_pp, mut v_pp) = (zero, zero, zero);
    let mut finish = |r: usize, v: [f64; G], lo: [f64; G], hi: [f64; G]| {
        let x = settle(v, lo, hi);
        let d = &mut dst[r * nb + l..r * nb + l + G];
        for k in 0..G {
            d[k] = if AVERAGE { 0.5 * (d[k] + x[k]) } else { x[k] };
        }
    };
    for f in 1..=n {
        let (mut g, mut a) = (zero, zero);
        let xp1 = if f + 1 < n { load(p, f + 1) } else { x0 };
        if f < n {
            let bf = load(b, f);
            for k in 0..G {
                let c = lam * bf[k];
                // All four cells are at hand and the upwind side is picked by a blend.
                let pick = |a: f64, b: f64| blend(c > 0.0, a, b);
                let donor = pick(xm1[k], x0[k]);
                let up = pick(xm1[k] - xm2[k], xp1[k] - x0[k]);
                g[k] = c * donor;
                a[k] = (0.5 * c.abs()) * (A3 * (x0[k] - xm1[k]) + B3 * up);
            }
        }
        let (mut v, mut r) = (zero, zero);
        for k in 0..G {
            v[k] = xm1[k] - (g[k] - g_prev[k]);
            r[k] = drain_ratio(v[k], a_prev[k], a[k]);
        }
        // One face behind: face f - 2, whose cells' ratios were formed at the faces
        // before (so the division just issued is not waited on), and cell f - 3.
        if f >= 2 {
            let lim = limit(a_pp, r_pp, r_prev);
            if f >= 3 {
                finish(f - 3, v_pp, lim_prev, lim);
            }
            lim_prev = lim;
        }
        (a_pp, r_pp, v_pp) = (a_prev, r_prev, v_prev);
        (g_prev, a_prev, r_prev, v_prev) = (g, a, r, v);
        (xm2, xm1, x0) = (xm1, x0, xp1);
    }
    // Face n - 1 and cell n - 2; face n (a wall, its flux zero) against the ghost beyond
    // it, and cell n - 1.
    let lim = limit(a_pp, r_pp, r_prev);
    finish(n - 2, v_pp, lim_prev, lim);
    let last = limit(a_prev, r_prev, zero);
    finish(n - 1, v_prev, lim, last);
}

#[cfg(test)]
mod tests {
    use super::{advect_drift, drift_substeps, DriftWork, DRIFT_CFL};
    use crate::operator::fct::drain_ratio;

    /// One limited Euler stage of one lane in the textbook order (all fluxes, all
    /// ratios, all limits, then the cells), `u` the lane's cells, `b` its face drifts;
    /// with the cells' limiter ratios.
    fn reference_stage(u: &[f64], b: &[f64], lam: f64) -> (Vec<f64>, Vec<f64>) {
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
        let out = (0..n)
            .map(|i| (v[i] - (a[i + 1] - a[i])).max(0.0))
            .collect();
        (out, r[1..=n].to_vec())
    }

    /// The kernel (each group of lanes walking once down the faces, the Courant numbers
    /// formed where they are used) is bitwise the textbook SSP-RK2 Zalesak stage, lane by
    /// lane: 11 lanes (a group of four, another, and a tail of three), a density with a
    /// smooth bump, an empty region (cells the limiter works on and cells it leaves
    /// alone, asserted) and an uneven one against the upper wall (as the bump reaches the
    /// lower one), drifts of both signs, one and several sub-steps.
    #[test]
    fn kernel_is_the_textbook_limited_scheme_bitwise() {
        let (n, nb, dw) = (24, 11, 0.25);
        let p0: Vec<f64> = (0..n * nb)
            .map(|c| {
                let (i, l) = ((c / nb) as f64, (c % nb) as f64);
                let r2 = ((i - 9.0) / 3.0).powi(2) + ((l - 5.0) / 2.5).powi(2);
                if i < 16.0 {
                    (-r2).exp()
                } else if i < 20.0 {
                    0.0
                } else {
                    0.3 + 0.2 * (l + i).sin()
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
            // Whether any cell was limited, and any not.
            let mut kinds = [false; 2];
            for l in 0..nb {
                let bl: Vec<f64> = (0..=n).map(|f| b[f * nb + l]).collect();
                let mut u: Vec<f64> = (0..n).map(|i| p0[i * nb + l]).collect();
                for _ in 0..ns {
                    let (u1, r) = reference_stage(&u, &bl, lam);
                    kinds[0] |= r.iter().any(|&x| x < 1.0);
                    kinds[1] |= r.contains(&1.0);
                    let q = reference_stage(&u1, &bl, lam).0;
                    u = u.iter().zip(&q).map(|(&x, &y)| 0.5 * (x + y)).collect();
                }
                for i in 0..n {
                    let got = p[i * nb + l];
                    assert_eq!(got.to_bits(), u[i].to_bits(), "dt {dt} lane {l} cell {i}");
                }
            }
            assert_eq!(kinds, [true, true], "dt {dt}: limited and unlimited cells");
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
