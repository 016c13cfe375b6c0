//! Periodic TVD advection along an angle (stages 1 and 2 of docs/method.md, "The schemes").
//!
//! **Equation.** `p_t + u p_theta = 0` on `[-pi, pi)` with `u` constant along the line
//! (`u = omega_h` for `theta_h`, `omega_k` for `theta_k`, sampled at the cell centre of the
//! velocity grid).
//!
//! **Discretization.** Finite volume, `p_j <- p_j - (G_{j+1/2} - G_{j-1/2})` with
//! `G = F dt / dtheta` and Courant number `c = u dt / dtheta`:
//!
//! ```text
//! F = F_low + phi(r) F_corr
//! F_low  = max(u, 0) p_j + min(u, 0) p_{j+1}                 (first-order upwind)
//! F_corr = 1/2 |u| (1 - |c|) (p_{j+1} - p_j)                  (Lax–Wendroff minus upwind)
//! r      = (p_j - p_{j-1}) / (p_{j+1} - p_j)   for u > 0,
//!          (p_{j+2} - p_{j+1}) / (p_{j+1} - p_j) for u < 0
//! ```
//!
//! The correction carries the same sign for both directions of `u` (the paper's extra
//! factor `sign(u)` would make it anti-limited diffusion for `u < 0`; docs/method.md, "The
//! schemes"). Indices wrap modulo `N`, so the support stays on the circle.
//!
//! **Stability.** TVD, hence free of new extrema and positive, for `|c| <= 1` with any
//! limiter in Sweby's region. The stage sub-cycles each line into
//! `n = ceil(|c| / cfl_max)` equal steps (`cfl_max = 0.8` as in the paper), so slow lines
//! take one step and fast lines a few. At `|c| = 1` the scheme is the exact shift.
//!
//! **Conservation.** Fluxes telescope on the periodic ring: mass is conserved to
//! round-off.
//!
//! **Order.** Second order where smooth and away from extrema; first order at extrema,
//! where every TVD limiter clips.
//!
//! References: A. Harten, J. Comput. Phys. 49 (1983) 357–393; P. K. Sweby, SIAM J.
//! Numer. Anal. 21 (1984) 995–1011; R. J. LeVeque, *Finite Volume Methods for Hyperbolic
//! Problems*, CUP 2002, §6.

use super::limiter::Limiter;
use crate::lanes::group;
use crate::layout::copy_short;

/// Order in the cell size this operator is built for: TVD flux-limited Lax–Wendroff: second
/// order in space and time where the limiter is inactive (first order at extrema).
pub const SPACE_ORDER: f64 = 2.0;
/// Order in the time step (see [`SPACE_ORDER`]).
pub const TIME_ORDER: f64 = 2.0;

/// Scratch buffers of the advection kernel (grown on demand, reused across calls).
#[derive(Debug, Default, Clone)]
pub struct AdvectionWork {
    /// A strip's rows with two ghost rows at each end.
    ext: Vec<f64>,
    /// Per strip: each lane's Lax–Wendroff weight, then its fluxes through the first and
    /// the last face.
    flux: Vec<f64>,
    /// Each lane's Courant number for the current sub-step.
    courant: Vec<f64>,
    /// The lanes still moving in a later sub-step, and their rows gathered side by side
    /// ([`advect_lanes`]).
    moving: Vec<usize>,
    rows: Vec<f64>,
    /// Each lane's sub-step count.
    steps: Vec<u32>,
}

/// A later sub-step steps its moving lanes alone where at most `1 / GATHER` of a block's
/// lanes move ([`advect_lanes`]).
const GATHER: usize = 2;

/// Number of equal sub-steps that keep `|c| <= cfl_max` on a line of total Courant
/// number `c`.
#[inline]
pub fn n_substeps(c: f64, cfl_max: f64) -> usize {
    ((c.abs() / cfl_max).ceil() as usize).max(1)
}

/// Advect an `(n x nb)` block along its outer, periodic axis by total Courant number `c`
/// (sub-cycled to `|c_sub| <= cfl_max`). Lanes (`nb`, contiguous) are independent lines
/// with the same speed. Returns the number of sub-steps.
///
/// # Panics
/// If `p.len() != n * nb` or `n < 2`.
#[track_caller]
pub fn advect_periodic(
    p: &mut [f64],
    n: usize,
    nb: usize,
    c: f64,
    cfl_max: f64,
    limiter: Limiter,
    work: &mut AdvectionWork,
) -> usize {
    if c == 0.0 {
        return 0;
    }
    let ns = n_substeps(c, cfl_max);
    let cs = c / ns as f64;
    work.courant.clear();
    work.courant.resize(nb, cs);
    for _ in 0..ns {
        step_dispatch(p, n, nb, limiter, true, work);
    }
    ns
}

/// As [`advect_periodic`], but lane `l` has its own total Courant number `c[l]` and its
/// own sub-step count `n_l = ceil(|c_l| / cfl_max)`: sub-step `s` advances lane `l` by
/// `c_l / n_l` while `s < n_l` and leaves it untouched afterwards (zero Courant number
/// gives zero flux, exactly). Returns the largest sub-step count.
///
/// # Panics
/// If `p.len() != n * nb`, `c.len() != nb` or `n < 2`.
#[track_caller]
pub fn advect_periodic_lanes(
    p: &mut [f64],
    n: usize,
    nb: usize,
    c: &[f64],
    cfl_max: f64,
    limiter: Limiter,
    work: &mut AdvectionWork,
) -> usize {
    advect_lanes(p, n, nb, c, cfl_max, limiter, true, work).0
}

/// [`advect_periodic_lanes`] on the circle (`periodic`) or on a window with outflow
/// edges: ghost cells beyond the edges hold zero, so nothing flows in (the limited
/// correction of an inflow face vanishes with its zero upwind difference) and what the
/// flux carries across an edge leaves. Returns the largest sub-step count and the mass
/// (in units of `sum p`) that left through the lower and upper edge.
///
/// Each lane takes its own sub-steps. In a sub-step that at most `1 / GATHER` of the
/// lanes still take, their rows are gathered side by side, stepped alone and put back;
/// otherwise the whole block is stepped, the lanes that have taken all their sub-steps
/// with Courant number 0, which leaves them as they are with zero fluxes. Lanes are
/// independent lines and the exits are summed over the lanes in lane order, so either way
/// gives the same bits. Sub-step counts differ where a block's speeds straddle a multiple
/// of `cfl_max` (the fastest lines of a wide velocity box).
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn advect_lanes(
    p: &mut [f64],
    n: usize,
    nb: usize,
    c: &[f64],
    cfl_max: f64,
    limiter: Limiter,
    periodic: bool,
    work: &mut AdvectionWork,
) -> (usize, [f64; 2]) {
    assert_eq!(c.len(), nb, "advection: one Courant number per lane");
    // Each lane's sub-step count, once (none for a lane at rest).
    let mut steps = std::mem::take(&mut work.steps);
    steps.clear();
    steps.extend(c.iter().map(|&ci| {
        if ci == 0.0 {
            0
        } else {
            n_substeps(ci, cfl_max) as u32
        }
    }));
    let n_max = steps.iter().copied().max().unwrap_or(0) as usize;
    let mut exit = [0.0; 2];
    let mut rows = std::mem::take(&mut work.rows);
    for s in 0..n_max as u32 {
        work.moving.clear();
        if s > 0 {
            work.moving.extend((0..nb).filter(|&l| steps[l] > s));
        }
        let k = work.moving.len();
        let gathered = s > 0 && k * GATHER <= nb;
        work.courant.clear();
        if gathered {
            // The moving lanes alone: their rows side by side, `k` lanes a row.
            rows.clear();
            for j in 0..n {
                let row = &p[j * nb..(j + 1) * nb];
                rows.extend(work.moving.iter().map(|&l| row[l]));
            }
            work.courant
                .extend(work.moving.iter().map(|&l| c[l] / steps[l] as f64));
        } else {
            work.courant.extend(c.iter().zip(&steps).map(|(&ci, &nl)| {
                if s < nl {
                    ci / nl as f64
                } else {
                    0.0
                }
            }));
        }
        let (block, lanes) = if gathered {
            (&mut rows[..], k)
        } else {
            (&mut p[..], nb)
        };
        let e = step_dispatch(block, n, lanes, limiter, periodic, work);
        if gathered {
            for j in 0..n {
                let row = &mut p[j * nb..(j + 1) * nb];
                for (&l, &v) in work.moving.iter().zip(&rows[j * k..(j + 1) * k]) {
                    row[l] = v;
                }
            }
        }
        exit[0] += e[0];
        exit[1] += e[1];
    }
    work.rows = rows;
    work.steps = steps;
    (n_max, exit)
}

/// One step at Courant number `c`, `|c| <= 1`, on every lane. See the module docs.
///
/// # Panics
/// If `p.len() != n * nb`, `n < 2` or `|c| > 1`.
#[track_caller]
pub fn advect_periodic_step(
    p: &mut [f64],
    n: usize,
    nb: usize,
    c: f64,
    limiter: Limiter,
    work: &mut AdvectionWork,
) {
    work.courant.clear();
    work.courant.resize(nb, c);
    step_dispatch(p, n, nb, limiter, true, work);
}

trait LimitFn {
    fn limited(up: f64, delta: f64) -> f64;
}
macro_rules! limit_fn {
    ($name:ident, $variant:ident) => {
        struct $name;
        impl LimitFn for $name {
            #[inline(always)]
            fn limited(up: f64, delta: f64) -> f64 {
                Limiter::$variant.limited(up, delta)
            }
        }
    };
}
limit_fn!(VanLeerFn, VanLeer);
limit_fn!(MinmodFn, Minmod);
limit_fn!(SuperbeeFn, Superbee);
limit_fn!(McFn, Mc);
limit_fn!(UpwindFn, Upwind);

fn step_dispatch(
    p: &mut [f64],
    n: usize,
    nb: usize,
    limiter: Limiter,
    periodic: bool,
    work: &mut AdvectionWork,
) -> [f64; 2] {
    assert_eq!(p.len(), n * nb, "advection: block length");
    assert!(n >= 2, "advection: need at least 2 cells");
    assert!(
        work.courant.iter().all(|c| c.abs() <= 1.0 + 1e-12),
        "advection: |c| > 1"
    );
    match limiter {
        Limiter::VanLeer => step_impl::<VanLeerFn>(p, n, nb, periodic, work),
        Limiter::Minmod => step_impl::<MinmodFn>(p, n, nb, periodic, work),
        Limiter::Superbee => step_impl::<SuperbeeFn>(p, n, nb, periodic, work),
        Limiter::Mc => step_impl::<McFn>(p, n, nb, periodic, work),
        Limiter::Upwind => step_impl::<UpwindFn>(p, n, nb, periodic, work),
    }
}

/// The sign of a strip's Courant numbers: every lane `> 0`, every lane `<= 0`, or both
/// (they are finite: [`step_dispatch`] checks `|c| <= 1`).
#[derive(Clone, Copy)]
enum Sign {
    Positive,
    Negative,
    Mixed,
}

/// Lanes a group of [`face_walk`] holds in registers (two AVX2 vectors: measured faster
/// than one, whose faces wait on the division, and than four, which spill).
const GROUP: usize = 8;

/// Faces `0..=n` of the lanes `l..l + G` of a strip: `ext` is the strip with two ghost
/// rows at each end (`w` lanes a row), `p` the block from the strip's first lane on (row
/// stride `nb`). `G_f` is the flux through face `f`, between cells `f - 1` and `f` (on the
/// circle `G_n = G_0`, computed from the same values). The lanes' four upwind cells and
/// the previous face's flux stay in registers, so each cell is loaded once; cell `f - 1`
/// of `p` is updated once `G_f` is known, and `G_0`, `G_n` go to `lo` and `hi`. `DIR`: 1
/// every lane `c > 0`, 2 every lane `c <= 0`, 0 either, per lane. The fixed directions
/// take the upwind cells without a per-lane select; each lane's arithmetic is that of the
/// mixed case, and of every other lane width, so the bits are too.
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn face_walk<L: LimitFn, const DIR: u8, const G: usize>(
    ext: &[f64],
    w: usize,
    n: usize,
    l: usize,
    c: &[f64],
    corr: &[f64],
    p: &mut [f64],
    nb: usize,
    lo: &mut [f64],
    hi: &mut [f64],
) {
    let load = |r: usize| -> [f64; G] { group(ext, r * w + l) };
    let (c, corr): ([f64; G], [f64; G]) = (group(c, l), group(corr, l));
    let (mut pm2, mut pm1, mut p0) = (load(0), load(1), load(2));
    let mut g_prev = [0.0; G];
    for f in 0..=n {
        let pp1 = load(f + 3);
        let mut g = [0.0; G];
        for k in 0..G {
            let pos = match DIR {
                1 => true,
                2 => false,
                _ => c[k] > 0.0,
            };
            let up = if pos { pm1[k] - pm2[k] } else { pp1[k] - p0[k] };
            let donor = if pos { pm1[k] } else { p0[k] };
            g[k] = c[k] * donor + corr[k] * L::limited(up, p0[k] - pm1[k]);
        }
        if f == 0 {
            lo[l..l + G].copy_from_slice(&g);
        } else {
            let dst = &mut p[(f - 1) * nb + l..(f - 1) * nb + l + G];
            for k in 0..G {
                dst[k] -= g[k] - g_prev[k];
            }
        }
        if f == n {
            hi[l..l + G].copy_from_slice(&g);
        }
        g_prev = g;
        (pm2, pm1, p0) = (pm1, p0, pp1);
    }
}

/// Lanes per strip of [`step_impl`]: the strip's ghost-extended copy, `(n + 4) x STRIP`
/// values, stays in L1 for lines of up to ~100 cells.
const STRIP: usize = 32;

#[inline(always)]
fn step_impl<L: LimitFn>(
    p: &mut [f64],
    n: usize,
    nb: usize,
    periodic: bool,
    work: &mut AdvectionWork,
) -> [f64; 2] {
    let w = nb.min(STRIP);
    work.ext.resize((n + 4) * w, 0.0);
    work.flux.resize(3 * w, 0.0);
    let AdvectionWork {
        ext, flux, courant, ..
    } = work;
    let mut exit = [0.0; 2];
    // The lanes in strips of `w`: each strip is copied (with its ghost rows) into `ext`,
    // its face fluxes computed in order and each cell updated as soon as both of its
    // faces are known, so the working set is the strip, not the whole block. Every lane
    // sees the same arithmetic as in one pass over all lanes, and the exits are summed in
    // lane order: the result does not depend on the strip width.
    let mut l0 = 0;
    while l0 < nb {
        let wl = w.min(nb - l0);
        let row = |r: usize| r * nb + l0..r * nb + l0 + wl;
        // Ghost rows: ext row r holds cell r - 2 (mod n on the circle, 0 beyond a window).
        for r in 0..n {
            copy_short::<STRIP>(&mut ext[(r + 2) * w..(r + 2) * w + wl], &p[row(r)]);
        }
        if periodic {
            ext.copy_within(n * w..n * w + wl, 0);
            ext.copy_within((n + 1) * w..(n + 1) * w + wl, w);
            ext.copy_within(2 * w..2 * w + wl, (n + 2) * w);
            ext.copy_within(3 * w..3 * w + wl, (n + 3) * w);
        } else {
            ext[..wl].fill(0.0);
            ext[w..w + wl].fill(0.0);
            ext[(n + 2) * w..(n + 2) * w + wl].fill(0.0);
            ext[(n + 3) * w..(n + 3) * w + wl].fill(0.0);
        }
        let c = &courant[l0..l0 + wl];
        // Most strips move one way: a strip's lanes are cells of one velocity block,
        // which straddles zero speed only where a block holds cells of both signs.
        let sign = if c.iter().all(|&c| c > 0.0) {
            Sign::Positive
        } else if c.iter().all(|&c| c <= 0.0) {
            Sign::Negative
        } else {
            Sign::Mixed
        };
        // The Lax–Wendroff weight `|c| (1 - |c|) / 2` of each lane, once per strip.
        let (corr, g) = flux.split_at_mut(w);
        for (k, &c) in corr[..wl].iter_mut().zip(c) {
            let ac = c.abs();
            *k = 0.5 * ac * (1.0 - ac);
        }
        let (ext, corr) = (&ext[..], &corr[..wl]);
        // The strip's lanes in groups, each walking down the faces (`face_walk`); the
        // fluxes through the window edges are kept per lane and summed in lane order.
        let (edge_lo, edge_hi) = g.split_at_mut(w);
        let (edge_lo, edge_hi) = (&mut edge_lo[..wl], &mut edge_hi[..wl]);
        let col = &mut p[l0..];
        let mut l = 0;
        macro_rules! lanes {
            ($dir:literal, $g:expr) => {
                face_walk::<L, $dir, $g>(ext, w, n, l, c, corr, col, nb, edge_lo, edge_hi)
            };
        }
        while l + GROUP <= wl {
            match sign {
                Sign::Positive => lanes!(1, GROUP),
                Sign::Negative => lanes!(2, GROUP),
                Sign::Mixed => lanes!(0, GROUP),
            }
            l += GROUP;
        }
        while l < wl {
            match sign {
                Sign::Positive => lanes!(1, 1),
                Sign::Negative => lanes!(2, 1),
                Sign::Mixed => lanes!(0, 1),
            }
            l += 1;
        }
        if !periodic {
            for &g in edge_lo.iter() {
                exit[0] += (-g).max(0.0);
            }
            for &g in edge_hi.iter() {
                exit[1] += g.max(0.0);
            }
        }
        l0 += wl;
    }
    exit
}

#[cfg(test)]
mod tests {
    use super::{advect_lanes, AdvectionWork};
    use crate::operator::limiter::Limiter;

    /// Cell `j` of lane `l` of an `n`-cell block: a zero run, a plateau and a varying
    /// part, shifted from lane to lane, so that every limiter branch is taken.
    fn cell(n: usize, j: usize, l: usize) -> f64 {
        match (j * 5 + 3 * l) % n {
            0..=2 => 0.0,
            3..=6 => 1.5,
            j => 1.0 + ((j * 7 + l) % 5) as f64 * 0.3,
        }
    }

    /// Courant numbers per lane: all positive, all negative, and mixed (zero at lane 0),
    /// of magnitudes from 0.05 to 0.93.
    const SPEEDS: [fn(usize) -> f64; 3] = [
        |l| 0.05 + 0.04 * (l % 23) as f64,
        |l| -(0.05 + 0.04 * (l % 23) as f64),
        |l| 0.9 * ((l as f64) * 0.7).sin(),
    ];

    /// Lanes are independent lines: a block of 2 groups of [`super::GROUP`] lanes plus a
    /// tail of 3, in strips of 32 (so the second strip is a group and a tail), must come
    /// out lane by lane bitwise as each line advected alone (the one-lane path), with the
    /// same exits: one-way and mixed speeds, on the circle and on a window, in one
    /// sub-step and in up to three of varying count per lane. In one sub-step the exits
    /// are summed over the lanes in the same order, so they agree bitwise; over several,
    /// the block sums each sub-step over its lanes and the lines their sub-steps first.
    #[test]
    fn grouped_lanes_are_lines_advected_alone() {
        let n = 17;
        let nb = 2 * super::STRIP + 2 * super::GROUP + 3;
        let cell = |j: usize, l: usize| cell(n, j, l);
        for (limiter, cfl) in [
            (Limiter::VanLeer, 1.0),
            (Limiter::VanLeer, 0.4),
            (Limiter::Superbee, 0.4),
        ] {
            for periodic in [true, false] {
                for speed in SPEEDS {
                    let c: Vec<f64> = (0..nb).map(speed).collect();
                    let mut block: Vec<f64> = (0..n * nb).map(|i| cell(i / nb, i % nb)).collect();
                    let mut wk = AdvectionWork::default();
                    let (_, exit) =
                        advect_lanes(&mut block, n, nb, &c, cfl, limiter, periodic, &mut wk);
                    let mut alone_exit = [0.0; 2];
                    for l in 0..nb {
                        let mut line: Vec<f64> = (0..n).map(|j| cell(j, l)).collect();
                        let (_, e) = advect_lanes(
                            &mut line,
                            n,
                            1,
                            &c[l..=l],
                            cfl,
                            limiter,
                            periodic,
                            &mut wk,
                        );
                        alone_exit[0] += e[0];
                        alone_exit[1] += e[1];
                        for j in 0..n {
                            let (a, b) = (block[j * nb + l], line[j]);
                            assert_eq!(
                                a.to_bits(),
                                b.to_bits(),
                                "{limiter:?} periodic {periodic}: cell {j} lane {l}: {a} vs {b}"
                            );
                        }
                    }
                    if cfl == 1.0 {
                        assert_eq!(exit.map(f64::to_bits), alone_exit.map(f64::to_bits));
                    } else {
                        for (a, b) in exit.iter().zip(alone_exit) {
                            assert!((a - b).abs() <= 1e-15 * b.abs(), "exit {a} vs {b}");
                        }
                    }
                    if !periodic {
                        assert!(exit[0] + exit[1] > 0.0, "mass leaves the window");
                    }
                }
            }
        }
    }

    /// The lanes still moving in a later sub-step, stepped by themselves where few move
    /// ([`super::GATHER`]), give the block and the exits bitwise as the whole block
    /// stepped at every sub-step with zero Courant numbers on the lanes that have finished
    /// (written out here with the one-step kernel): one to four sub-steps of varying count
    /// per lane, one-way and mixed speeds (a zero among them), on the circle and on a
    /// window, three limiters; later sub-steps of both kinds occur.
    #[test]
    fn gathered_lanes_are_the_whole_block_stepped() {
        use super::{n_substeps, step_dispatch, GATHER};
        let n = 19;
        let nb = super::STRIP + super::GROUP + 5;
        let cfl = 0.25;
        let mut kinds = [0usize; 2];
        for limiter in [Limiter::VanLeer, Limiter::Superbee, Limiter::Minmod] {
            for periodic in [true, false] {
                for speed in SPEEDS {
                    let c: Vec<f64> = (0..nb).map(speed).collect();
                    let steps: Vec<usize> = c
                        .iter()
                        .map(|&ci| if ci == 0.0 { 0 } else { n_substeps(ci, cfl) })
                        .collect();
                    let n_max = *steps.iter().max().unwrap();
                    assert!(n_max >= 3, "{n_max} sub-steps");
                    let start: Vec<f64> = (0..n * nb).map(|i| cell(n, i / nb, i % nb)).collect();
                    let mut wk = AdvectionWork::default();
                    let (mut whole, mut got) = (start.clone(), start);
                    let mut want = [0.0; 2];
                    for s in 0..n_max {
                        let moving = steps.iter().filter(|&&k| k > s).count();
                        if s > 0 {
                            kinds[usize::from(moving * GATHER <= nb)] += 1;
                        }
                        wk.courant.clear();
                        wk.courant.extend(c.iter().zip(&steps).map(|(&ci, &k)| {
                            if s < k {
                                ci / k as f64
                            } else {
                                0.0
                            }
                        }));
                        let e = step_dispatch(&mut whole, n, nb, limiter, periodic, &mut wk);
                        want[0] += e[0];
                        want[1] += e[1];
                    }
                    let (ns, exit) =
                        advect_lanes(&mut got, n, nb, &c, cfl, limiter, periodic, &mut wk);
                    assert_eq!(ns, n_max);
                    for (i, (a, b)) in whole.iter().zip(&got).enumerate() {
                        assert_eq!(
                            a.to_bits(),
                            b.to_bits(),
                            "{limiter:?} periodic {periodic}: cell {} lane {}: {a} vs {b}",
                            i / nb,
                            i % nb
                        );
                    }
                    assert_eq!(
                        want.map(f64::to_bits),
                        exit.map(f64::to_bits),
                        "{want:?} {exit:?}"
                    );
                    if !periodic {
                        assert!(exit[0] + exit[1] > 0.0, "mass leaves the window");
                    }
                }
            }
        }
        // Later sub-steps of the whole block and of the gathered lanes both occur.
        assert!(kinds[0] > 0 && kinds[1] > 0, "{kinds:?}");
    }

    /// A strip whose lanes all move one way (every Courant number `> 0`, or none) takes
    /// the upwind cells without a per-lane select. Lanes are independent, so each lane
    /// must come out bitwise as it does in a strip where one more lane moves the other
    /// way (the per-lane path): every limiter, on the circle and on a window, with a
    /// zero Courant number among the non-positive ones, over three sub-steps.
    #[test]
    fn one_way_strips_are_the_per_lane_path() {
        let n = 23;
        let limiters = [
            Limiter::VanLeer,
            Limiter::Minmod,
            Limiter::Superbee,
            Limiter::Mc,
            Limiter::Upwind,
        ];
        // A bump, a plateau and a zero run, so that every limiter branch is taken.
        let cell = |j: usize, l: usize| -> f64 {
            match (j + 3 * l) % n {
                0..=3 => 0.0,
                4..=8 => 1.5,
                j => 1.0 + ((j * 7 + l) % 5) as f64 * 0.3,
            }
        };
        for limiter in limiters {
            for periodic in [true, false] {
                for sign in [1.0, -1.0] {
                    let c: Vec<f64> = [0.1, 0.35, 1.9, 0.55, 0.2, 0.0]
                        .iter()
                        .map(|&v| sign * v)
                        .filter(|&v| sign < 0.0 || v > 0.0)
                        .collect();
                    let k = c.len();
                    let mut one_way: Vec<f64> = (0..n * k).map(|i| cell(i / k, i % k)).collect();
                    let mut mixed_c = c.clone();
                    mixed_c.push(-sign * 0.3);
                    let mut mixed: Vec<f64> = (0..n * (k + 1))
                        .map(|i| cell(i / (k + 1), i % (k + 1)))
                        .collect();
                    let mut wk = AdvectionWork::default();
                    let cfl = 0.8;
                    advect_lanes(&mut one_way, n, k, &c, cfl, limiter, periodic, &mut wk);
                    advect_lanes(
                        &mut mixed,
                        n,
                        k + 1,
                        &mixed_c,
                        cfl,
                        limiter,
                        periodic,
                        &mut wk,
                    );
                    for j in 0..n {
                        for l in 0..k {
                            let (a, b) = (one_way[j * k + l], mixed[j * (k + 1) + l]);
                            assert_eq!(
                                a.to_bits(),
                                b.to_bits(),
                                "{limiter:?} periodic {periodic} sign {sign}: cell {j} lane {l}: {a} vs {b}"
                            );
                        }
                    }
                }
            }
        }
    }
}
