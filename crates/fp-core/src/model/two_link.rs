//! Two-link (thigh–shank) swing leg, hip pivot fixed, relative coordinates
//! (docs/method.md, "The model").
//!
//! **Equation.** `M(theta) theta'' + h(theta, omega) + G(theta) = Q`, with
//!
//! ```text
//! M11 = I1 + I2 + m1 c1^2 + m2 (L1^2 + c2^2 + 2 L1 c2 cos theta_k)
//! M12 = M21 = -(I2 + m2 c2^2 + m2 L1 c2 cos theta_k)
//! M22 = I2 + m2 c2^2
//! h1  = m2 L1 c2 sin(theta_k) omega_k (omega_k - 2 omega_h)
//! h2  = m2 L1 c2 sin(theta_k) omega_h^2
//! G1  = g [ (m1 c1 + m2 L1) sin theta_h + m2 c2 sin(theta_h - theta_k) ]
//! G2  = -g m2 c2 sin(theta_h - theta_k)
//! Q   = ( -c_h omega_h - k_h (theta_h - theta_h0) + sigma_h xi_h,
//!         -c_k(u, omega_k) omega_k + sigma_k xi_k )
//! ```
//!
//! derived from the Lagrangian `T - V`, `T = 1/2 omega^T M omega`,
//! `V = -g [(m1 c1 + m2 L1) cos theta_h + m2 c2 cos(theta_h - theta_k)]`.
//! The knee damping of a hydraulic valve at setting `u in [0, 1]` is
//! `c = c(u=0) + u (c(u=1) - c(u=0))`, separately for flexion (`omega_k > 0`) and
//! extension, blended across `omega_k = 0` by `1/2 (1 + tanh(omega_k / w_b))` so the drift
//! stays Lipschitz. Generalized-torque white noise gives the degenerate diffusion
//! `D_vel = 1/2 M^-1 diag(sigma_h^2, sigma_k^2) M^-T`, which depends on `theta_k` only.
//!
//! **Evaluation.** `sin`, `cos` and `tanh` are the branch-free ones of [`crate::special`]
//! (`sin` and `cos` within one ulp of the C library's, `tanh` within a few), so a batch of
//! states ([`Model::accel_batch`], as the Monte Carlo asks for a group of paths) is
//! evaluated as vectorized slice loops, bitwise the same as one state at a time, and the
//! values do not depend on the platform's C library.
//!
//! **Presets.** `adult`: segment parameters from the anthropometric table of
//! D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley 2009,
//! Table 4.1 (thigh: mass 0.100 M, COM 0.433 L from the hip, radius of gyration about the
//! COM 0.323 L; leg and foot: mass 0.061 M, COM 0.606 L from the knee, radius of gyration
//! 0.416 L) with segment lengths 0.245 H (thigh) and 0.246 H (leg) from the same chapter,
//! for body mass M = 75 kg and height H = 1.75 m. `prosthetic`: the same thigh with a light
//! pylon-and-foot shank (1.5 kg, COM 0.20 m from the knee, 0.045 kg m² about the COM):
//! illustrative values of a transfemoral prosthesis, to be replaced by the device's own.

use super::{Model, PlaneCoeffs, VelDiffusion};
use crate::grid::{Axis, Grid};
use crate::special::{sin_cos, sin_cos_into};

/// A rigid segment: mass (kg), length (m), COM distance from the proximal joint (m),
/// inertia about the COM (kg m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub mass: f64,
    pub length: f64,
    pub com: f64,
    pub inertia: f64,
}

/// Winter (2009) segment fractions: (mass / body mass, length / height,
/// COM / length from proximal, radius of gyration about COM / length).
pub const WINTER_THIGH: [f64; 4] = [0.100, 0.245, 0.433, 0.323];
/// Winter (2009) "foot and leg" segment, knee to ankle length.
pub const WINTER_LEG_AND_FOOT: [f64; 4] = [0.061, 0.246, 0.606, 0.416];

impl Segment {
    /// A segment from Winter's fractions for a body of `body_mass` kg and `height` m.
    pub fn from_fractions(f: [f64; 4], body_mass: f64, height: f64) -> Self {
        let mass = f[0] * body_mass;
        let length = f[1] * height;
        let rg = f[3] * length;
        Segment {
            mass,
            length,
            com: f[2] * length,
            inertia: mass * rg * rg,
        }
    }
}

/// Hip joint: viscous damping (N m s/rad), passive stiffness (N m/rad) about `rest_angle`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hip {
    pub damping: f64,
    pub stiffness: f64,
    pub rest_angle: f64,
}

/// Hydraulic knee: valve setting `u in [0, 1]` and damping ranges (N m s/rad) at `u = 0`
/// and `u = 1` for flexion and extension; `blend_speed` (rad/s) is the width of the
/// smooth switch between them at `omega_k = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knee {
    pub valve: f64,
    pub flexion_damping: [f64; 2],
    pub extension_damping: [f64; 2],
    pub blend_speed: f64,
}

impl Knee {
    /// Damping coefficient `c_k(u, omega_k)` (`tanh` is [`crate::special::tanh`], so a
    /// slice of them vectorizes).
    #[inline]
    pub fn damping(&self, omega_k: f64) -> f64 {
        self.damping_from_tanh(crate::special::tanh(omega_k / self.blend_speed))
    }

    /// `c_k` from `t = tanh(omega_k / blend_speed)` (the rest of [`Knee::damping`]).
    #[inline(always)]
    fn damping_from_tanh(&self, t: f64) -> f64 {
        let u = self.valve;
        let cf = self.flexion_damping[0] + u * (self.flexion_damping[1] - self.flexion_damping[0]);
        let ce =
            self.extension_damping[0] + u * (self.extension_damping[1] - self.extension_damping[0]);
        let s = 0.5 * (1.0 + t);
        ce + s * (cf - ce)
    }
}

/// The two-link swing-leg model.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoLinkModel {
    pub gravity: f64,
    pub thigh: Segment,
    /// Shank and foot together; `length` is not used by the dynamics.
    pub shank: Segment,
    pub hip: Hip,
    pub knee: Knee,
    /// Generalized-torque noise intensities `[sigma_h, sigma_k]` in N m s^(1/2).
    pub torque_std: [f64; 2],
}

/// Named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    Adult,
    Prosthetic,
}

/// Body mass of the presets when a config gives none (kg).
pub const DEFAULT_BODY_MASS: f64 = 75.0;
/// Height of the presets when a config gives none (m).
pub const DEFAULT_HEIGHT: f64 = 1.75;
/// Gravitational acceleration when a config gives none (m/s²).
pub const DEFAULT_GRAVITY: f64 = 9.81;

impl TwoLinkModel {
    /// Parameters of a preset, for a body of `body_mass` kg and `height` m (Winter's
    /// table is per body mass and height; the defaults are [`DEFAULT_BODY_MASS`] and
    /// [`DEFAULT_HEIGHT`]).
    pub fn preset(p: Preset, body_mass: f64, height: f64) -> Self {
        let thigh = Segment::from_fractions(WINTER_THIGH, body_mass, height);
        let shank = match p {
            Preset::Adult => Segment::from_fractions(WINTER_LEG_AND_FOOT, body_mass, height),
            Preset::Prosthetic => Segment {
                mass: 1.5,
                length: WINTER_LEG_AND_FOOT[1] * height,
                com: 0.20,
                inertia: 0.045,
            },
        };
        TwoLinkModel {
            gravity: DEFAULT_GRAVITY,
            thigh,
            shank,
            hip: Hip {
                damping: 0.5,
                stiffness: 0.0,
                rest_angle: 0.0,
            },
            knee: Knee {
                valve: 0.5,
                flexion_damping: [0.05, 1.5],
                extension_damping: [0.05, 1.5],
                blend_speed: 0.2,
            },
            torque_std: [1.0, 0.5],
        }
    }

    #[inline]
    fn beta(&self) -> f64 {
        self.shank.mass * self.thigh.length * self.shank.com
    }

    /// Mass matrix `M(theta_k)` (symmetric).
    #[inline]
    pub fn mass_matrix(&self, theta_k: f64) -> [[f64; 2]; 2] {
        self.mass_matrix_from_cos(sin_cos(theta_k).1)
    }

    /// `M` from `cos theta_k`.
    #[inline(always)]
    fn mass_matrix_from_cos(&self, cos_k: f64) -> [[f64; 2]; 2] {
        let (t, s) = (&self.thigh, &self.shank);
        let cb = self.beta() * cos_k;
        let m22 = s.inertia + s.mass * s.com * s.com;
        let m11 =
            t.inertia + t.mass * t.com * t.com + s.mass * t.length * t.length + m22 + 2.0 * cb;
        let m12 = -(m22 + cb);
        [[m11, m12], [m12, m22]]
    }

    #[inline(always)]
    fn inverse_mass_from_cos(&self, cos_k: f64) -> [[f64; 2]; 2] {
        let m = self.mass_matrix_from_cos(cos_k);
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let inv = 1.0 / det;
        [
            [m[1][1] * inv, -m[0][1] * inv],
            [-m[1][0] * inv, m[0][0] * inv],
        ]
    }

    #[inline]
    fn gravity_torque(&self, theta_h: f64, theta_k: f64) -> [f64; 2] {
        self.gravity_torque_from_sin(sin_cos(theta_h).0, sin_cos(theta_h - theta_k).0)
    }

    /// `G` from `sin theta_h` and `sin(theta_h - theta_k)`.
    #[inline(always)]
    fn gravity_torque_from_sin(&self, sin_h: f64, sin_hk: f64) -> [f64; 2] {
        let (t, s, g) = (&self.thigh, &self.shank, self.gravity);
        [
            g * ((t.mass * t.com + s.mass * t.length) * sin_h + s.mass * s.com * sin_hk),
            -g * s.mass * s.com * sin_hk,
        ]
    }

    /// Deterministic generalized torques minus Coriolis and gravity:
    /// `R = Q_det - h - G`, so `theta'' = M^-1 R`.
    #[inline]
    fn residual_torque(&self, x: [f64; 4], grav: [f64; 2], sin_k: f64, tau_k: f64) -> [f64; 2] {
        let [th, _, wh, wk] = x;
        let bs = self.beta() * sin_k;
        let q1 = -self.hip.damping * wh - self.hip.stiffness * (th - self.hip.rest_angle);
        let h1 = bs * wk * (wk - 2.0 * wh);
        let h2 = bs * wh * wh;
        [q1 - h1 - grav[0], tau_k - h2 - grav[1]]
    }

    /// Mechanical energy `T + V` (J); conserved when damping and stiffness are zero.
    pub fn energy(&self, x: [f64; 4]) -> f64 {
        let m = self.mass_matrix(x[1]);
        let w = [x[2], x[3]];
        let t = 0.5 * (m[0][0] * w[0] * w[0] + 2.0 * m[0][1] * w[0] * w[1] + m[1][1] * w[1] * w[1]);
        let (th, tk) = (x[0], x[1]);
        let v = -self.gravity
            * ((self.thigh.mass * self.thigh.com + self.shank.mass * self.thigh.length)
                * sin_cos(th).1
                + self.shank.mass * self.shank.com * sin_cos(th - tk).1);
        t + v
    }

    /// The drift at `x` from `sin`, `cos theta_k`, `sin theta_h`, `sin(theta_h -
    /// theta_k)` and `tanh(omega_k / blend_speed)`.
    #[inline(always)]
    fn accel_from(&self, x: [f64; 4], sk: f64, ck: f64, sh: f64, shk: f64, t: f64) -> [f64; 2] {
        let mi = self.inverse_mass_from_cos(ck);
        let grav = self.gravity_torque_from_sin(sh, shk);
        let tau_k = -self.knee.damping_from_tanh(t) * x[3];
        let r = self.residual_torque(x, grav, sk, tau_k);
        [
            mi[0][0] * r[0] + mi[0][1] * r[1],
            mi[1][0] * r[0] + mi[1][1] * r[1],
        ]
    }

    #[inline]
    fn diffusion_at(&self, theta_k: f64) -> VelDiffusion {
        self.diffusion_from_cos(sin_cos(theta_k).1)
    }

    #[inline(always)]
    fn diffusion_from_cos(&self, cos_k: f64) -> VelDiffusion {
        let mi = self.inverse_mass_from_cos(cos_k);
        let (sh2, sk2) = (
            self.torque_std[0] * self.torque_std[0],
            self.torque_std[1] * self.torque_std[1],
        );
        VelDiffusion {
            d33: 0.5 * (mi[0][0] * mi[0][0] * sh2 + mi[0][1] * mi[0][1] * sk2),
            d34: 0.5 * (mi[0][0] * mi[1][0] * sh2 + mi[0][1] * mi[1][1] * sk2),
            d44: 0.5 * (mi[1][0] * mi[1][0] * sh2 + mi[1][1] * mi[1][1] * sk2),
        }
    }
}

/// States per batch of the slice loops in [`TwoLinkModel`]'s batched evaluations.
const TRIG_BATCH: usize = 64;

/// Scratch of one batch of [`Model::accel_batch`]: the three angles (`theta_k`,
/// `theta_h`, `theta_h - theta_k`), their sines and cosines, and the `tanh` arguments.
struct Trig {
    arg: [[f64; TRIG_BATCH]; 3],
    sin: [[f64; TRIG_BATCH]; 3],
    cos: [[f64; TRIG_BATCH]; 3],
    tanh: [f64; TRIG_BATCH],
}

impl Model for TwoLinkModel {
    fn name(&self) -> &str {
        "two_link"
    }

    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        let (sk, ck) = sin_cos(x[1]);
        let t = crate::special::tanh(x[3] / self.knee.blend_speed);
        self.accel_from(x, sk, ck, sin_cos(x[0]).0, sin_cos(x[0] - x[1]).0, t)
    }

    /// The drifts of a batch: the sines, cosines and `tanh` of the whole batch as
    /// vectorized slice loops ([`crate::special::sin_cos_into`],
    /// [`crate::special::tanh_in_place`]), then the arithmetic per state; bitwise
    /// [`Model::accel`] of each state.
    fn accel_batch(&self, xs: &[[f64; 4]], out: &mut [[f64; 2]]) {
        let mut t = Trig {
            arg: [[0.0; TRIG_BATCH]; 3],
            sin: [[0.0; TRIG_BATCH]; 3],
            cos: [[0.0; TRIG_BATCH]; 3],
            tanh: [0.0; TRIG_BATCH],
        };
        for (xs, out) in xs.chunks(TRIG_BATCH).zip(out.chunks_mut(TRIG_BATCH)) {
            let n = xs.len();
            for (i, x) in xs.iter().enumerate() {
                (t.arg[0][i], t.arg[1][i], t.arg[2][i]) = (x[1], x[0], x[0] - x[1]);
                t.tanh[i] = x[3] / self.knee.blend_speed;
            }
            for j in 0..3 {
                sin_cos_into(&t.arg[j][..n], &mut t.sin[j][..n], &mut t.cos[j][..n]);
            }
            let tn = &mut t.tanh[..n];
            crate::special::tanh_in_place(tn);
            for (i, (x, o)) in xs.iter().zip(out.iter_mut()).enumerate() {
                *o = self.accel_from(
                    *x,
                    t.sin[0][i],
                    t.cos[0][i],
                    t.sin[1][i],
                    t.sin[2][i],
                    tn[i],
                );
            }
        }
    }

    fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
        self.diffusion_at(x[1])
    }

    /// Bitwise [`Model::diffusion`] of each state, the cosines as one slice loop.
    fn diffusion_batch(&self, xs: &[[f64; 4]], out: &mut [VelDiffusion]) {
        let (mut tk, mut sin, mut cos) = ([0.0; TRIG_BATCH], [0.0; TRIG_BATCH], [0.0; TRIG_BATCH]);
        for (xs, out) in xs.chunks(TRIG_BATCH).zip(out.chunks_mut(TRIG_BATCH)) {
            let n = xs.len();
            for (a, x) in tk.iter_mut().zip(xs) {
                *a = x[1];
            }
            sin_cos_into(&tk[..n], &mut sin[..n], &mut cos[..n]);
            for (o, c) in out.iter_mut().zip(&cos) {
                *o = self.diffusion_from_cos(*c);
            }
        }
    }

    fn diffusion_varies_with_velocity(&self) -> bool {
        false
    }

    /// Per plane: `M^-1`, `G`, `sin theta_k` once; the knee torque `-c_k omega_k` once per
    /// `omega_k` value; then a few multiply-adds per face.
    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let th = grid.centre(Axis::ThetaH, ih);
        let tk = grid.centre(Axis::ThetaK, ik);
        let (sk, ck) = sin_cos(tk);
        let mi = self.inverse_mass_from_cos(ck);
        let grav = self.gravity_torque(th, tk);
        let d = self.diffusion_from_cos(ck);
        out.d34.fill(d.d34);
        out.dh.fill(d.d33);
        out.dk.fill(d.d44);
        // Once per plane, each as a slice of its own so that the row loops have no
        // bounds check and no integer-to-float conversion per face, and vectorize: the
        // knee speeds where the torque is needed (the omega_k centres, then the inner
        // omega_k faces), the omega_h centres, and the knee torques at those speeds,
        // their `tanh`s as one slice ([`crate::special::tanh_in_place`], bitwise
        // `Knee::damping`'s).
        let knee = &self.knee;
        let m = 2 * nwk - 1;
        let sc = &mut out.scratch;
        sc.clear();
        sc.extend((0..nwk).map(|l| grid.centre(Axis::OmegaK, l)));
        sc.extend((1..nwk).map(|f| grid.face(Axis::OmegaK, f)));
        sc.extend((0..nwh).map(|l| grid.centre(Axis::OmegaH, l)));
        sc.resize(m + nwh + m, 0.0);
        let (speeds, torques) = sc.split_at_mut(m + nwh);
        let (knee_speeds, wh_centres) = speeds.split_at(m);
        for (t, &w) in torques.iter_mut().zip(knee_speeds) {
            *t = w / knee.blend_speed;
        }
        crate::special::tanh_in_place(torques);
        for (t, &w) in torques.iter_mut().zip(knee_speeds) {
            *t = -knee.damping_from_tanh(*t) * w;
        }
        let (wk_centres, wk_faces) = knee_speeds.split_at(nwk);
        let (centre_torque, face_torque) = torques.split_at(nwk);
        for f in 1..nwh {
            let wh = grid.face(Axis::OmegaH, f);
            let row = &mut out.bh[f * nwk..(f + 1) * nwk];
            for (b, (&wk, &tau)) in row
                .iter_mut()
                .zip(wk_centres.iter().zip(centre_torque.iter()))
            {
                let r = self.residual_torque([th, tk, wh, wk], grav, sk, tau);
                *b = mi[0][0] * r[0] + mi[0][1] * r[1];
            }
        }
        for (f, (&wk, &tau)) in (1..nwk).zip(wk_faces.iter().zip(face_torque)) {
            let row = &mut out.bk[f * nwh..(f + 1) * nwh];
            for (b, &wh) in row.iter_mut().zip(wh_centres) {
                let r = self.residual_torque([th, tk, wh, wk], grav, sk, tau);
                *b = mi[1][0] * r[0] + mi[1][1] * r[1];
            }
        }
    }

    fn fill_cross_plane(&self, grid: &Grid, _ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        let tk = grid.centre(Axis::ThetaK, ik);
        out.d34.fill(self.diffusion_at(tk).d34);
    }
}
