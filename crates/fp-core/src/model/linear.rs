//! Linear oscillator: `a_3 = -k_1 theta_h - g_1 omega_h`, `a_4 = -k_2 theta_k - g_2
//! omega_k`, constant velocity diffusion. Its Fokker–Planck solution from a Gaussian start
//! is a Gaussian with `m' = A m`, `S' = A S + S A^T + 2 D` (docs/method.md, "Exact
//! answers"), which is what the solver is tested against.

use super::{Model, PlaneCoeffs, VelDiffusion};
use crate::grid::{Axis, Grid};

/// The linear test model (docs/outputs.md `model.kind = "linear"`).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel {
    /// `[k1, k2]` in 1/s².
    pub stiffness: [f64; 2],
    /// `[g1, g2]` in 1/s.
    pub damping: [f64; 2],
    /// Constant velocity diffusion.
    pub diffusion: VelDiffusion,
}

impl LinearModel {
    /// The damped two-oscillator with correlated velocity noise used as the reference
    /// case throughout fpgait's tests and benchmarks (docs/method.md, "Exact answers"):
    /// stiffness 4 and 2.25 1/s², damping 0.8 and 0.5 1/s, `D = [[0.4, 0.1], [0.1, 0.3]]`.
    pub fn reference_oscillator() -> Self {
        LinearModel {
            stiffness: [4.0, 2.25],
            damping: [0.8, 0.5],
            diffusion: VelDiffusion {
                d33: 0.4,
                d34: 0.1,
                d44: 0.3,
            },
        }
    }

    /// The 4x4 drift matrix `A` with `a(x) = A x`.
    pub fn drift_matrix(&self) -> [[f64; 4]; 4] {
        let [k1, k2] = self.stiffness;
        let [g1, g2] = self.damping;
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-k1, 0.0, -g1, 0.0],
            [0.0, -k2, 0.0, -g2],
        ]
    }
}

impl Model for LinearModel {
    fn name(&self) -> &str {
        "linear"
    }
    #[inline]
    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        [
            -self.stiffness[0] * x[0] - self.damping[0] * x[2],
            -self.stiffness[1] * x[1] - self.damping[1] * x[3],
        ]
    }
    fn diffusion(&self, _x: [f64; 4]) -> VelDiffusion {
        self.diffusion
    }
    fn diffusion_varies_with_velocity(&self) -> bool {
        false
    }
    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        Some(self.diffusion)
    }

    /// Direct loops: `a_3` at `omega_h` faces and `a_4` at `omega_k` faces are affine in
    /// the face coordinate.
    fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let th = grid.centre(Axis::ThetaH, ih);
        let tk = grid.centre(Axis::ThetaK, ik);
        let d = self.diffusion;
        out.d34.fill(d.d34);
        out.dh.fill(d.d33);
        out.dk.fill(d.d44);
        let (c3, c4) = (-self.stiffness[0] * th, -self.stiffness[1] * tk);
        for f in 1..nwh {
            let v = c3 - self.damping[0] * grid.face(Axis::OmegaH, f);
            out.bh[f * nwk..(f + 1) * nwk].fill(v);
        }
        for f in 1..nwk {
            let v = c4 - self.damping[1] * grid.face(Axis::OmegaK, f);
            out.bk[f * nwh..(f + 1) * nwh].fill(v);
        }
    }

    fn fill_cross_plane(&self, _grid: &Grid, _ih: usize, _ik: usize, out: &mut PlaneCoeffs) {
        out.d34.fill(self.diffusion.d34);
    }
}
