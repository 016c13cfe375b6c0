//! The one-step maps of the Monte Carlo, for the SDE
//! `d theta = omega dt`, `d omega = a(x) dt + L(x) dW` (`L L^T = 2 D`, velocity block),
//! or with coloured noise `d omega = (a(x) + L(x) eta) dt`, `eta` an Ornstein–Uhlenbeck
//! process advanced exactly (see [`Noise`]).
//!
//! * **`em`** — Euler–Maruyama: `theta += omega h`, `omega += a h + L dW`.
//!   Weak order 1.
//! * **`weak2`** — Platen's explicit (derivative-free) weak order-2 scheme (Kloeden &
//!   Platen 1992, eq. 15.1.3), with Gaussian increments `dW = sqrt(h) z`, written out
//!   below. Weak order 2 for drift and diffusion with bounded derivatives up to order 6
//!   (Kloeden & Platen, Theorem 14.5.2); the reflecting velocity walls and absorbing
//!   windows are applied after the step, as for `em`.
//!
//! ```text
//! Y     = x + F(x) h + L(x) dW,          F = (omega, a)
//! x+    = x + (F(x) + F(Y)) h / 2
//!       + 1/4 sum_j [ (b_j(R+_j) + b_j(R-_j) + 2 b_j) dW_j
//!                     + sum_{r != j} (b_j(U+_r) + b_j(U-_r) - 2 b_j) dW_j ]
//!       + 1/4 sum_j [ (b_j(R+_j) - b_j(R-_j)) (dW_j^2 - h)
//!                     + sum_{r != j} (b_j(U+_r) - b_j(U-_r)) (dW_j dW_r + V_rj) ] / sqrt(h)
//! R+-_j = x + F(x) h +- b_j sqrt(h),     U+-_r = x +- b_r sqrt(h)
//! ```
//!
//! `b_j` are the columns of `L`, `V_12 = -V_21 = +-h` with probability 1/2. When `D` does
//! not depend on the velocities (every built-in model; `table` and `mlp` models may)
//! the `R` differences and the `U` terms vanish identically and the scheme is the
//! stochastic Heun step `x+ = x + (F(x) + F(Y)) h / 2 + (L(x) + L(x + F h)) dW / 2`: two
//! drift and two diffusion evaluations per step. Coloured noise: the trapezoidal (Heun)
//! step of `x` with `eta` at both ends of the step,
//! `x+ = x + (F(x, eta_n) + F(x + F(x, eta_n) h, eta_{n+1})) h / 2` (the forcing is
//! continuous in time, so the step is second order for the OU-driven system).
//!
//! References: P. E. Kloeden, E. Platen, *Numerical Solution of Stochastic Differential
//! Equations*, Springer 1992, §14.2 and §15.1; E. Platen, "An introduction to numerical
//! methods for stochastic differential equations", Acta Numerica 8 (1999) 197–246.

use rand_chacha::ChaCha8Rng;
use rand_core::RngCore;

use crate::model::{Model, VelDiffusion};

use super::streams::{normal_pair, normal_pairs};
use super::McScheme;

/// The random input of one step (`repr(C)`: three consecutive doubles, which the
/// four-lane step reads as such).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C)]
pub(super) struct Draws {
    /// White noise: standard normals of the step's Brownian increments (`dW = sqrt(h) n`).
    /// Coloured noise: the innovations of `eta` over the step.
    n: [f64; 2],
    /// `V_12 / h` of the weak2 scheme (`+-1`), when it is needed.
    sign: f64,
}

/// The noise source: white, or the Ornstein–Uhlenbeck force of correlation time `tau_c`,
/// `d eta = -eta / tau_c dt + dW / tau_c`, stationary covariance `I / (2 tau_c)`, advanced
/// exactly: `eta <- rho eta + e`, `rho = exp(-h / tau_c)`, `e` Gaussian of variance
/// `(1 - rho^2) / (2 tau_c)`.
pub(super) struct Noise {
    /// `(rho over the step, stationary std, rho of one fine draw, innovation std of one
    /// fine draw)`.
    ou: Option<(f64, f64, f64, f64)>,
    coarsen: usize,
}

impl Noise {
    /// The noise of a step `h` that consumes `coarsen` fine draws (`h / coarsen` each).
    pub(super) fn new(tau: Option<f64>, h: f64, coarsen: usize) -> Self {
        let ou = tau.map(|tau| {
            let var = 0.5 / tau;
            let rf = (-(h / coarsen as f64) / tau).exp();
            (
                (-h / tau).exp(),
                var.sqrt(),
                rf,
                (var * (1.0 - rf * rf)).sqrt(),
            )
        });
        Noise { ou, coarsen }
    }

    /// The stationary start of `eta` (zero for white noise; no draws then).
    pub(super) fn initial(&self, rng: &mut ChaCha8Rng) -> [f64; 2] {
        match self.ou {
            Some((_, s0, _, _)) => {
                let (e0, e1) = normal_pair(rng);
                [s0 * e0, s0 * e1]
            }
            None => [0.0; 2],
        }
    }

    /// The draws of one step: per fine draw one normal pair (and one sign word when
    /// `sign`), combined so the step's increment is the sum of the fine ones.
    #[inline(always)]
    pub(super) fn draw(&self, rng: &mut ChaCha8Rng, sign: bool) -> Draws {
        if self.plain(sign) {
            let (a, b) = normal_pair(rng);
            return Draws {
                n: [a, b],
                sign: 1.0,
            };
        }
        let mut n = [0.0; 2];
        let mut s = 1.0;
        for i in 0..self.coarsen {
            let (a, b) = normal_pair(rng);
            if sign {
                let w = rng.next_u64();
                if i == 0 && w & 1 == 1 {
                    s = -1.0;
                }
            }
            match self.ou {
                None => {
                    n[0] += a;
                    n[1] += b;
                }
                Some((_, _, rf, sf)) => {
                    n[0] = rf * n[0] + sf * a;
                    n[1] = rf * n[1] + sf * b;
                }
            }
        }
        if self.ou.is_none() && self.coarsen > 1 {
            let r = 1.0 / (self.coarsen as f64).sqrt();
            n = [n[0] * r, n[1] * r];
        }
        Draws { n, sign: s }
    }

    /// Whether a step's draws are one normal pair: white noise, one fine draw, no sign.
    #[inline(always)]
    fn plain(&self, sign: bool) -> bool {
        self.coarsen == 1 && !sign && self.ou.is_none()
    }

    /// [`Noise::draw`] for every path `i` of a group with `alive[i]`, into `out[i]`: the
    /// same draws, made for the whole group at once where they are one normal pair
    /// ([`normal_pairs`]).
    pub(super) fn draw_group(
        &self,
        rngs: &mut [ChaCha8Rng],
        alive: &[bool],
        sign: bool,
        out: &mut [Draws],
    ) {
        if self.plain(sign) {
            normal_pairs(rngs, alive, |i, a, b| {
                out[i] = Draws {
                    n: [a, b],
                    sign: 1.0,
                }
            });
        } else {
            for (i, rng) in rngs.iter_mut().enumerate() {
                if alive[i] {
                    out[i] = self.draw(rng, sign);
                }
            }
        }
    }
}

/// Cholesky factor `(l11, l21, l22)` of `2 D`.
#[inline]
fn chol(d: VelDiffusion) -> [f64; 3] {
    let l11 = (2.0 * d.d33).max(0.0).sqrt();
    let l21 = if l11 > 0.0 { 2.0 * d.d34 / l11 } else { 0.0 };
    let l22 = (2.0 * d.d44 - l21 * l21).max(0.0).sqrt();
    [l11, l21, l22]
}

/// [`chol`] of every `d` into `out`: four states at a time in AVX registers where AVX2 is
/// compiled in, the rest one by one. The same IEEE operations in the same order (`max`
/// with zero as `vmaxpd`, which is how `f64::max` with zero compiles; the division for
/// `l11 = 0` computed and then replaced by 0), so the same bits as [`chol`]: the two
/// square roots and the division of each factor are throughput-bound, and four lanes
/// take about the time of one. Four states' entries are twelve consecutive doubles in
/// and out, moved as three vector loads and stores and transposed in registers
/// ([`crate::lanes`]).
fn chol_all(d: &[VelDiffusion], out: &mut [[f64; 3]]) {
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    let done = 0;
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let done = {
        use std::arch::x86_64::*;
        let n4 = d.len().min(out.len()) / 4 * 4;
        for (d, o) in d[..n4].chunks_exact(4).zip(out[..n4].chunks_exact_mut(4)) {
            // SAFETY: AVX2 is compiled in (the `cfg` above). `VelDiffusion` is `repr(C)`,
            // three doubles, so the four states of `d` are twelve consecutive doubles,
            // read as three four-double vectors; `o` is four `[f64; 3]`, twelve
            // consecutive doubles written the same way.
            unsafe {
                let [d33, d34, d44] = crate::lanes::load3x4(d.as_ptr() as *const f64);
                let (two, zero) = (_mm256_set1_pd(2.0), _mm256_setzero_pd());
                let l11 = _mm256_sqrt_pd(_mm256_max_pd(_mm256_mul_pd(two, d33), zero));
                let q = _mm256_div_pd(_mm256_mul_pd(two, d34), l11);
                let l21 = _mm256_and_pd(q, _mm256_cmp_pd::<_CMP_GT_OQ>(l11, zero));
                let l22 = _mm256_sqrt_pd(_mm256_max_pd(
                    _mm256_sub_pd(_mm256_mul_pd(two, d44), _mm256_mul_pd(l21, l21)),
                    zero,
                ));
                crate::lanes::store3x4(o.as_mut_ptr() as *mut f64, [l11, l21, l22]);
            }
        }
        n4
    };
    for (o, d) in out[done..].iter_mut().zip(&d[done..]) {
        *o = chol(*d);
    }
}

/// The model a group of paths is stepped with: one for the open loop, one per path for
/// the closed loop (the setting the policy chose for that path at the step's start).
pub(super) enum Eval<'a> {
    One(&'a dyn Model),
    PerPath(&'a [&'a dyn Model]),
}

impl Eval<'_> {
    fn accel(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        match self {
            Eval::One(m) => m.accel_batch(xs, out),
            Eval::PerPath(ms) => {
                for ((o, x), m) in out.iter_mut().zip(xs).zip(ms.iter()) {
                    *o = m.accel(*x);
                }
            }
        }
    }

    /// The drift into `a` and `D` into `d`, both at `xs` (one state per path).
    fn accel_diffusion(&self, xs: &[[f64; 4]], a: &mut [[f64; 2]], d: &mut [VelDiffusion]) {
        match self {
            Eval::One(m) => m.accel_diffusion_batch(xs, a, d),
            Eval::PerPath(_) => {
                self.accel(xs, a);
                self.diffusion(xs, 1, d);
            }
        }
    }

    /// `D` at `xs`, which hold `per` consecutive states of each path.
    fn diffusion(&self, xs: &[[f64; 4]], per: usize, out: &mut [VelDiffusion]) {
        match self {
            Eval::One(m) => m.diffusion_batch(xs, out),
            Eval::PerPath(ms) => {
                for (k, (o, x)) in out.iter_mut().zip(xs).enumerate() {
                    *o = ms[k / per].diffusion(*x);
                }
            }
        }
    }
}

/// Support states of a weak2 step per path, at most (two noises: `R+-_1`, `R+-_2`,
/// `U+-_1`, `U+-_2`).
const SUPPORT: usize = 8;

/// Scratch arrays of one group's step (one entry per path of the group), allocated once
/// per block.
pub(super) struct Scratch {
    /// The states a model is evaluated at (wrapped copies; [`SUPPORT`] per path for the
    /// support states of the weak2 scheme).
    at: Vec<[f64; 4]>,
    /// Weak2 with a velocity-dependent `D`: its support states, [`SUPPORT`] per path
    /// (`R+-_j`, then `U+-_r`), and the Cholesky factors there.
    support: Vec<[f64; 4]>,
    ls: Vec<[f64; 3]>,
    a0: Vec<[f64; 2]>,
    a1: Vec<[f64; 2]>,
    l0: Vec<[f64; 3]>,
    l1: Vec<[f64; 3]>,
    d: Vec<VelDiffusion>,
    /// The drift-only predictor `x + F(x) h`, and the full predictor `Y` / `x_bar`.
    drift: Vec<[f64; 4]>,
    pred: Vec<[f64; 4]>,
    /// The noise part of the weak2 update.
    noise: Vec<[f64; 2]>,
    /// The Brownian increments `dW` of the step, and the velocities of `Y`.
    dw: Vec<[f64; 2]>,
    yv: Vec<[f64; 2]>,
}

impl Scratch {
    pub(super) fn new(n: usize) -> Self {
        Scratch {
            at: vec![[0.0; 4]; SUPPORT * n],
            support: vec![[0.0; 4]; SUPPORT * n],
            ls: vec![[0.0; 3]; SUPPORT * n],
            a0: vec![[0.0; 2]; n],
            a1: vec![[0.0; 2]; n],
            l0: vec![[0.0; 3]; n],
            l1: vec![[0.0; 3]; n],
            d: vec![VelDiffusion::default(); SUPPORT * n],
            drift: vec![[0.0; 4]; n],
            pred: vec![[0.0; 4]; n],
            noise: vec![[0.0; 2]; n],
            dw: vec![[0.0; 2]; n],
            yv: vec![[0.0; 2]; n],
        }
    }
}

/// The noise columns `b_1 = (l11, l21)`, `b_2 = (0, l22)` (velocity components) of a
/// Cholesky factor.
#[inline]
fn cols(l: [f64; 3]) -> [[f64; 2]; 2] {
    [[l[0], l[1]], [0.0, l[2]]]
}

/// The Euler–Maruyama step with white noise for a group, `y = x + (v, a) h + sqrt(h) L n`,
/// with path `i`'s factor `l(i)` (generic, so a constant factor is a register).
#[inline(always)]
fn em_white(
    x: &[[f64; 4]],
    a: &[[f64; 2]],
    dr: &[Draws],
    h: f64,
    two: bool,
    l: impl Fn(usize) -> [f64; 3],
    out: &mut [[f64; 4]],
) {
    let sq = h.sqrt();
    for (i, ((xi, a), d)) in x.iter().zip(a).zip(dr).enumerate() {
        let ([l11, l21, l22], [n1, n2]) = (l(i), d.n);
        let (f1, f2) = (sq * l11 * n1, sq * (l21 * n1 + l22 * n2));
        let mut y = *xi;
        y[0] += xi[2] * h;
        y[2] += a[0] * h + f1;
        if two {
            y[1] += xi[3] * h;
            y[3] += a[1] * h + f2;
        }
        out[i] = y;
    }
}

/// [`em_white`] with one factor `f` for every path: four paths at a time in AVX
/// registers where AVX2 is compiled in, the rest by [`em_white`]. Each lane does
/// [`em_white`]'s IEEE operations in its order (`sqrt(h) l11` formed once, as the
/// scalar loop hoists it), so the same bits. States, drifts and draws are moved by
/// register transposes ([`crate::lanes`]).
#[inline(always)]
fn em_white_one(
    x: &[[f64; 4]],
    a: &[[f64; 2]],
    dr: &[Draws],
    h: f64,
    two: bool,
    f: [f64; 3],
    out: &mut [[f64; 4]],
) {
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    let done = 0;
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let done = {
        use crate::lanes::{load2x4, load3x4, load4x4, store4x4};
        use std::arch::x86_64::*;
        let n4 = x.len().min(a.len()).min(dr.len()).min(out.len()) / 4 * 4;
        let sq = h.sqrt();
        // SAFETY: AVX2 is compiled in (the `cfg` above); paths `i..i + 4` are within
        // every slice (`n4`): four states are sixteen consecutive doubles, four drifts
        // eight, four `Draws` (`repr(C)`) twelve.
        unsafe {
            let (hv, sqv) = (_mm256_set1_pd(h), _mm256_set1_pd(sq));
            let (s11, l21, l22) = (
                _mm256_set1_pd(sq * f[0]),
                _mm256_set1_pd(f[1]),
                _mm256_set1_pd(f[2]),
            );
            for i in (0..n4).step_by(4) {
                let [x0, x1, x2, x3] = load4x4(x.as_ptr().add(i) as *const f64);
                let [a0, a1] = load2x4(a.as_ptr().add(i) as *const f64);
                let [n1, n2, _] = load3x4(dr.as_ptr().add(i) as *const f64);
                let f1 = _mm256_mul_pd(s11, n1);
                let y0 = _mm256_add_pd(x0, _mm256_mul_pd(x2, hv));
                let y2 = _mm256_add_pd(x2, _mm256_add_pd(_mm256_mul_pd(a0, hv), f1));
                let (y1, y3) = if two {
                    let f2 = _mm256_mul_pd(
                        sqv,
                        _mm256_add_pd(_mm256_mul_pd(l21, n1), _mm256_mul_pd(l22, n2)),
                    );
                    (
                        _mm256_add_pd(x1, _mm256_mul_pd(x3, hv)),
                        _mm256_add_pd(x3, _mm256_add_pd(_mm256_mul_pd(a1, hv), f2)),
                    )
                } else {
                    (x1, x3)
                };
                store4x4(out.as_mut_ptr().add(i) as *mut f64, [y0, y1, y2, y3]);
            }
        }
        n4
    };
    let (x, a, dr) = (&x[done..], &a[done..], &dr[done..]);
    em_white(x, a, dr, h, two, |_| f, &mut out[done..]);
}

/// One step of the chosen scheme, for a group of paths at once: every model evaluation
/// of the step is one batched call for the whole group ([`Model::accel_batch`]), and
/// each path's arithmetic is exactly that of the one-path map written out in the module
/// documentation.
pub(super) struct Step {
    pub(super) scheme: McScheme,
    pub(super) dt: f64,
    /// Two degrees of freedom (otherwise the knee components stay zero).
    pub(super) two: bool,
    /// `D` depends on the velocities (the full weak2 scheme).
    pub(super) varies: bool,
    pub(super) periodic: [bool; 2],
    /// The Cholesky factor of `2 D` when `D` is constant (factored once).
    pub(super) factor: Option<[f64; 3]>,
}

impl Step {
    /// The weak2 scheme with velocity-dependent `D` and two noises needs `V_12`.
    pub(super) fn needs_sign(&self) -> bool {
        self.scheme == McScheme::Weak2 && self.varies && self.two
    }

    /// The constant factor of `model`'s `D`, when it has one.
    pub(super) fn constant_factor(model: &dyn Model) -> Option<[f64; 3]> {
        model.constant_diffusion().map(chol)
    }

    /// Whether an angle is periodic: otherwise a state is evaluated where it is, not
    /// copied first by [`wrap_into`](Self::wrap_into).
    fn wraps(&self) -> bool {
        self.periodic[0] || self.periodic[1]
    }

    /// `at[i]` = `ys[i]` with the periodic angles wrapped (the state a model sees).
    fn wrap_into(&self, ys: &[[f64; 4]], at: &mut [[f64; 4]]) {
        for (a, y) in at.iter_mut().zip(ys) {
            *a = *y;
            for k in 0..2 {
                if self.periodic[k] {
                    a[k] = crate::grid::wrap_angle(a[k]);
                }
            }
        }
    }

    /// The drift at `ys` (wrapped first when `wrap`) into `out`; `ok[i]` cleared where
    /// it is not finite.
    fn accel(
        &self,
        ev: &Eval,
        ys: &[[f64; 4]],
        wrap: bool,
        at: &mut [[f64; 4]],
        out: &mut [[f64; 2]],
        ok: &mut [bool],
    ) {
        if wrap && self.wraps() {
            let at = &mut at[..ys.len()];
            self.wrap_into(ys, at);
            ev.accel(at, out);
        } else {
            ev.accel(ys, out);
        }
        Self::check_finite(out, ok);
    }

    /// `ok[i]` cleared where the drift `a[i]` is not finite.
    fn check_finite(a: &[[f64; 2]], ok: &mut [bool]) {
        for (o, a) in ok.iter_mut().zip(a) {
            *o &= a[0].is_finite() && a[1].is_finite();
        }
    }

    /// The Cholesky factor of `2 D` at `ys` (wrapped first when `wrap`) into `out`.
    fn chol(
        &self,
        ev: &Eval,
        ys: &[[f64; 4]],
        wrap: bool,
        at: &mut [[f64; 4]],
        d: &mut [VelDiffusion],
        out: &mut [[f64; 3]],
    ) {
        self.chol_per(ev, ys, 1, wrap, at, d, out);
    }

    /// [`chol`](Self::chol) at `ys` holding `per` consecutive states of each path.
    #[allow(clippy::too_many_arguments)]
    fn chol_per(
        &self,
        ev: &Eval,
        ys: &[[f64; 4]],
        per: usize,
        wrap: bool,
        at: &mut [[f64; 4]],
        d: &mut [VelDiffusion],
        out: &mut [[f64; 3]],
    ) {
        if let Some(f) = self.factor {
            out.fill(f);
            return;
        }
        let d = &mut d[..ys.len()];
        if wrap && self.wraps() {
            let at = &mut at[..ys.len()];
            self.wrap_into(ys, at);
            ev.diffusion(at, per, d);
        } else {
            ev.diffusion(ys, per, d);
        }
        chol_all(d, out);
    }

    /// The noise terms of Platen's scheme for a velocity-dependent `D`, into `w.noise`:
    /// eight more diffusion evaluations per path and step (at `R+-_j` for each column
    /// `j`, at `U+-_r` for each pair `r != j`), in one batched call for the group. It
    /// holds a path's states side by side (`R+-_1, R+-_2` around the drift predictor,
    /// then `U+-_1, U+-_2` around `x`): each four share their angles, which a tabulated
    /// model evaluates once ([`crate::model::tabulated`]).
    fn platen_noise(&self, ev: &Eval, x: &[[f64; 4]], dr: &[Draws], w: &mut Scratch) {
        if self.two {
            self.platen_noise_of::<2>(ev, x, dr, w)
        } else {
            self.platen_noise_of::<1>(ev, x, dr, w)
        }
    }

    /// [`platen_noise`](Self::platen_noise) for `NJ` noises (a constant, so that the
    /// loops over the noises are written out by the compiler).
    fn platen_noise_of<const NJ: usize>(
        &self,
        ev: &Eval,
        x: &[[f64; 4]],
        dr: &[Draws],
        w: &mut Scratch,
    ) {
        let n = x.len();
        let h = self.dt;
        let sq = h.sqrt();
        let shift = |s: [f64; 4], v: [f64; 2], c: f64| {
            [s[0], s[1], s[2] + c * v[0] * sq, s[3] + c * v[1] * sq]
        };
        let Scratch {
            at,
            l0,
            d,
            drift,
            noise,
            dw,
            support,
            ls,
            ..
        } = w;
        // Path `i`'s states from `per i`: `R+-_j` at `2 j` (plus) and `+ 1` (minus), then,
        // with more than one noise, `U+-_r` at `u0 + 2 r` and `+ 1`, the shift along
        // column `r`: `2 NJ` states `R` and `2 NJ` or no states `U`.
        let u0 = 2 * NJ;
        let per = if NJ > 1 { 2 * u0 } else { u0 };
        debug_assert!(per <= SUPPORT);
        for (i, ((s, l), xi)) in drift[..n].iter().zip(&l0[..n]).zip(x).enumerate() {
            let b = cols(*l);
            let st = &mut support[per * i..per * (i + 1)];
            for j in 0..NJ {
                st[2 * j] = shift(*s, b[j], 1.0);
                st[2 * j + 1] = shift(*s, b[j], -1.0);
            }
            if NJ > 1 {
                for r in 0..NJ {
                    st[u0 + 2 * r] = shift(*xi, b[r], 1.0);
                    st[u0 + 2 * r + 1] = shift(*xi, b[r], -1.0);
                }
            }
        }
        self.chol_per(
            ev,
            &support[..per * n],
            per,
            true,
            at,
            d,
            &mut ls[..per * n],
        );
        for i in 0..n {
            let (b, dw) = (cols(l0[i]), dw[i]);
            let out = &mut noise[i];
            *out = [0.0; 2];
            for j in 0..NJ {
                // The pair `R+-_j`, then the pairs `U+-_r`, `r != j`.
                let (p, m) = (
                    cols(ls[per * i + 2 * j])[j],
                    cols(ls[per * i + 2 * j + 1])[j],
                );
                for c in 0..2 {
                    out[c] += 0.25 * (p[c] + m[c] + 2.0 * b[j][c]) * dw[j]
                        + 0.25 * (p[c] - m[c]) * (dw[j] * dw[j] - h) / sq;
                }
                for r in (0..NJ).filter(|&r| r != j) {
                    let (p, m) = (
                        cols(ls[per * i + u0 + 2 * r])[j],
                        cols(ls[per * i + u0 + 2 * r + 1])[j],
                    );
                    let v12 = dr[i].sign * h;
                    let v = if r < j { v12 } else { -v12 };
                    for c in 0..2 {
                        out[c] += 0.25 * (p[c] + m[c] - 2.0 * b[j][c]) * dw[j]
                            + 0.25 * (p[c] - m[c]) * (dw[j] * dw[r] + v) / sq;
                    }
                }
            }
        }
    }

    /// Advance the group `x` by one step into `out` (`eta` too, for coloured noise).
    /// `ok[i]` is cleared where the model returned a non-finite drift for path `i`.
    /// Every path of the group is stepped; the caller keeps the results of the paths
    /// still in the domain.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn advance(
        &self,
        ev: &Eval,
        x: &[[f64; 4]],
        eta: &mut [[f64; 2]],
        noise: &Noise,
        dr: &[Draws],
        out: &mut [[f64; 4]],
        ok: &mut [bool],
        w: &mut Scratch,
    ) {
        let n = x.len();
        let h = self.dt;
        ok.fill(true);
        let two = self.two;
        match (self.scheme, noise.ou) {
            (McScheme::EulerMaruyama, None) => {
                // `x` is already wrapped: no wrapping on this hot path.
                self.accel(ev, x, false, &mut w.at, &mut w.a0[..n], ok);
                let a = &w.a0[..n];
                match self.factor {
                    // A constant factor is read as it is, not copied per path.
                    Some(f) => em_white_one(x, a, dr, h, two, f, out),
                    None => {
                        self.chol(ev, x, false, &mut w.at, &mut w.d[..n], &mut w.l0[..n]);
                        let l0 = &w.l0;
                        em_white(x, a, dr, h, two, |i| l0[i], out)
                    }
                }
            }
            (McScheme::EulerMaruyama, Some((rho, ..))) => {
                self.accel(ev, x, true, &mut w.at, &mut w.a0[..n], ok);
                self.chol(ev, x, false, &mut w.at, &mut w.d[..n], &mut w.l0[..n]);
                for i in 0..n {
                    let (a, [l11, l21, l22], e) = (w.a0[i], w.l0[i], eta[i]);
                    let f = (h * l11 * e[0], h * (l21 * e[0] + l22 * e[1]));
                    eta[i] = [rho * e[0] + dr[i].n[0], rho * e[1] + dr[i].n[1]];
                    let mut y = x[i];
                    y[0] += x[i][2] * h;
                    y[2] += a[0] * h + f.0;
                    if two {
                        y[1] += x[i][3] * h;
                        y[3] += a[1] * h + f.1;
                    }
                    out[i] = y;
                }
            }
            (McScheme::Weak2, Some((rho, ..))) => {
                // The force `a(s) + L(s) e` at the step's start and at `x_bar`.
                let force = |a: [f64; 2], l: [f64; 3], e: [f64; 2]| {
                    [a[0] + l[0] * e[0], a[1] + l[1] * e[0] + l[2] * e[1]]
                };
                self.accel(ev, x, true, &mut w.at, &mut w.a0[..n], ok);
                self.chol(ev, x, true, &mut w.at, &mut w.d[..n], &mut w.l0[..n]);
                for i in 0..n {
                    let k0 = force(w.a0[i], w.l0[i], eta[i]);
                    w.a0[i] = k0;
                    w.pred[i] = [
                        x[i][0] + x[i][2] * h,
                        x[i][1] + x[i][3] * h,
                        x[i][2] + k0[0] * h,
                        x[i][3] + k0[1] * h,
                    ];
                }
                self.accel(ev, &w.pred[..n], true, &mut w.at, &mut w.a1[..n], ok);
                self.chol(
                    ev,
                    &w.pred[..n],
                    true,
                    &mut w.at,
                    &mut w.d[..n],
                    &mut w.l1[..n],
                );
                for i in 0..n {
                    let e1 = [rho * eta[i][0] + dr[i].n[0], rho * eta[i][1] + dr[i].n[1]];
                    let (k0, k1) = (w.a0[i], force(w.a1[i], w.l1[i], e1));
                    let xb = w.pred[i];
                    eta[i] = e1;
                    let mut y = x[i];
                    y[0] += 0.5 * (x[i][2] + xb[2]) * h;
                    y[2] += 0.5 * (k0[0] + k1[0]) * h;
                    if two {
                        y[1] += 0.5 * (x[i][3] + xb[3]) * h;
                        y[3] += 0.5 * (k0[1] + k1[1]) * h;
                    }
                    out[i] = y;
                }
            }
            (McScheme::Weak2, None) => {
                let sq = h.sqrt();
                for (d, r) in w.dw[..n].iter_mut().zip(dr) {
                    *d = [sq * r.n[0], if two { sq * r.n[1] } else { 0.0 }];
                }
                if self.factor.is_none() && !self.wraps() {
                    // The drift and `D` at the same (unwrapped) states: one call.
                    ev.accel_diffusion(x, &mut w.a0[..n], &mut w.d[..n]);
                    Self::check_finite(&w.a0[..n], ok);
                    chol_all(&w.d[..n], &mut w.l0[..n]);
                } else {
                    self.accel(ev, x, true, &mut w.at, &mut w.a0[..n], ok);
                    self.chol(ev, x, false, &mut w.at, &mut w.d[..n], &mut w.l0[..n]);
                }
                for i in 0..n {
                    let (xi, a0, b, dw) = (x[i], w.a0[i], cols(w.l0[i]), w.dw[i]);
                    let g0 = [b[0][0] * dw[0], b[0][1] * dw[0] + b[1][1] * dw[1]];
                    let drift = [
                        xi[0] + xi[2] * h,
                        xi[1] + xi[3] * h,
                        xi[2] + a0[0] * h,
                        xi[3] + a0[1] * h,
                    ];
                    w.drift[i] = drift;
                    w.pred[i] = [drift[0], drift[1], drift[2] + g0[0], drift[3] + g0[1]];
                    w.yv[i] = [w.pred[i][2], w.pred[i][3]];
                    w.noise[i] = g0;
                }
                self.accel(ev, &w.pred[..n], true, &mut w.at, &mut w.a1[..n], ok);
                if !self.varies {
                    // D independent of the velocities: the stochastic Heun step.
                    self.chol(
                        ev,
                        &w.drift[..n],
                        true,
                        &mut w.at,
                        &mut w.d[..n],
                        &mut w.l1[..n],
                    );
                    for i in 0..n {
                        let (l1, g0, dw) = (w.l1[i], w.noise[i], w.dw[i]);
                        let g1 = [l1[0] * dw[0], l1[1] * dw[0] + l1[2] * dw[1]];
                        w.noise[i] = [0.5 * (g0[0] + g1[0]), 0.5 * (g0[1] + g1[1])];
                    }
                } else {
                    self.platen_noise(ev, x, dr, w);
                }
                for i in 0..n {
                    let (xi, a0, a1, nz, yv) = (x[i], w.a0[i], w.a1[i], w.noise[i], w.yv[i]);
                    let mut y = xi;
                    y[0] += 0.5 * (xi[2] + yv[0]) * h;
                    y[2] += 0.5 * (a0[0] + a1[0]) * h + nz[0];
                    if two {
                        y[1] += 0.5 * (xi[3] + yv[1]) * h;
                        y[3] += 0.5 * (a0[1] + a1[1]) * h + nz[1];
                    }
                    out[i] = y;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand_chacha::ChaCha8Rng;
    use rand_core::{RngCore, SeedableRng};

    use super::{chol, chol_all, em_white, em_white_one, Draws};
    use crate::model::VelDiffusion;

    /// The four-lane Euler–Maruyama step with one factor is the scalar step bit for
    /// bit, on one and two degrees of freedom, over lengths that leave a tail of 0 to
    /// 3 paths, with a NaN and an infinite draw among them.
    #[test]
    fn four_lane_em_step_is_the_scalar_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut u = || 2.0 * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64) - 1.0;
        let n = 67;
        let x: Vec<[f64; 4]> = (0..n).map(|_| [u(), u(), 5.0 * u(), 5.0 * u()]).collect();
        let a: Vec<[f64; 2]> = (0..n).map(|_| [30.0 * u(), 30.0 * u()]).collect();
        let mut dr: Vec<Draws> = (0..n)
            .map(|_| Draws {
                n: [3.0 * u(), 3.0 * u()],
                sign: 1.0,
            })
            .collect();
        dr[5].n[0] = f64::NAN;
        dr[10].n[1] = f64::INFINITY;
        let (h, f) = (
            0.05 / 3.0,
            chol(VelDiffusion {
                d33: 0.4,
                d34: 0.1,
                d44: 0.3,
            }),
        );
        let bits = |v: &[[f64; 4]]| v.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        for two in [true, false] {
            for len in [n, n - 1, n - 2, n - 3] {
                let (mut one, mut each) = (vec![[0.0; 4]; len], vec![[0.0; 4]; len]);
                em_white_one(&x[..len], &a[..len], &dr[..len], h, two, f, &mut one);
                em_white(&x[..len], &a[..len], &dr[..len], h, two, |_| f, &mut each);
                assert_eq!(bits(&one), bits(&each), "two {two}, {len} paths");
            }
        }
    }

    /// The four-lane factorization is the one-state [`chol`] bit for bit: random `D`,
    /// and the edge cases (a zero, negative, `-0.0` or NaN `D33`, a `D44` below
    /// `D34^2 / D33`, infinities), over lengths that leave a tail of 0 to 3 states.
    #[test]
    fn four_lane_factors_are_the_one_state_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut uniform = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut ds: Vec<VelDiffusion> = (0..61)
            .map(|_| {
                let (a, b) = (4.0 * uniform(), 4.0 * uniform());
                VelDiffusion {
                    d33: a,
                    d34: (2.0 * uniform() - 1.0) * (a * b).sqrt(),
                    d44: b,
                }
            })
            .collect();
        for (k, d33) in [0.0, -1.0, -0.0, f64::NAN, f64::INFINITY, 1e-300]
            .into_iter()
            .enumerate()
        {
            ds[3 * k].d33 = d33;
        }
        ds[20] = VelDiffusion {
            d33: 1.0,
            d34: 2.0,
            d44: 1.0,
        };
        ds[21].d34 = f64::NAN;
        ds[22].d44 = f64::NEG_INFINITY;
        for len in [61, 60, 59, 58, 3, 0] {
            let mut out = vec![[0.0; 3]; len];
            chol_all(&ds[..len], &mut out);
            for (o, d) in out.iter().zip(&ds) {
                assert_eq!(o.map(f64::to_bits), chol(*d).map(f64::to_bits), "{d:?}");
            }
        }
    }
}
