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

use super::streams::normal_pair;
use super::McScheme;

/// The random input of one step.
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
        if self.coarsen == 1 && !sign && self.ou.is_none() {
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
}

/// Cholesky factor `(l11, l21, l22)` of `2 D`.
#[inline]
fn chol(d: VelDiffusion) -> [f64; 3] {
    let l11 = (2.0 * d.d33).max(0.0).sqrt();
    let l21 = if l11 > 0.0 { 2.0 * d.d34 / l11 } else { 0.0 };
    let l22 = (2.0 * d.d44 - l21 * l21).max(0.0).sqrt();
    [l11, l21, l22]
}

/// One step of the chosen scheme.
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

    fn eval_state(&self, mut y: [f64; 4]) -> [f64; 4] {
        for a in 0..2 {
            if self.periodic[a] {
                y[a] = crate::grid::wrap_angle(y[a]);
            }
        }
        y
    }

    fn accel(&self, m: &dyn Model, y: [f64; 4]) -> Option<[f64; 2]> {
        let a = m.accel(self.eval_state(y));
        (a[0].is_finite() && a[1].is_finite()).then_some(a)
    }

    fn chol_at(&self, m: &dyn Model, y: [f64; 4]) -> [f64; 3] {
        self.factor
            .unwrap_or_else(|| chol(m.diffusion(self.eval_state(y))))
    }

    /// The Cholesky factor at an already wrapped state.
    #[inline(always)]
    fn chol_wrapped(&self, m: &dyn Model, x: &[f64; 4]) -> [f64; 3] {
        self.factor.unwrap_or_else(|| chol(m.diffusion(*x)))
    }

    /// The constant factor of `model`'s `D`, when it has one.
    pub(super) fn constant_factor(model: &dyn Model) -> Option<[f64; 3]> {
        model.constant_diffusion().map(chol)
    }

    /// The noise terms of Platen's scheme for a velocity-dependent `D` (kept out of line:
    /// eight extra diffusion evaluations per step).
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn platen_noise(
        &self,
        m: &dyn Model,
        x: &[f64; 4],
        drift: &[f64; 4],
        b: [[f64; 2]; 2],
        dw: [f64; 2],
        sign: f64,
    ) -> [f64; 2] {
        let h = self.dt;
        let sq = h.sqrt();
        let cols = |l: [f64; 3]| [[l[0], l[1]], [0.0, l[2]]];
        let nj = if self.two { 2 } else { 1 };
        let shift = |s: [f64; 4], v: [f64; 2], c: f64| {
            [s[0], s[1], s[2] + c * v[0] * sq, s[3] + c * v[1] * sq]
        };
        let col = |s: [f64; 4], j: usize| cols(self.chol_at(m, s))[j];
        let v12 = sign * h;
        let mut out = [0.0; 2];
        for j in 0..nj {
            let rp = col(shift(*drift, b[j], 1.0), j);
            let rm = col(shift(*drift, b[j], -1.0), j);
            for c in 0..2 {
                out[c] += 0.25 * (rp[c] + rm[c] + 2.0 * b[j][c]) * dw[j]
                    + 0.25 * (rp[c] - rm[c]) * (dw[j] * dw[j] - h) / sq;
            }
            for r in 0..nj {
                if r == j {
                    continue;
                }
                let up = col(shift(*x, b[r], 1.0), j);
                let um = col(shift(*x, b[r], -1.0), j);
                let v = if r < j { v12 } else { -v12 };
                for c in 0..2 {
                    out[c] += 0.25 * (up[c] + um[c] - 2.0 * b[j][c]) * dw[j]
                        + 0.25 * (up[c] - um[c]) * (dw[j] * dw[r] + v) / sq;
                }
            }
        }
        out
    }

    /// Advance `x` by one step (`eta` too, for coloured noise). `None` when the model
    /// returns a non-finite drift.
    #[inline(always)]
    pub(super) fn advance(
        &self,
        m: &dyn Model,
        x: &[f64; 4],
        eta: &mut [f64; 2],
        noise: &Noise,
        dr: &Draws,
    ) -> Option<[f64; 4]> {
        let h = self.dt;
        let mut y = *x;
        match (self.scheme, noise.ou) {
            (McScheme::EulerMaruyama, None) => {
                // `x` is already wrapped: no `eval_state` on this hot path.
                let a = m.accel(*x);
                if !(a[0].is_finite() && a[1].is_finite()) {
                    return None;
                }
                let [l11, l21, l22] = self.chol_wrapped(m, x);
                let sq = h.sqrt();
                let [n1, n2] = dr.n;
                let (f1, f2) = (sq * l11 * n1, sq * (l21 * n1 + l22 * n2));
                y[0] += x[2] * h;
                y[2] += a[0] * h + f1;
                if self.two {
                    y[1] += x[3] * h;
                    y[3] += a[1] * h + f2;
                }
            }
            (McScheme::EulerMaruyama, Some((rho, ..))) => {
                let a = self.accel(m, *x)?;
                let [l11, l21, l22] = self.chol_wrapped(m, x);
                let f = (h * l11 * eta[0], h * (l21 * eta[0] + l22 * eta[1]));
                *eta = [rho * eta[0] + dr.n[0], rho * eta[1] + dr.n[1]];
                y[0] += x[2] * h;
                y[2] += a[0] * h + f.0;
                if self.two {
                    y[1] += x[3] * h;
                    y[3] += a[1] * h + f.1;
                }
            }
            (McScheme::Weak2, Some((rho, ..))) => {
                let force = |s: [f64; 4], e: [f64; 2]| -> Option<[f64; 2]> {
                    let a = self.accel(m, s)?;
                    let [l11, l21, l22] = self.chol_at(m, s);
                    Some([a[0] + l11 * e[0], a[1] + l21 * e[0] + l22 * e[1]])
                };
                let k0 = force(*x, *eta)?;
                let xb = [
                    x[0] + x[2] * h,
                    x[1] + x[3] * h,
                    x[2] + k0[0] * h,
                    x[3] + k0[1] * h,
                ];
                let e1 = [rho * eta[0] + dr.n[0], rho * eta[1] + dr.n[1]];
                let k1 = force(xb, e1)?;
                *eta = e1;
                y[0] += 0.5 * (x[2] + xb[2]) * h;
                y[2] += 0.5 * (k0[0] + k1[0]) * h;
                if self.two {
                    y[1] += 0.5 * (x[3] + xb[3]) * h;
                    y[3] += 0.5 * (k0[1] + k1[1]) * h;
                }
            }
            (McScheme::Weak2, None) => {
                let sq = h.sqrt();
                let dw = [sq * dr.n[0], if self.two { sq * dr.n[1] } else { 0.0 }];
                let a0 = self.accel(m, *x)?;
                let l0 = self.chol_wrapped(m, x);
                // Noise columns b_1 = (l11, l21), b_2 = (0, l22) (velocity components).
                let cols = |l: [f64; 3]| [[l[0], l[1]], [0.0, l[2]]];
                let b = cols(l0);
                let g0 = [b[0][0] * dw[0], b[0][1] * dw[0] + b[1][1] * dw[1]];
                let drift = [
                    x[0] + x[2] * h,
                    x[1] + x[3] * h,
                    x[2] + a0[0] * h,
                    x[3] + a0[1] * h,
                ];
                let yb = [drift[0], drift[1], drift[2] + g0[0], drift[3] + g0[1]];
                let a1 = self.accel(m, yb)?;
                let noise = if !self.varies {
                    // D independent of the velocities: the stochastic Heun step.
                    let l1 = self.chol_at(m, drift);
                    let g1 = [l1[0] * dw[0], l1[1] * dw[0] + l1[2] * dw[1]];
                    [0.5 * (g0[0] + g1[0]), 0.5 * (g0[1] + g1[1])]
                } else {
                    self.platen_noise(m, x, &drift, b, dw, dr.sign)
                };
                y[0] += 0.5 * (x[2] + yb[2]) * h;
                y[2] += 0.5 * (a0[0] + a1[0]) * h + noise[0];
                if self.two {
                    y[1] += 0.5 * (x[3] + yb[3]) * h;
                    y[3] += 0.5 * (a0[1] + a1[1]) * h + noise[1];
                }
            }
        }
        Some(y)
    }
}
