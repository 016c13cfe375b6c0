//! The stepping kernel: the paths of one block, with the boundary treatment of the FP
//! domain (periodic angles wrapped, windows absorbing with the exit time kept, velocity
//! walls reflecting), counted into the block's histograms at the saved times. The one-step
//! maps live in [`super::scheme`]; this file owns the path loop, the boundaries and the
//! per-path functionals.
//!
//! **Groups.** A block's paths are stepped in groups of [`GROUP`]: one step of the whole
//! group, then the boundaries of each path. The model is asked for the drift (and the
//! diffusion) of the whole group in one call ([`Model::accel_batch`]), which removes a
//! dynamic call per path and evaluation and lets a network evaluate as matrix products.
//! Each path draws from its own stream and follows its own arithmetic, and the
//! histograms and moment sums are filled in path order at each saved time, so the
//! results are bitwise those of one path at a time. The end of the step is one pass over
//! the group ([`Bounds::settle_group`], four paths a register on AVX2 builds) that decides
//! most steps by selects, with the crossing correction from the interpolants' bounds;
//! its path-by-path reference ([`Bounds::settle_path`]) serves the rest, a group with a
//! failed drift evaluation and, on builds without AVX2, the steps without the correction.
//!
//! **Exit-time correction** (`crossing`): between two steps the angle is a `C^1` path
//! (the noise enters the velocity), so a window edge or the knee maximum can be crossed
//! inside a step that ends back inside. With the correction on, each step's angle path
//! is taken as the cubic Hermite interpolant of its end values and end velocities — the
//! conditional mean path of the integrated Brownian motion given both ends, exact for a
//! constant acceleration — and its interior extrema are checked against the window edges
//! (an exit at the interpolant's first crossing) and enter the path maxima
//! (docs/method.md, "Monte Carlo").

use rand_chacha::ChaCha8Rng;

use crate::error::{FpError, Result};
use crate::grid::{wrap_angle, Axis};
use crate::model::Model;
use crate::problem::Problem;

use super::histogram::BlockOut;
use super::scheme::{Draws, Eval, Noise, Scratch, Step};
use super::streams::{normal_pair, path_rng};
use super::McScheme;

/// How a block is stepped.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stepping {
    pub(super) scheme: McScheme,
    /// Steps per solver step.
    pub(super) substeps: usize,
    /// Random draws of the fine step consumed per step: `1` normally, `c > 1` for the
    /// coupled coarse run of step control (its Brownian increments are the sums of `c`
    /// fine ones, so the two runs share their random numbers).
    pub(super) coarsen: usize,
    pub(super) crossing: bool,
    /// Keep each path's knee angle at every saved time (NaN once it has left).
    pub(super) record_knee: bool,
}

/// The first mirror image of `w` at the wall it is beyond, or `w` inside `[lo, hi]`.
#[inline(always)]
fn reflect_once(w: f64, lo: f64, hi: f64) -> f64 {
    let above = 2.0 * hi - w;
    let below = 2.0 * lo - w;
    if w > hi {
        above
    } else if w < lo {
        below
    } else {
        w
    }
}

/// `r` beyond a wall of `[lo, hi]` (false for NaN, which the walls leave as it is).
#[inline(always)]
fn outside(r: f64, lo: f64, hi: f64) -> bool {
    (r > hi) | (r < lo)
}

/// The images after the first, for [`Bounds::settled_velocity`].
#[cold]
#[inline(never)]
fn reflect_more(mut w: f64, lo: f64, hi: f64) -> f64 {
    for _ in 1..8 {
        if w > hi {
            w = 2.0 * hi - w;
        } else if w < lo {
            w = 2.0 * lo - w;
        } else {
            return w;
        }
    }
    w.clamp(lo, hi)
}

/// The cubic Hermite interpolant on one step, `p(s)` for `s` in `[0, 1]`, from the end
/// values `t0, t1` and the end slopes `m0 = h omega_0`, `m1 = h omega_1`.
///
/// `p(s) = (1 - s) t0 + s t1 + s (1 - s) [(1 - s)(m0 - d) - s (m1 - d)]`, `d = t1 - t0`, so
/// `p` stays within `slack = max(|m0 - d|, |m1 - d|) / 4` of the chord: steps whose ends
/// are farther than that from a level are decided without the cubic.
///
/// `p` is monotone on `[0, 1]` when both end slopes have the chord's sign and
/// `m0^2 + m1^2 <= 9 d^2` (Fritsch & Carlson, SIAM J. Numer. Anal. 17 (1980) 238–246):
/// then its extremes are its ends and it has no interior maximum to look for.
#[derive(Clone, Copy)]
struct Hermite {
    c: [f64; 4],
    lo: f64,
    hi: f64,
    monotone: bool,
}

impl Hermite {
    fn new(t0: f64, t1: f64, m0: f64, m1: f64) -> Self {
        let d = t1 - t0;
        let slack = 0.25 * (m0 - d).abs().max((m1 - d).abs());
        // `&` and `|`, not `&&` and `||`: the signs change from path to path, and
        // short-circuits would be branches.
        let same_sign =
            ((d > 0.0) & (m0 >= 0.0) & (m1 >= 0.0)) | ((d < 0.0) & (m0 <= 0.0) & (m1 <= 0.0));
        Hermite {
            c: [t0, m0, 3.0 * d - 2.0 * m0 - m1, m0 + m1 - 2.0 * d],
            lo: t0.min(t1) - slack,
            hi: t0.max(t1) + slack,
            monotone: same_sign & (m0 * m0 + m1 * m1 <= 9.0 * d * d),
        }
    }

    #[inline]
    fn at(&self, s: f64) -> f64 {
        let c = &self.c;
        c[0] + s * (c[1] + s * (c[2] + s * c[3]))
    }

    /// The interior stationary points in `(0, 1)` (at most two).
    fn stationary(&self) -> [Option<f64>; 2] {
        let (a, b, c) = (3.0 * self.c[3], 2.0 * self.c[2], self.c[1]);
        let inside = |s: f64| if s > 0.0 && s < 1.0 { Some(s) } else { None };
        if a.abs() < 1e-14 * (b.abs() + c.abs()) {
            if b == 0.0 {
                return [None, None];
            }
            return [inside(-c / b), None];
        }
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return [None, None];
        }
        // Numerically stable roots of a s^2 + b s + c.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let r1 = q / a;
        let r2 = if q != 0.0 { c / q } else { r1 };
        [inside(r1), inside(r2)]
    }

    /// No interior maximum above `floor`, by the bounds alone: the interpolant is
    /// monotone or lies below `floor`. (`|`, not `||`: no branch where it is inlined.)
    #[inline(always)]
    fn no_max_above(&self, floor: f64) -> bool {
        self.monotone | (self.hi <= floor)
    }

    /// The interpolant inside `[lo, hi)` over the whole step, by its bounds alone.
    #[inline(always)]
    fn bounds_inside(&self, lo: f64, hi: f64) -> bool {
        (self.lo >= lo) & (self.hi < hi)
    }

    /// The interior maximum above `floor` (value, s), if any.
    fn max_above(&self, floor: f64) -> Option<(f64, f64)> {
        if self.no_max_above(floor) {
            return None;
        }
        let mut best: Option<(f64, f64)> = None;
        for s in self.stationary().into_iter().flatten() {
            let v = self.at(s);
            if v > best.map_or(floor, |b| b.0) {
                best = Some((v, s));
            }
        }
        best
    }

    /// The first `s` in `(0, 1]` where the interpolant leaves `[lo, hi)`, given `p(0)`
    /// inside and either an interior extremum or `p(1)` outside: bisection to 1e-6.
    fn first_exit(&self, lo: f64, hi: f64) -> Option<f64> {
        if self.bounds_inside(lo, hi) {
            return None;
        }
        let out = |v: f64| v < lo || v >= hi;
        let mut first: Option<f64> = None;
        for s in self.stationary().into_iter().flatten() {
            if out(self.at(s)) && first.is_none_or(|f| s < f) {
                first = Some(s);
            }
        }
        if first.is_none() && out(self.at(1.0)) {
            first = Some(1.0);
        }
        let mut b = first?;
        let mut a = 0.0;
        for _ in 0..20 {
            let m = 0.5 * (a + b);
            if out(self.at(m)) {
                b = m;
            } else {
                a = m;
            }
        }
        Some(b)
    }
}

/// The domain's boundaries, as the paths see them.
struct Bounds {
    /// Periodic angles (wrapped to `[-pi, pi)`).
    wrap: [bool; 2],
    /// Velocity axes with reflecting walls at `wlo`, `whi`.
    walls: [bool; 2],
    wlo: [f64; 2],
    whi: [f64; 2],
    /// Angle axes with absorbing windows `[alo, ahi)`.
    windowed: [bool; 2],
    alo: [f64; 2],
    ahi: [f64; 2],
    two: bool,
}

impl Bounds {
    /// Angle `a`'s value `v`, wrapped where the angle is periodic.
    #[inline(always)]
    fn settled_angle(&self, a: usize, v: f64) -> f64 {
        if self.wrap[a] {
            wrap_angle(v)
        } else {
            v
        }
    }

    /// Velocity `a`'s value `w` after its first mirror image at a wall (`w` itself on an
    /// axis without walls), and whether that image is beyond a wall too (a step longer
    /// than the channel). Selects only: a path that stays inside (nearly every path at
    /// nearly every step) costs no branch.
    #[inline(always)]
    fn velocity_once(&self, a: usize, w: f64) -> (f64, bool) {
        let (lo, hi) = (self.wlo[a], self.whi[a]);
        let r = reflect_once(w, lo, hi);
        let walls = self.walls[a];
        (if walls { r } else { w }, walls & outside(r, lo, hi))
    }

    /// Velocity `a`'s value `w`, reflected into the walls where it has them: mirror
    /// images at the walls, up to eight, then a clamp; the first by
    /// [`velocity_once`](Self::velocity_once), the rare others in [`reflect_more`].
    #[inline(always)]
    fn settled_velocity(&self, a: usize, w: f64) -> f64 {
        match self.velocity_once(a, w) {
            (r, true) => reflect_more(r, self.wlo[a], self.whi[a]),
            (r, false) => r,
        }
    }

    /// `y` with its periodic angles wrapped and its velocities reflected into the walls.
    #[inline(always)]
    fn settled(&self, y: &[f64; 4]) -> [f64; 4] {
        [
            self.settled_angle(0, y[0]),
            self.settled_angle(1, y[1]),
            self.settled_velocity(0, y[2]),
            self.settled_velocity(1, y[3]),
        ]
    }

    #[inline(always)]
    fn inside_angle(&self, x: f64, a: usize) -> bool {
        !self.windowed[a] | ((x >= self.alo[a]) & (x < self.ahi[a]))
    }

    /// Both angles inside their windows.
    #[inline(always)]
    fn inside(&self, x: &[f64; 4]) -> bool {
        self.inside_angle(x[0], 0) & (!self.two | self.inside_angle(x[1], 1))
    }

    /// The end of one step, for a group whose drifts were all finite: each path still
    /// alive takes its settled end state from `x1[i]` (the step of length `dt` from `t0`
    /// to `t`), leaves when that state is outside a window or, with the crossing
    /// correction (`crossing`), when the step's interpolants say so ([`Bounds::cross`]),
    /// and a path that stays raises its knee and hip maxima.
    ///
    /// Two passes. The first settles, for every path at once, the steps that are
    /// decided without a branch: those that need at most one mirror image at a wall
    /// and whose end state is inside both windows or, with the correction, whose
    /// interpolants' bounds lie inside both windows and below the maxima, or are
    /// monotone (exactly the early returns of [`Hermite::first_exit`] and
    /// [`Hermite::max_above`]). It has no branch and no call (selects only,
    /// loop-invariant choices only), so the events that change from path to path cost
    /// no misprediction; on AVX2 builds it takes four paths at a time in AVX registers
    /// ([`settle_quick4`](Self::settle_quick4)). The rare other steps (an
    /// exit, an interpolant near an edge or above a maximum, a second wall image) are
    /// left as they were and marked; the second pass gives each of them to the
    /// path-by-path [`settle_path`](Self::settle_path), the reference this method must
    /// equal bitwise.
    ///
    /// Without the correction on a build without AVX2 the path-by-path loop is as fast
    /// (its branches follow the exits, which are rare), so it is used there
    /// ([`vector_settle`](Self::vector_settle)).
    #[inline(always)]
    fn settle_group(
        &self,
        g: &mut Group,
        x1: &[[f64; 4]],
        knee: usize,
        [t0, t, dt]: [f64; 3],
        crossing: bool,
    ) {
        // One bit per path of the group (`GROUP <= 64`), set for the rare paths.
        let mut slow = 0u64;
        let slow = &mut slow;
        // Compiled for each case (measured: 15-20 % faster than one loop that tests
        // them): a windowed problem has no wrap in the first pass at all, and the
        // knee's and the correction's choices are constants.
        let wrap = self.wrap != [false, false];
        match (wrap, knee, crossing) {
            (false, 0, true) => self.settle_quick::<false, 0, true>(g, x1, t, dt, slow),
            (false, _, true) => self.settle_quick::<false, 1, true>(g, x1, t, dt, slow),
            (true, 0, true) => self.settle_quick::<true, 0, true>(g, x1, t, dt, slow),
            (true, _, true) => self.settle_quick::<true, 1, true>(g, x1, t, dt, slow),
            (false, 0, false) => self.settle_quick::<false, 0, false>(g, x1, t, dt, slow),
            (false, _, false) => self.settle_quick::<false, 1, false>(g, x1, t, dt, slow),
            (true, 0, false) => self.settle_quick::<true, 0, false>(g, x1, t, dt, slow),
            (true, _, false) => self.settle_quick::<true, 1, false>(g, x1, t, dt, slow),
        }
        let crossing = crossing.then_some((dt, t0));
        // The marked paths in index order, lowest bit first.
        let mut rest = *slow;
        while rest != 0 {
            let i = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            self.settle_slow(g, i, &x1[i], knee, t, crossing);
        }
    }

    /// Whether [`settle_group`](Self::settle_group) is the faster end of a step: with
    /// the crossing correction always, without it where it takes four paths at a time
    /// (AVX2 builds).
    fn vector_settle(&self, crossing: bool) -> bool {
        crossing || cfg!(all(target_arch = "x86_64", target_feature = "avx2"))
    }

    /// The first pass of [`settle_group`](Self::settle_group): the steps of paths still
    /// alive that it decides are settled, the others marked in `slow`, bit `i` for path
    /// `i` (and left as they were); `WRAP`: some angle is periodic; `KNEE`: the knee's
    /// angle index; `CROSS`: the crossing correction.
    #[inline(always)]
    fn settle_quick<const WRAP: bool, const KNEE: usize, const CROSS: bool>(
        &self,
        g: &mut Group,
        x1: &[[f64; 4]],
        t: f64,
        dt: f64,
        slow: &mut u64,
    ) {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        let done = self.settle_quick4::<KNEE, CROSS>(g, x1, t, dt, slow);
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        let done = 0;
        let n = x1.len();
        let (xs, alive) = (&mut g.x[..n], &g.alive[..n]);
        let (kmax, hmax) = (&mut g.kmax[..n], &mut g.hmax[..n]);
        let pick = |c: bool, a: f64, b: f64| if c { a } else { b };
        let within =
            |c: &Hermite, a: usize| !self.windowed[a] | c.bounds_inside(self.alo[a], self.ahi[a]);
        for i in done..n {
            let was = alive[i];
            let y = &x1[i];
            let angle = |a: usize| {
                if WRAP {
                    self.settled_angle(a, y[a])
                } else {
                    y[a]
                }
            };
            let (s0, s1) = (angle(0), angle(1));
            let (s2, more0) = self.velocity_once(0, y[2]);
            let (s3, more1) = self.velocity_once(1, y[3]);
            let quick = if CROSS {
                let x0 = xs[i];
                let cubic = |a: usize, v: f64| Hermite::new(x0[a], y[a], dt * x0[2 + a], dt * v);
                let (c0, c1) = (cubic(0, s2), cubic(1, s3));
                let ck = if KNEE == 0 { &c0 } else { &c1 };
                within(&c0, 0)
                    & (!self.two | within(&c1, 1))
                    & ck.no_max_above(kmax[i][0])
                    & ((KNEE == 0) | c0.no_max_above(hmax[i][0]))
            } else {
                self.inside(&[s0, s1, s2, s3])
            };
            // A path that stays: alive, its exit time and the window test unchanged.
            let stays = was & quick & !more0 & !more1;
            *slow |= u64::from(was & !stays) << i;
            // Component by component: a state whose parts were stored one by one and
            // then moved as a whole is reloaded wider than it was written (a
            // store-forwarding stall that took a sixth of the kernel's time).
            let xi = &mut xs[i];
            xi[0] = pick(stays, s0, xi[0]);
            xi[1] = pick(stays, s1, xi[1]);
            xi[2] = pick(stays, s2, xi[2]);
            xi[3] = pick(stays, s3, xi[3]);
            let sk = if KNEE == 0 { s0 } else { s1 };
            let (k, h) = (&mut kmax[i], &mut hmax[i]);
            let (up_k, up_h) = (stays & (sk > k[0]), stays & (s0 > h[0]));
            k[1] = pick(up_k, t, k[1]);
            k[0] = pick(up_k, sk, k[0]);
            h[1] = pick(up_h, t, h[1]);
            h[0] = pick(up_h, s0, h[0]);
        }
    }

    /// The loop of [`settle_quick`](Self::settle_quick), four paths at a time, one per lane
    /// of an AVX register; returns how many paths it took (the group's length rounded down
    /// to a multiple of four; the scalar loop takes the rest). A periodic angle is wrapped
    /// by [`four::Lanes::wrap`], [`wrap_angle`]'s branch-free range; a lane beyond it is
    /// left to the path-by-path pass. Each lane does the scalar loop's IEEE operations in
    /// the same order, and its comparisons are the ordered ones (false with NaN), as
    /// Rust's are; `f64::max` and `f64::min`, which return the other operand of a NaN, are
    /// [`four::max_num`] and [`four::min_num`]. So it gives the scalar loop's bits, NaN
    /// included. The states, the maxima and the alive flags are moved in and out by
    /// register transposes ([`crate::lanes`]).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    #[inline(always)]
    fn settle_quick4<const KNEE: usize, const CROSS: bool>(
        &self,
        g: &mut Group,
        x1: &[[f64; 4]],
        t: f64,
        dt: f64,
        slow: &mut u64,
    ) -> usize {
        use crate::lanes::{load2x4, load4x4, store2x4, store4x4};
        use std::arch::x86_64::*;
        let n4 = x1.len() / 4 * 4;
        assert!(g.x.len() >= n4 && g.alive.len() >= n4 && n4 <= 64);
        assert!(g.kmax.len() >= n4 && g.hmax.len() >= n4);
        // SAFETY: AVX2 is compiled in (the `cfg` above). Paths `i..i + 4` are in bounds
        // of every array (asserted): `[f64; 4]` states are sixteen consecutive doubles,
        // `[f64; 2]` maxima eight, and `bool`s are bytes of value 0 or 1, read as one
        // `u32`.
        unsafe {
            let v = four::Lanes::new(self);
            let (ts, dts) = (_mm256_set1_pd(t), _mm256_set1_pd(dt));
            for i in (0..n4).step_by(4) {
                let xp = g.x.as_mut_ptr().add(i) as *mut f64;
                let (kp, hp) = (
                    g.kmax.as_mut_ptr().add(i) as *mut f64,
                    g.hmax.as_mut_ptr().add(i) as *mut f64,
                );
                let [a0, a1, w0, w1] = load4x4(xp);
                let [y0, y1, y2, y3] = load4x4(x1.as_ptr().add(i) as *const f64);
                let ([kv, kt], [hv, ht]) = (load2x4(kp), load2x4(hp));
                let (s2, more0) = v.velocity_once(0, y2);
                let (s3, more1) = v.velocity_once(1, y3);
                // A periodic angle beyond a turn goes to the path-by-path pass, as a second
                // wall image does.
                let ((s0, far0), (s1, far1)) = (v.wrap(0, y0), v.wrap(1, y1));
                let (more0, more1) = (_mm256_or_pd(more0, far0), _mm256_or_pd(more1, far1));
                let quick = if CROSS {
                    let c0 =
                        four::Bounds4::new(a0, y0, _mm256_mul_pd(dts, w0), _mm256_mul_pd(dts, s2));
                    let c1 =
                        four::Bounds4::new(a1, y1, _mm256_mul_pd(dts, w1), _mm256_mul_pd(dts, s3));
                    let ck = if KNEE == 0 { &c0 } else { &c1 };
                    let mut q = _mm256_and_pd(v.within(&c0, 0), ck.no_max_above(kv));
                    if self.two {
                        q = _mm256_and_pd(q, v.within(&c1, 1));
                    }
                    if KNEE != 0 {
                        q = _mm256_and_pd(q, c0.no_max_above(hv));
                    }
                    q
                } else if self.two {
                    _mm256_and_pd(v.inside(0, s0), v.inside(1, s1))
                } else {
                    v.inside(0, s0)
                };
                let alive = std::ptr::read_unaligned(g.alive.as_ptr().add(i) as *const u32);
                let was = _mm256_castsi256_pd(_mm256_cmpgt_epi64(
                    _mm256_cvtepu8_epi64(_mm_cvtsi32_si128(alive as i32)),
                    _mm256_setzero_si256(),
                ));
                let stays = _mm256_andnot_pd(_mm256_or_pd(more0, more1), _mm256_and_pd(was, quick));
                let marked = _mm256_movemask_pd(_mm256_andnot_pd(stays, was));
                *slow |= (marked as u64) << i;
                let pick = |new, old| _mm256_blendv_pd(old, new, stays);
                store4x4(xp, [pick(s0, a0), pick(s1, a1), pick(s2, w0), pick(s3, w1)]);
                let sk = if KNEE == 0 { s0 } else { s1 };
                let up_k = _mm256_and_pd(stays, _mm256_cmp_pd::<_CMP_GT_OQ>(sk, kv));
                let up_h = _mm256_and_pd(stays, _mm256_cmp_pd::<_CMP_GT_OQ>(s0, hv));
                store2x4(
                    kp,
                    [
                        _mm256_blendv_pd(kv, sk, up_k),
                        _mm256_blendv_pd(kt, ts, up_k),
                    ],
                );
                store2x4(
                    hp,
                    [
                        _mm256_blendv_pd(hv, s0, up_h),
                        _mm256_blendv_pd(ht, ts, up_h),
                    ],
                );
            }
        }
        n4
    }

    /// [`settle_path`](Self::settle_path), out of line: the second pass of
    /// [`settle_group`](Self::settle_group), for its rare paths.
    #[inline(never)]
    fn settle_slow(
        &self,
        g: &mut Group,
        i: usize,
        x1: &[f64; 4],
        knee: usize,
        t: f64,
        crossing: Option<(f64, f64)>,
    ) {
        self.settle_path(g, i, x1, knee, t, crossing);
    }

    /// The end of one step for path `i` alone, with branches: the crossing correction
    /// when `crossing = Some((dt, t0))`, otherwise an exit at `t` when the end state is
    /// outside a window. It is the reference [`settle_group`](Self::settle_group) must
    /// equal, and it serves every step without the correction and a group in which
    /// some drift was not finite. Inlined into the path loop of the steps without the
    /// correction (as a call per path and step it cost them, measured); the second pass
    /// of [`settle_group`](Self::settle_group) calls it through
    /// [`settle_slow`](Self::settle_slow).
    #[inline(always)]
    fn settle_path(
        &self,
        g: &mut Group,
        i: usize,
        x1: &[f64; 4],
        knee: usize,
        t: f64,
        crossing: Option<(f64, f64)>,
    ) {
        if !g.alive[i] {
            return;
        }
        let x0 = g.x[i];
        // Settled in place and read through a reference: a copy of a state whose
        // components were just stored one by one (as `settled` builds its result) is
        // reloaded wider than it was written (a store-forwarding stall that cost a tenth
        // of the kernel's time).
        let gx = &mut g.x[i];
        *gx = *x1;
        for a in 0..2 {
            gx[a] = self.settled_angle(a, gx[a]);
            gx[2 + a] = self.settled_velocity(a, gx[2 + a]);
        }
        let x = &*gx;
        let (kmax, hmax) = (&mut g.kmax[i], &mut g.hmax[i]);
        if let Some((dt, t0)) = crossing {
            // `x1` keeps the unwrapped angle ends of the step.
            if let Some(s) = self.cross(&x0, x1, x, dt, kmax, hmax, t0) {
                g.alive[i] = false;
                g.exit_time[i] = t0 + s * dt;
                return;
            }
        } else if !self.inside(x) {
            g.alive[i] = false;
            g.exit_time[i] = t;
            return;
        }
        if x[knee] > kmax[0] {
            *kmax = [x[knee], t];
        }
        if x[0] > hmax[0] {
            *hmax = [x[0], t];
        }
    }

    /// The crossing correction of one step from `x0` to the unwrapped `ends` (settled:
    /// `x`): the fraction `s` of the step at which the path's Hermite interpolant first
    /// leaves a window, or `None`, after raising the knee and hip maxima to the
    /// interpolant's interior maxima (their times from `t0`).
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn cross(
        &self,
        x0: &[f64; 4],
        ends: &[f64; 4],
        x: &[f64; 4],
        dt: f64,
        kmax: &mut Peak,
        hmax: &mut Peak,
        t0: f64,
    ) -> Option<f64> {
        let cubic = |a: usize| Hermite::new(x0[a], ends[a], dt * x0[2 + a], dt * x[2 + a]);
        // Each angle's interpolant once per step.
        let c0 = cubic(0);
        let cubics = [c0, if self.two { cubic(1) } else { c0 }];
        let knee = usize::from(self.two);
        let mut first: Option<f64> = None;
        for a in 0..=knee {
            if self.windowed[a] {
                if let Some(s) = cubics[a].first_exit(self.alo[a], self.ahi[a]) {
                    first = Some(first.map_or(s, |f: f64| f.min(s)));
                }
            }
        }
        if first.is_some() {
            return first;
        }
        if let Some((v, s)) = cubics[knee].max_above(kmax[0]) {
            *kmax = [v, t0 + s * dt];
        }
        if knee != 0 {
            if let Some((v, s)) = cubics[0].max_above(hmax[0]) {
                *hmax = [v, t0 + s * dt];
            }
        } else {
            *hmax = *kmax;
        }
        None
    }
}

/// A path's maximum of an angle and the time it was reached.
type Peak = [f64; 2];

/// The four-lane pieces of [`Bounds::settle_quick4`]: [`Bounds`]'s walls and windows and
/// [`Hermite`]'s bounds on AVX registers, one path per lane (masks: all bits set for
/// true).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
mod four {
    use std::arch::x86_64::*;

    use super::Bounds;

    /// `f64::max` on four lanes: `a` where `b` is NaN (`vmaxpd` alone returns its second
    /// operand when either is NaN, so `b` where `a` is).
    #[inline(always)]
    pub(super) unsafe fn max_num(a: __m256d, b: __m256d) -> __m256d {
        unless_nan(_mm256_max_pd(a, b), a, b)
    }

    /// `f64::min` on four lanes, as [`max_num`].
    #[inline(always)]
    pub(super) unsafe fn min_num(a: __m256d, b: __m256d) -> __m256d {
        unless_nan(_mm256_min_pd(a, b), a, b)
    }

    /// `m`, with `a` in the lanes where `b` is NaN.
    #[inline(always)]
    unsafe fn unless_nan(m: __m256d, a: __m256d, b: __m256d) -> __m256d {
        _mm256_blendv_pd(m, a, _mm256_cmp_pd::<_CMP_UNORD_Q>(b, b))
    }

    /// The bounds and the monotonicity test of [`Hermite`](super::Hermite) for four steps,
    /// one per lane (masks: all bits set for true), with
    /// [`Hermite::new`](super::Hermite::new)'s operations in its order.
    pub(super) struct Bounds4 {
        lo: __m256d,
        hi: __m256d,
        monotone: __m256d,
    }

    impl Bounds4 {
        #[inline(always)]
        pub(super) unsafe fn new(t0: __m256d, t1: __m256d, m0: __m256d, m1: __m256d) -> Self {
            let zero = _mm256_setzero_pd();
            let abs = |v| _mm256_andnot_pd(_mm256_set1_pd(-0.0), v);
            let d = _mm256_sub_pd(t1, t0);
            let slack = _mm256_mul_pd(
                _mm256_set1_pd(0.25),
                max_num(abs(_mm256_sub_pd(m0, d)), abs(_mm256_sub_pd(m1, d))),
            );
            let and3 = |a, b, c| _mm256_and_pd(_mm256_and_pd(a, b), c);
            let rising = and3(
                _mm256_cmp_pd::<_CMP_GT_OQ>(d, zero),
                _mm256_cmp_pd::<_CMP_GE_OQ>(m0, zero),
                _mm256_cmp_pd::<_CMP_GE_OQ>(m1, zero),
            );
            let falling = and3(
                _mm256_cmp_pd::<_CMP_LT_OQ>(d, zero),
                _mm256_cmp_pd::<_CMP_LE_OQ>(m0, zero),
                _mm256_cmp_pd::<_CMP_LE_OQ>(m1, zero),
            );
            let squares = _mm256_add_pd(_mm256_mul_pd(m0, m0), _mm256_mul_pd(m1, m1));
            let chord = _mm256_mul_pd(_mm256_mul_pd(_mm256_set1_pd(9.0), d), d);
            Bounds4 {
                lo: _mm256_sub_pd(min_num(t0, t1), slack),
                hi: _mm256_add_pd(max_num(t0, t1), slack),
                monotone: _mm256_and_pd(
                    _mm256_or_pd(rising, falling),
                    _mm256_cmp_pd::<_CMP_LE_OQ>(squares, chord),
                ),
            }
        }

        /// [`Hermite::no_max_above`](super::Hermite::no_max_above) of each lane.
        #[inline(always)]
        pub(super) unsafe fn no_max_above(&self, floor: __m256d) -> __m256d {
            _mm256_or_pd(self.monotone, _mm256_cmp_pd::<_CMP_LE_OQ>(self.hi, floor))
        }
    }

    /// [`Bounds`] with its walls' and windows' limits as four-lane registers, for
    /// [`Bounds::settle_quick4`]; its methods are [`Bounds`]'s of the same names on four
    /// values (masks: all bits set for true). Which axes have walls, windows or wrap is
    /// read from `b`.
    pub(super) struct Lanes<'a> {
        b: &'a Bounds,
        wlo: [__m256d; 2],
        whi: [__m256d; 2],
        alo: [__m256d; 2],
        ahi: [__m256d; 2],
    }

    impl<'a> Lanes<'a> {
        #[inline(always)]
        pub(super) unsafe fn new(b: &'a Bounds) -> Self {
            let splat = |v: [f64; 2]| v.map(|x| _mm256_set1_pd(x));
            Lanes {
                b,
                wlo: splat(b.wlo),
                whi: splat(b.whi),
                alo: splat(b.alo),
                ahi: splat(b.ahi),
            }
        }

        /// [`Bounds::velocity_once`]: [`reflect_once`](super::reflect_once)'s selects and
        /// [`outside`](super::outside).
        #[inline(always)]
        pub(super) unsafe fn velocity_once(&self, a: usize, w: __m256d) -> (__m256d, __m256d) {
            if !self.b.walls[a] {
                return (w, _mm256_setzero_pd());
            }
            let (lo, hi, two) = (self.wlo[a], self.whi[a], _mm256_set1_pd(2.0));
            let above = _mm256_sub_pd(_mm256_mul_pd(two, hi), w);
            let below = _mm256_sub_pd(_mm256_mul_pd(two, lo), w);
            let r = _mm256_blendv_pd(w, below, _mm256_cmp_pd::<_CMP_LT_OQ>(w, lo));
            let r = _mm256_blendv_pd(r, above, _mm256_cmp_pd::<_CMP_GT_OQ>(w, hi));
            let out = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_GT_OQ>(r, hi),
                _mm256_cmp_pd::<_CMP_LT_OQ>(r, lo),
            );
            (r, out)
        }

        /// [`Bounds::settled_angle`] of angle `a` where [`wrap_angle`](super::wrap_angle)
        /// needs no `fmod` (`-3 pi < x < 3 pi`), with its operations in its order, and a
        /// mask of the lanes beyond that range (whose value is not the wrapped angle). The
        /// angle as it is where it is not periodic.
        #[inline(always)]
        pub(super) unsafe fn wrap(&self, a: usize, x: __m256d) -> (__m256d, __m256d) {
            use std::f64::consts::PI;
            if !self.b.wrap[a] {
                return (x, _mm256_setzero_pd());
            }
            const TAU: f64 = 2.0 * PI;
            let (pi, tau) = (_mm256_set1_pd(PI), _mm256_set1_pd(TAU));
            let v = _mm256_add_pd(x, pi);
            let near = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GT_OQ>(v, _mm256_set1_pd(-TAU)),
                _mm256_cmp_pd::<_CMP_LT_OQ>(v, _mm256_set1_pd(2.0 * TAU)),
            );
            let r = _mm256_blendv_pd(
                v,
                _mm256_sub_pd(v, tau),
                _mm256_cmp_pd::<_CMP_GE_OQ>(v, tau),
            );
            let zero = _mm256_setzero_pd();
            let r = _mm256_blendv_pd(
                r,
                _mm256_add_pd(r, tau),
                _mm256_cmp_pd::<_CMP_LT_OQ>(r, zero),
            );
            let y = _mm256_sub_pd(r, pi);
            let y = _mm256_blendv_pd(y, _mm256_set1_pd(-PI), _mm256_cmp_pd::<_CMP_GE_OQ>(y, pi));
            let all = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
            (y, _mm256_xor_pd(near, all))
        }

        /// [`Bounds::inside_angle`].
        #[inline(always)]
        pub(super) unsafe fn inside(&self, a: usize, x: __m256d) -> __m256d {
            if !self.b.windowed[a] {
                return _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
            }
            _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(x, self.alo[a]),
                _mm256_cmp_pd::<_CMP_LT_OQ>(x, self.ahi[a]),
            )
        }

        /// [`Hermite::bounds_inside`](super::Hermite::bounds_inside) of angle `a`'s window,
        /// where it has one.
        #[inline(always)]
        pub(super) unsafe fn within(&self, c: &Bounds4, a: usize) -> __m256d {
            if !self.b.windowed[a] {
                return _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
            }
            _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(c.lo, self.alo[a]),
                _mm256_cmp_pd::<_CMP_LT_OQ>(c.hi, self.ahi[a]),
            )
        }
    }
}

/// Paths stepped together: each model evaluation of a step is one batched call for the
/// group ([`crate::model::Model::accel_batch`]). Every path keeps its own random stream
/// and its own arithmetic, so a path's result does not depend on the group it is in.
const GROUP: usize = 64;
// [`Bounds::settle_group`] marks a group's paths as the bits of one `u64`.
const _: () = assert!(GROUP <= 64);

/// The state of one group of paths.
struct Group {
    /// Global index of the group's first path.
    first: usize,
    rng: Vec<ChaCha8Rng>,
    x: Vec<[f64; 4]>,
    eta: Vec<[f64; 2]>,
    alive: Vec<bool>,
    exit_time: Vec<f64>,
    /// `(max, time)` of the knee and of the hip angle.
    kmax: Vec<Peak>,
    hmax: Vec<Peak>,
    /// `record_knee`: the knee angle at every saved time, frame-major within the group.
    knee: Vec<f32>,
    /// The first path (in index order) on which the model returned a non-finite drift.
    failed: Option<(usize, f64, [f64; 4])>,
}

pub(super) fn run_block(
    problem: &Problem,
    closed: Option<&super::ClosedLoop>,
    range: std::ops::Range<usize>,
    seed: u64,
    how: Stepping,
) -> Result<BlockOut> {
    let grid = &problem.grid;
    let model: &dyn Model = &*problem.model;
    let schedule = problem.schedule();
    let n_steps = problem.n_steps;
    let n_frames = schedule.times().len();
    let mut out = BlockOut::new(grid, n_frames);
    let two = grid.n[1] > 1;
    let substeps = how.substeps;
    let dt = problem.dt / substeps as f64;
    let bounds = Bounds {
        wrap: [
            grid.n[0] > 1 && grid.periodic[0],
            grid.n[1] > 1 && grid.periodic[1],
        ],
        walls: [grid.n[2] > 1, grid.n[3] > 1],
        wlo: [grid.lo[2], grid.lo[3]],
        whi: [grid.hi(Axis::OmegaH), grid.hi(Axis::OmegaK)],
        windowed: [!grid.periodic[0], two && !grid.periodic[1]],
        alo: [grid.lo[0], grid.lo[1]],
        ahi: [grid.hi(Axis::ThetaH), grid.hi(Axis::ThetaK)],
        two,
    };
    let noise = Noise::new(problem.telegraph.map(|(tau, _)| tau), dt, how.coarsen);
    let stepper = Step {
        scheme: how.scheme,
        dt,
        two,
        varies: model.diffusion_varies_with_velocity(),
        periodic: [grid.periodic[0], grid.periodic[1]],
        // A closed loop switches models; each could have its own `D`.
        factor: match closed {
            None => Step::constant_factor(model),
            Some(_) => None,
        },
    };
    let knee = if two { 1 } else { 0 };
    let needs_sign = stepper.needs_sign();
    let mut scratch = Scratch::new(GROUP);
    let mut draws = vec![Draws::default(); GROUP];
    let mut x1 = vec![[0.0; 4]; GROUP];
    let mut ok = [true; GROUP];
    let mut models: Vec<&dyn Model> = vec![model; GROUP];
    let mut start = range.start;
    while start < range.end {
        let n = GROUP.min(range.end - start);
        let mut g = Group {
            first: start,
            rng: Vec::with_capacity(n),
            x: Vec::with_capacity(n),
            eta: Vec::with_capacity(n),
            alive: Vec::with_capacity(n),
            exit_time: Vec::with_capacity(n),
            kmax: Vec::with_capacity(n),
            hmax: Vec::with_capacity(n),
            knee: Vec::new(),
            failed: None,
        };
        for path in start..start + n {
            let mut rng = path_rng(seed, path);
            let mut x = [0.0f64; 4];
            let (z0, z1) = normal_pair(&mut rng);
            let (z2, z3) = normal_pair(&mut rng);
            let z = [z0, z1, z2, z3];
            let eta = noise.initial(&mut rng);
            for a in 0..4 {
                if grid.n[a] > 1 {
                    x[a] = problem.initial_mean[a] + problem.initial_std[a] * z[a];
                }
            }
            x = bounds.settled(&x);
            let alive = bounds.inside(&x);
            g.rng.push(rng);
            g.x.push(x);
            g.eta.push(eta);
            g.alive.push(alive);
            g.exit_time.push(if alive { f64::NAN } else { 0.0 });
            g.kmax.push([x[knee], 0.0]);
            g.hmax.push([x[0], 0.0]);
        }
        let record = |out: &mut BlockOut, g: &mut Group, frame: usize| {
            for i in 0..n {
                if g.alive[i] {
                    out.record(grid, frame, &g.x[i]);
                }
                if how.record_knee {
                    g.knee.push(if g.alive[i] {
                        g.x[i][knee] as f32
                    } else {
                        f32::NAN
                    });
                }
            }
        };
        let mut frame = 0;
        record(&mut out, &mut g, frame);
        frame += 1;
        for k in 1..=n_steps {
            for sub in 0..substeps {
                let step = (k - 1) * substeps + sub + 1;
                if !g.alive.iter().any(|&a| a) {
                    continue;
                }
                let t0 = (step - 1) as f64 * dt;
                let t = step as f64 * dt;
                noise.draw_group(&mut g.rng, &g.alive, needs_sign, &mut draws[..n]);
                if let Some(c) = closed {
                    for i in 0..n {
                        if g.alive[i] {
                            models[i] = &*c.models[c.policy.valve_index(t0, &g.x[i], g.kmax[i][0])];
                        }
                    }
                }
                let ev = match closed {
                    None => Eval::One(model),
                    Some(_) => Eval::PerPath(&models[..n]),
                };
                stepper.advance(
                    &ev,
                    &g.x,
                    &mut g.eta,
                    &noise,
                    &draws[..n],
                    &mut x1[..n],
                    &mut ok[..n],
                    &mut scratch,
                );
                if bounds.vector_settle(how.crossing) && ok[..n].iter().all(|&o| o) {
                    bounds.settle_group(&mut g, &x1[..n], knee, [t0, t, dt], how.crossing);
                    continue;
                }
                let crossing = how.crossing.then_some((dt, t0));
                for i in 0..n {
                    if g.alive[i] && !ok[i] {
                        // Paths before this one in the group already ran to the end in
                        // a one-path-at-a-time order; keep the first in index order.
                        let path = g.first + i;
                        if g.failed.is_none_or(|f| path < f.0) {
                            g.failed = Some((path, t, g.x[i]));
                        }
                        g.alive[i] = false;
                    }
                    bounds.settle_path(&mut g, i, &x1[i], knee, t, crossing);
                }
            }
            if schedule.saves(k) {
                record(&mut out, &mut g, frame);
                frame += 1;
            }
        }
        if let Some((path, t, state)) = g.failed {
            return Err(FpError::NonFinitePath { path, t, state });
        }
        for i in 0..n {
            out.func.theta_k_max.push(g.kmax[i][0]);
            out.func.t_theta_k_max.push(g.kmax[i][1]);
            out.func.theta_h_max.push(g.hmax[i][0]);
            out.func.t_theta_h_max.push(g.hmax[i][1]);
            out.func.exit_time.push(g.exit_time[i]);
        }
        if how.record_knee {
            // Frame-major within the group; the result is path-major.
            for i in 0..n {
                for f in 0..n_frames {
                    out.func.knee_frames.push(g.knee[f * n + i]);
                }
            }
        }
        start += n;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{Bounds, Group, Hermite, Peak};
    use rand_chacha::ChaCha8Rng;
    use rand_core::{RngCore, SeedableRng};
    use std::f64::consts::PI;

    /// One mirror image of `w` at the wall it is beyond (`Ok`), or `w` itself when it is
    /// inside `[lo, hi]` (`Err`).
    fn mirror(w: f64, lo: f64, hi: f64) -> Result<f64, f64> {
        match (w > hi, w < lo) {
            (true, _) => Ok(2.0 * hi - w),
            (_, true) => Ok(2.0 * lo - w),
            _ => Err(w),
        }
    }

    /// The definition of the velocity walls: up to eight mirror images, stopping at the
    /// first inside `[lo, hi]`, then a clamp.
    fn reflect_loop(w: f64, lo: f64, hi: f64) -> f64 {
        match (0..8).try_fold(w, |w, _| mirror(w, lo, hi)) {
            Ok(w) => w.clamp(lo, hi),
            Err(inside) => inside,
        }
    }

    /// Uniform in `[a, b)` from a 64-bit word.
    fn uniform(rng: &mut ChaCha8Rng, a: f64, b: f64) -> f64 {
        a + (b - a) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Walls at `[lo, hi]` on the hip velocity, nothing else.
    fn walled(lo: f64, hi: f64) -> Bounds {
        Bounds {
            wrap: [false; 2],
            walls: [true, false],
            wlo: [lo, 0.0],
            whi: [hi, 0.0],
            windowed: [false; 2],
            alo: [0.0; 2],
            ahi: [0.0; 2],
            two: false,
        }
    }

    #[test]
    fn walls_reflect_as_the_loop_of_mirror_images() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (lo, hi) = (-2.0, 3.0);
        let b = walled(lo, hi);
        let reflect = |w: f64| b.settled_velocity(0, w);
        let mut far = 0;
        for k in 0..20_000 {
            // Inside, one image away, several images away, past eight images.
            let span = [4.0, 12.0, 40.0, 200.0][k % 4];
            let w = uniform(&mut rng, lo - span, hi + span);
            // The first image is outside too: a second is needed.
            far += usize::from(mirror(w, lo, hi).is_ok_and(|f| !(lo..=hi).contains(&f)));
            assert_eq!(
                reflect(w).to_bits(),
                reflect_loop(w, lo, hi).to_bits(),
                "{w}"
            );
        }
        assert!(far > 1000, "{far} draws needed a second image");
        for w in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, lo, hi] {
            assert_eq!(
                reflect(w).to_bits(),
                reflect_loop(w, lo, hi).to_bits(),
                "{w}"
            );
        }
    }

    /// The group's end of step (selects, the crossing decided by the interpolants'
    /// bounds where they suffice) equals the path-by-path one bitwise: states, exits,
    /// exit times and both maxima, on one and two degrees of freedom, windowed and
    /// periodic angles (states across the seam and beyond a turn among them), with and
    /// without the crossing correction, and on groups whose
    /// length is a multiple of four and not (the four-lane pass on windowed angles and
    /// the scalar rest). The draws cover paths that stay, leave with the end outside,
    /// leave inside the step only, bounce off a wall once and several times, set new
    /// maxima at the end and inside the step, are already dead, or hold NaN.
    #[test]
    fn group_end_of_step_is_the_path_by_path_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut exits = [0usize; 2];
        let mut interior = 0;
        let mut plain_exits = 0;
        let mut seam = 0;
        for case in 0..12 {
            let two = case % 2 == 0;
            let periodic = case % 3 == 2;
            // Cases 0-5 and 6-11 each take every pair of `two` and `periodic`.
            let crossing = case < 6;
            // Not a multiple of four: the four-lane pass leaves the last paths.
            let n = if case % 4 == 1 { 63 } else { 64 };
            let b = Bounds {
                wrap: [periodic, two && periodic],
                walls: [true, two],
                wlo: [-4.0, -3.0],
                whi: [4.0, 3.5],
                windowed: [!periodic, two && !periodic],
                alo: [-0.6, -0.2],
                ahi: [0.9, 1.1],
                two,
            };
            let knee = usize::from(two);
            // As the kernel forms them: `t` is not always `t0 + dt` in the last bit.
            let (dt, step) = (0.05 / 3.0, 25 + case);
            let (t0, t) = ((step - 1) as f64 * dt, step as f64 * dt);
            let mut g = Group {
                first: 0,
                rng: Vec::new(),
                x: Vec::new(),
                eta: Vec::new(),
                alive: Vec::new(),
                exit_time: Vec::new(),
                kmax: Vec::new(),
                hmax: Vec::new(),
                knee: Vec::new(),
                failed: None,
            };
            let mut x1 = Vec::new();
            for i in 0..n {
                let mut x0 = [0.0; 4];
                for a in 0..2 {
                    x0[a] = uniform(&mut rng, b.alo[a] + 0.05, b.ahi[a] - 0.05);
                    x0[2 + a] = uniform(&mut rng, b.wlo[a], b.whi[a]);
                }
                if !two {
                    (x0[1], x0[3]) = (0.0, 0.0);
                }
                // Mostly small steps; a few large enough to leave or to bounce twice.
                let kick = [0.05, 0.3, 2.0, 25.0][i % 4];
                let mut e = x0;
                for a in 0..if two { 2 } else { 1 } {
                    e[2 + a] += uniform(&mut rng, -kick, kick) * 3.0;
                    e[a] += dt * 0.5 * (x0[2 + a] + e[2 + a]) + uniform(&mut rng, -0.02, 0.02);
                }
                if i == 7 {
                    e[2] = f64::NAN;
                }
                if i % 8 == 3 {
                    // Over a window's edge and back within the step: out only inside it.
                    let a = (i / 8) % 2 * knee;
                    x0[a] = b.ahi[a] - 0.004;
                    (x0[2 + a], e[2 + a], e[a]) = (3.0, -3.0, x0[a] - 0.001);
                }
                if periodic && i % 8 == 6 {
                    // Across the seam at pi (wrapped to near -pi), or far beyond a turn
                    // (`rem_euclid`, the path-by-path pass).
                    let a = (i / 8) % 2 * knee;
                    let far = i % 16 == 14;
                    x0[a] = PI - 0.01;
                    (x0[2 + a], e[2 + a]) = (1.5, 1.5);
                    e[a] = if far { 10.0 } else { PI + 0.015 };
                    seam += 1;
                }
                x1.push(e);
                g.x.push(x0);
                g.alive.push(i % 9 != 4);
                g.exit_time.push(if i % 9 == 4 { 0.1 } else { f64::NAN });
                let mut m = |v: f64| v + uniform(&mut rng, -0.03, 0.01);
                g.kmax.push([m(x0[knee]), 0.2]);
                g.hmax
                    .push([if two { m(x0[0]) } else { g.kmax[i][0] }, 0.2]);
                if i % 16 == 5 {
                    // A maximum the step's end only equals: not raised, its time kept.
                    let e = x1[i];
                    (g.kmax[i], g.hmax[i]) = ([e[knee], 0.2], [e[0], 0.2]);
                }
            }
            let mut want = Group {
                x: g.x.clone(),
                alive: g.alive.clone(),
                exit_time: g.exit_time.clone(),
                kmax: g.kmax.clone(),
                hmax: g.hmax.clone(),
                rng: Vec::new(),
                eta: Vec::new(),
                knee: Vec::new(),
                first: 0,
                failed: None,
            };
            for (i, e) in x1.iter().enumerate() {
                b.settle_path(&mut want, i, e, knee, t, crossing.then_some((dt, t0)));
            }
            b.settle_group(&mut g, &x1, knee, [t0, t, dt], crossing);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for i in 0..n {
                assert_eq!(bits(&g.x[i]), bits(&want.x[i]), "case {case} path {i}");
                assert_eq!(g.alive[i], want.alive[i], "case {case} path {i}");
                assert_eq!(g.exit_time[i].to_bits(), want.exit_time[i].to_bits());
                let pair = |p: Peak| [p[0].to_bits(), p[1].to_bits()];
                assert_eq!(pair(g.kmax[i]), pair(want.kmax[i]), "case {case} path {i}");
                assert_eq!(pair(g.hmax[i]), pair(want.hmax[i]), "case {case} path {i}");
                if g.alive[i] != (i % 9 != 4) {
                    // Left with the end state inside: crossed within the step only.
                    let inside_step = b.inside(&want.x[i]);
                    exits[usize::from(inside_step)] += 1;
                    plain_exits += usize::from(!crossing);
                }
                interior += usize::from(want.kmax[i][1] > t0 && want.kmax[i][1] < t);
            }
        }
        assert!(
            exits[0] > 20 && exits[1] > 20 && interior > 20 && plain_exits > 10 && seam > 10,
            "exits at the end {}, inside a step {}, interior maxima {interior}, \
             without the correction {plain_exits}",
            exits[0],
            exits[1]
        );
    }

    /// The interpolant of a parabola is the parabola: its interior maximum and the
    /// first crossing of a level below it are exact.
    #[test]
    fn hermite_of_a_parabola_is_exact() {
        // theta(t) = 0.3 t - 0.5 t^2 on [0, 0.5]: max 0.045 at t = 0.3.
        let (h, f, df) = (0.5, |t: f64| 0.3 * t - 0.5 * t * t, |t: f64| 0.3 - t);
        let c = Hermite::new(f(0.0), f(h), h * df(0.0), h * df(h));
        assert!(c.hi >= 0.045 && c.lo <= 0.0);
        let (v, s) = c.max_above(f64::NEG_INFINITY).unwrap();
        assert!(
            (v - 0.045).abs() < 1e-15 && (s * h - 0.3).abs() < 1e-12,
            "{v} {s}"
        );
        let s = c.first_exit(-1.0, 0.04).unwrap();
        let t = 0.3 - (0.045f64 - 0.04).sqrt() * 2f64.sqrt();
        assert!((s * h - t).abs() < 1e-6, "{} vs {t}", s * h);
        assert!(c.first_exit(-1.0, 0.05).is_none());
        assert!(!c.monotone);
    }

    /// The monotonicity test: a chord-aligned step is monotone (no interior maximum);
    /// slopes that overshoot (Fritsch–Carlson circle left) or change sign are not, and
    /// then the interior maximum is found.
    #[test]
    fn monotone_steps_have_no_interior_maximum() {
        let line = Hermite::new(0.0, 1.0, 1.0, 1.0);
        assert!(line.monotone && line.max_above(f64::NEG_INFINITY).is_none());
        let down = Hermite::new(1.0, 0.0, -2.0, -0.5);
        assert!(down.monotone);
        let over = Hermite::new(0.0, 1.0, 4.0, 0.0);
        assert!(!over.monotone);
        let (v, s) = over.max_above(1.0).unwrap();
        assert!(v > 1.0 && s > 0.0 && s < 1.0, "{v} {s}");
    }
}
