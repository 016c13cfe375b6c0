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

use super::fct::{blend, drain_ratio, limit, settle};
use crate::lanes::group;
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
    /// Each lane's outflow through the first and the last face.
    edges: Vec<f64>,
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
/// [`shift_lanes`]): the lanes in groups of [`GROUP`], each walking once down the faces
/// ([`fractional_walk`]); the fluxes through a window's edges are kept per lane and
/// summed in lane order.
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
        ext, edges, frac, ..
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
    edges.resize(2 * nb, 0.0);
    let (lo, hi) = edges.split_at_mut(nb);
    let mut l = 0;
    while l + GROUP <= nb {
        fractional_walk::<GROUP>(ext, p, n, nb, l, frac, periodic, lo, hi);
        l += GROUP;
    }
    while l < nb {
        fractional_walk::<1>(ext, p, n, nb, l, frac, periodic, lo, hi);
        l += 1;
    }
    if !periodic {
        for (&a, &b) in lo.iter().zip(hi.iter()) {
            exit[0] += a;
            exit[1] += b;
        }
    }
}

/// Lanes a [`fractional_walk`] holds in registers: one AVX2 vector.
const GROUP: usize = 4;

/// The fractional step of lanes `l..l + G` in one walk down the faces `0..=n`, with
/// everything passed between faces in registers. At face `f`: the donor-cell flux
/// `G_L = s p_m` and the anti-diffusive flux `A` of the parabola; then cell `f - 1`: its
/// donor value `p^L = p - (G_L(f) - G_L(f - 1))` and limiter ratio
/// ([`drain_ratio`]); then face `f - 1`: `A` scaled by the ratio
/// of the cell it drains; then cell `f - 2`: `max(p^L - (A_{f-1} - A_{f-2}), 0)`. Face 0
/// needs the ratio of the cell below it, on the circle cell `n - 1`'s, so it and cell 0
/// are finished after the walk (face `n` is face 0 there, computed from the same values).
/// `lo` and `hi` get each lane's outflow through face 0 and face `n`. Each value gets
/// the operations, in the order, of the textbook stage (all fluxes, the donor update,
/// all ratios, then all limits and updates; tested bitwise).
#[inline(always)]
#[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
fn fractional_walk<const G: usize>(
    ext: &[f64],
    p: &mut [f64],
    n: usize,
    nb: usize,
    l: usize,
    frac: &[f64],
    periodic: bool,
    lo: &mut [f64],
    hi: &mut [f64],
) {
    let load = |r: usize| -> [f64; G] { group(ext, r * nb + l) };
    let zero = [0.0f64; G];
    let s: [f64; G] = group(frac, l);
    // The parabola's weights per lane: 1/2 a (1 - a), (2 - a)/3, (1 + a)/3.
    let (mut k1, mut k2, mut k3) = (zero, zero, zero);
    for k in 0..G {
        let a = s[k].abs();
        k1[k] = 0.5 * a * (1.0 - a);
        k2[k] = (2.0 - a) * (1.0 / 3.0);
        k3[k] = (1.0 + a) * (1.0 / 3.0);
    }
    let mut finish = |cell: usize, v: [f64; G], lo: [f64; G], hi: [f64; G]| {
        p[cell * nb + l..cell * nb + l + G].copy_from_slice(&settle(v, lo, hi));
    };
    // Face f's cells f - 2 .. f + 1 are ext rows f .. f + 3.
    let (mut pm2, mut pm1, mut p0) = (load(0), load(1), load(2));
    // Face f - 1's fluxes, cell f - 2's ratio, donor value and the limited flux below it.
    let (mut g_prev, mut a_prev, mut r_prev, mut v_prev, mut lim_prev) =
        (zero, zero, zero, zero, zero);
    // Face 0's fluxes, cell 0's donor value and ratio, face 1's limited flux.
    let (mut g0, mut a0, mut v0, mut r0, mut lim1) = (zero, zero, zero, zero, zero);
    for f in 0..=n {
        let pp1 = load(f + 3);
        let (mut g, mut a) = (zero, zero);
        for k in 0..G {
            // Both sides are at hand and the upwind one is picked by a blend.
            let pick = |a: f64, b: f64| blend(s[k] > 0.0, a, b);
            let (donor, up) = (pick(pm1[k], p0[k]), pick(pm1[k] - pm2[k], pp1[k] - p0[k]));
            g[k] = s[k] * donor;
            a[k] = k1[k] * (k2[k] * (p0[k] - pm1[k]) + k3[k] * up);
        }
        if f == 0 {
            (g0, a0) = (g, a);
        } else {
            let (mut v, mut r) = (zero, zero);
            for k in 0..G {
                v[k] = pm1[k] - (g[k] - g_prev[k]);
                r[k] = drain_ratio(v[k], a_prev[k], a[k]);
            }
            if f == 1 {
                (v0, r0) = (v, r);
            } else {
                let lim = limit(a_prev, r_prev, r);
                if f == 2 {
                    lim1 = lim;
                } else {
                    finish(f - 2, v_prev, lim_prev, lim);
                }
                lim_prev = lim;
            }
            (r_prev, v_prev) = (r, v);
        }
        (g_prev, a_prev) = (g, a);
        (pm2, pm1, p0) = (pm1, p0, pp1);
    }
    // The cells beyond the ends: wrapped on the circle, draining nothing on a window.
    let (below, above) = if periodic { (r_prev, r0) } else { (zero, zero) };
    let lim_n = limit(a_prev, r_prev, above);
    let lim_0 = limit(a0, below, r0);
    finish(n - 1, v_prev, lim_prev, lim_n);
    finish(0, v0, lim_0, lim1);
    for k in 0..G {
        lo[l + k] = -(g0[k] + lim_0[k]).min(0.0);
        hi[l + k] = (g_prev[k] + lim_n[k]).max(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::{remap_lanes, RemapWork};
    use crate::operator::fct::drain_ratio;

    /// The fractional step of one lane in the textbook order (all fluxes, the donor
    /// update, all ratios, all limits, then the cells), with its exits and whether any
    /// cell was limited.
    fn reference(u: &[f64], s: f64, periodic: bool) -> (Vec<f64>, [f64; 2], bool) {
        let n = u.len() as i64;
        let cell = |i: i64| -> f64 {
            if periodic {
                u[i.rem_euclid(n) as usize]
            } else if (0..n).contains(&i) {
                u[i as usize]
            } else {
                0.0
            }
        };
        let a = s.abs();
        let (mut g, mut q) = (vec![0.0; u.len() + 1], vec![0.0; u.len() + 1]);
        for f in 0..=n {
            let (pm2, pm1, p0, pp1) = (cell(f - 2), cell(f - 1), cell(f), cell(f + 1));
            let (donor, up) = if s > 0.0 {
                (pm1, pm1 - pm2)
            } else {
                (p0, pp1 - p0)
            };
            g[f as usize] = s * donor;
            q[f as usize] = 0.5
                * a
                * (1.0 - a)
                * ((2.0 - a) * (1.0 / 3.0) * (p0 - pm1) + (1.0 + a) * (1.0 / 3.0) * up);
        }
        let n = u.len();
        let v: Vec<f64> = (0..n).map(|i| u[i] - (g[i + 1] - g[i])).collect();
        // r[i + 1] is cell i's ratio; the ends wrap or drain nothing.
        let mut r = vec![0.0; n + 2];
        for i in 0..n {
            r[i + 1] = drain_ratio(v[i], q[i], q[i + 1]);
        }
        if periodic {
            (r[0], r[n + 1]) = (r[n], r[1]);
        }
        let limited = r[1..=n].iter().any(|&x| x < 1.0);
        for f in 0..=n {
            q[f] *= if q[f] > 0.0 { r[f] } else { r[f + 1] };
        }
        let out = (0..n)
            .map(|i| (v[i] - (q[i + 1] - q[i])).max(0.0))
            .collect();
        let exit = if periodic {
            [0.0, 0.0]
        } else {
            [-(g[0] + q[0]).min(0.0), (g[n] + q[n]).max(0.0)]
        };
        (out, exit, limited)
    }

    /// The remap's fractional step (each group of lanes walking once down the faces,
    /// face 0 and cell 0 finished last) is bitwise the textbook FCT stage, lane by lane,
    /// with the same exits: 11 lanes (two groups of four and a tail), fractions of both
    /// signs and zero, on the circle and on a window, lines of 2, 3 and 17 cells, a
    /// density with a sharp edge and empty cells (on the longest line limited cells,
    /// asserted) that reaches both ends.
    #[test]
    fn fractional_step_is_the_textbook_limited_stage_bitwise() {
        let nb = 11;
        let c: Vec<f64> = (0..nb)
            .map(|l| [0.37, -0.81, 0.0, 0.93, -0.12, 0.55][l % 6] * if l > 6 { -1.0 } else { 1.0 })
            .collect();
        for n in [2usize, 3, 17] {
            let u0 = |i: usize, l: usize| -> f64 {
                match (i + 2 * l) % 7 {
                    0 | 1 => 0.0,
                    2 => 2.5,
                    j => 0.2 + 0.1 * j as f64 + 0.01 * l as f64,
                }
            };
            for periodic in [true, false] {
                let mut p: Vec<f64> = (0..n * nb).map(|x| u0(x / nb, x % nb)).collect();
                let exit = remap_lanes(&mut p, n, nb, &c, periodic, &mut RemapWork::default());
                let (mut want_exit, mut limited) = ([0.0; 2], false);
                for (l, &cl) in c.iter().enumerate() {
                    let u: Vec<f64> = (0..n).map(|i| u0(i, l)).collect();
                    let (want, e, lim) = reference(&u, cl, periodic);
                    limited |= lim;
                    want_exit[0] += e[0];
                    want_exit[1] += e[1];
                    for i in 0..n {
                        let got = p[i * nb + l];
                        assert_eq!(
                            got.to_bits(),
                            want[i].to_bits(),
                            "n {n} periodic {periodic} lane {l} cell {i}: {got} vs {}",
                            want[i]
                        );
                    }
                }
                assert_eq!(exit.map(f64::to_bits), want_exit.map(f64::to_bits), "n {n}");
                if n > 3 {
                    assert!(limited, "n {n} periodic {periodic}: the limiter acts");
                }
                if !periodic {
                    assert!(
                        exit[0] > 0.0 && exit[1] > 0.0,
                        "n {n}: mass leaves both ends"
                    );
                }
            }
        }
    }
}
