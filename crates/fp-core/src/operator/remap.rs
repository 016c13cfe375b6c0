//! Flux-form semi-Lagrangian (remap) advection along an angle, third order, positive
//! (stages 1 and 2 of the `high_order` scheme).
//!
//! **Equation.** `p_t + u p_theta = 0` with `u` constant along the line (`u = omega_h` or
//! `omega_k` at the velocity cell centre), on the periodic circle or on a window with
//! outflow edges (zero inflow).
//!
//! **Discretization.** With `p` the cell averages and the Courant number
//! `c = u dt / dtheta = k + s` (`k` an integer toward zero, `|s| < 1`), the exact
//! solution of the cell-average problem is a shift by `c` cells. The remap does it in two
//! exact-in-time parts:
//!
//! 1. shift every line by its `k` whole cells (a copy; on a window the cells shifted
//!    across an edge are added to that edge's exit mass);
//! 2. move the fraction `s` through every face with the flux of the parabola through the
//!    three cell averages around the donor cell `m` (upwind of the face), integrated over
//!    the swept part of that cell (`a = |s|`):
//!
//! ```text
//! G = s p_m + 1/2 a (1 - a) [ (2 - a)/3 (p_f - p_{f-1}) + (1 + a)/3 (upwind difference) ]
//! ```
//!
//! (`p_{f-1}`, `p_f` the cells beside face `f`; the upwind difference is
//! `p_{f-1} - p_{f-2}` for `u > 0` and `p_{f+1} - p_f` for `u < 0`). This is Leonard's
//! QUICKEST/third-order upwind flux; for `u` constant along the line it is third order in
//! space and, being a remap, has no time-discretization error of its own and no Courant
//! restriction (no sub-cycling).
//!
//! **Positivity (flux-corrected transport).** Write `G = G_L + A` with the donor-cell flux
//! `G_L = s p_m`; the donor update is a convex combination of two cells, hence
//! non-negative. The anti-diffusive part `A` of every face is scaled by the factor
//! `R = min(1, p^L_i / P_i)` of the cell `i` it drains (`P_i` the sum of what the
//! anti-diffusive fluxes would take out of cell `i`, `p^L_i` the donor-cell value) — a
//! Zalesak limiter with the lower bound 0 only. Then every cell ends `>= 0` exactly, mass
//! is conserved to round-off (the fluxes telescope), and smooth extrema are not clipped
//! (the limiter acts only where a cell would go negative). Positivity holds for every
//! Courant number and every non-negative input.
//!
//! **Window edges.** Ghost cells beyond a window edge hold zero and drain nothing, so no
//! mass enters; the flux through an outflow edge is returned as exit mass.
//!
//! References: B. P. Leonard, Comput. Methods Appl. Mech. Eng. 19 (1979) 59–98
//! (QUICKEST); S.-J. Lin, R. B. Rood, Mon. Weather Rev. 124 (1996) 2046–2070 (flux-form
//! semi-Lagrangian transport); S. T. Zalesak, J. Comput. Phys. 31 (1979) 335–362 (FCT).

use crate::layout::copy_short;

/// Order in the cell size this operator is built for: the parabolic (QUICKEST) fractional
/// flux: third order in space and time for a constant speed along the line, where the FCT
/// limiter is inactive.
pub const SPACE_ORDER: f64 = 3.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 3.0;

/// Scratch buffers of the remap kernel.
#[derive(Debug, Default, Clone)]
pub struct RemapWork {
    ext: Vec<f64>,
    flux: Vec<f64>,
    ratio: Vec<f64>,
    shift: Vec<i64>,
    frac: Vec<f64>,
    strip: Vec<f64>,
}

/// Remap an `(n x nb)` block along its outer axis (lanes contiguous) by Courant number
/// `c[l]` per lane. `periodic` selects the circle; otherwise the line is a window with
/// outflow edges. Returns the mass (in units of `sum p`, multiply by the cell volume)
/// that left through the lower and upper edge (always zero when periodic).
///
/// # Panics
/// If `p.len() != n * nb`, `c.len() != nb` or `n < 2`.
#[track_caller]
pub fn remap_lanes(
    p: &mut [f64],
    n: usize,
    nb: usize,
    c: &[f64],
    periodic: bool,
    work: &mut RemapWork,
) -> [f64; 2] {
    assert_eq!(p.len(), n * nb, "remap: block length");
    assert_eq!(c.len(), nb, "remap: one Courant number per lane");
    assert!(n >= 2, "remap: need at least 2 cells");
    let mut exit = [0.0f64; 2];
    work.shift.clear();
    work.frac.clear();
    for &ci in c {
        let k = ci.trunc();
        work.shift.push(k as i64);
        work.frac.push(ci - k);
    }
    let do_shift = work.shift.iter().any(|&k| k != 0);
    let do_frac = work.frac.iter().any(|&s| s != 0.0);
    if !(do_shift || do_frac) {
        return exit;
    }
    // Both parts on lanes `l0..l0 + w` of the block, held in `q` (`n x w`).
    let parts = |q: &mut [f64], w: usize, l0: usize, work: &mut RemapWork, exit: &mut [f64; 2]| {
        if do_shift {
            shift_lanes(q, n, w, periodic, work, l0, exit);
        }
        if do_frac {
            fractional_step(q, n, w, periodic, work, l0, exit);
        }
    };
    if nb <= STRIP {
        parts(p, nb, 0, work, &mut exit);
        return exit;
    }
    // Wide blocks in strips of lanes, each copied into a contiguous buffer, so that the
    // kernels' ghost, flux and ratio rows stay in cache. Lanes are independent and the
    // exits are summed in lane order, so the result is that of one pass over all lanes.
    let mut strip = std::mem::take(&mut work.strip);
    let mut l0 = 0;
    while l0 < nb {
        let w = STRIP.min(nb - l0);
        // Rows of a full strip are copied as fixed-size arrays, which stay inline
        // (a slice copy this short became a call to `memcpy`).
        strip.resize(n * w, 0.0);
        for r in 0..n {
            copy_short::<STRIP>(&mut strip[r * w..(r + 1) * w], &p[r * nb + l0..][..w]);
        }
        parts(&mut strip, w, l0, work, &mut exit);
        for r in 0..n {
            copy_short::<STRIP>(&mut p[r * nb + l0..][..w], &strip[r * w..(r + 1) * w]);
        }
        l0 += w;
    }
    work.strip = strip;
    exit
}

/// Lanes per strip of [`remap_lanes`] on wide blocks.
const STRIP: usize = 32;

/// Part 1: `p[i] <- p[i - k]` per lane.
/// Lanes `0..nb` of `p` are lanes `l0..l0 + nb` of the caller's block (for `work.shift`).
fn shift_lanes(
    p: &mut [f64],
    n: usize,
    nb: usize,
    periodic: bool,
    work: &mut RemapWork,
    l0: usize,
    exit: &mut [f64; 2],
) {
    let RemapWork { ext, shift, .. } = work;
    let shift = &shift[l0..l0 + nb];
    ext.clear();
    ext.extend_from_slice(p);
    let ni = n as i64;
    for l in 0..nb {
        let k = shift[l];
        if k == 0 {
            continue;
        }
        if periodic {
            let k = k.rem_euclid(ni);
            for i in 0..ni {
                let src = (i - k).rem_euclid(ni) as usize;
                p[i as usize * nb + l] = ext[src * nb + l];
            }
        } else {
            // Cells leaving: the last k (k > 0, upper edge) or first |k| (lower edge).
            let kk = k.unsigned_abs().min(n as u64) as usize;
            let mut out = 0.0;
            if k > 0 {
                for i in n - kk..n {
                    out += ext[i * nb + l];
                }
                exit[1] += out;
            } else {
                for i in 0..kk {
                    out += ext[i * nb + l];
                }
                exit[0] += out;
            }
            for i in 0..ni {
                let src = i - k;
                p[i as usize * nb + l] = if (0..ni).contains(&src) {
                    ext[src as usize * nb + l]
                } else {
                    0.0
                };
            }
        }
    }
}

/// Part 2: the fractional flux step with the positivity limiter (lanes as in
/// [`shift_lanes`]).
fn fractional_step(
    p: &mut [f64],
    n: usize,
    nb: usize,
    periodic: bool,
    work: &mut RemapWork,
    l0: usize,
    exit: &mut [f64; 2],
) {
    let RemapWork {
        ext,
        flux,
        ratio,
        frac,
        ..
    } = work;
    let frac = &frac[l0..l0 + nb];
    // ext row r holds cell r - 2; ghosts wrap (periodic) or are zero (window).
    ext.resize((n + 4) * nb, 0.0);
    ext[2 * nb..(n + 2) * nb].copy_from_slice(p);
    if periodic {
        ext.copy_within(n * nb..(n + 2) * nb, 0);
        ext.copy_within(2 * nb..4 * nb, (n + 2) * nb);
    } else {
        ext[..2 * nb].fill(0.0);
        ext[(n + 2) * nb..(n + 4) * nb].fill(0.0);
    }
    // Donor fluxes G_L (stored in flux) and anti-diffusive fluxes A (stored after them),
    // faces f = 0..=n (face f between cells f-1 and f).
    let nf = n + 1;
    // Every face of both halves is written below.
    flux.resize(2 * nf * nb, 0.0);
    let (gl, ga) = flux.split_at_mut(nf * nb);
    for f in 0..nf {
        let e = &ext[f * nb..(f + 4) * nb];
        let (pm2, rest) = e.split_at(nb);
        let (pm1, rest) = rest.split_at(nb);
        let (p0, pp1) = rest.split_at(nb);
        let (gl, ga) = (&mut gl[f * nb..(f + 1) * nb], &mut ga[f * nb..(f + 1) * nb]);
        for l in 0..nb {
            let s = frac[l];
            let a = s.abs();
            let (donor, up) = if s > 0.0 {
                (pm1[l], pm1[l] - pm2[l])
            } else {
                (p0[l], pp1[l] - p0[l])
            };
            gl[l] = s * donor;
            ga[l] = 0.5
                * a
                * (1.0 - a)
                * ((2.0 - a) * (1.0 / 3.0) * (p0[l] - pm1[l]) + (1.0 + a) * (1.0 / 3.0) * up);
        }
    }
    // Donor-cell update, then the positivity-limited anti-diffusive fluxes.
    for i in 0..n {
        let (gl0, gl1) = (&gl[i * nb..(i + 1) * nb], &gl[(i + 1) * nb..(i + 2) * nb]);
        let pi = &mut p[i * nb..(i + 1) * nb];
        for l in 0..nb {
            pi[l] -= gl1[l] - gl0[l];
        }
    }
    super::fct::limit_and_apply(p, ga, n, nb, periodic, ratio);
    if !periodic {
        for l in 0..nb {
            exit[0] += -(gl[l] + ga[l]).min(0.0);
            exit[1] += (gl[n * nb + l] + ga[n * nb + l]).max(0.0);
        }
    }
}
