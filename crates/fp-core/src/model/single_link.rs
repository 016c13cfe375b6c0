//! Single-link hip pendulum (1-DOF approximation, the second link neglected).
//!
//! **Equation.** `J theta'' = -c omega - k (theta - theta_0) - m g c1 sin theta + sigma xi`,
//! `J = I + m c1^2` (inertia about the hip), so `a = (...)/J` and the velocity diffusion is
//! `D = sigma^2 / (2 J^2)`. The state is stored as `(theta, 0, omega, 0)`.

use super::two_link::{Hip, Segment};
use super::{Model, VelDiffusion};

/// The 1-DOF hip pendulum.
#[derive(Debug, Clone, PartialEq)]
pub struct SingleLinkModel {
    pub gravity: f64,
    pub thigh: Segment,
    pub hip: Hip,
    /// Torque noise intensity `sigma` (N m s^(1/2)).
    pub torque_std: f64,
}

impl SingleLinkModel {
    /// Inertia about the pivot.
    pub fn pivot_inertia(&self) -> f64 {
        self.thigh.inertia + self.thigh.mass * self.thigh.com * self.thigh.com
    }
}

impl Model for SingleLinkModel {
    fn name(&self) -> &str {
        "single_link"
    }
    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        let j = self.pivot_inertia();
        let tq = -self.hip.damping * x[2]
            - self.hip.stiffness * (x[0] - self.hip.rest_angle)
            - self.thigh.mass * self.gravity * self.thigh.com * x[0].sin();
        [tq / j, 0.0]
    }
    fn diffusion(&self, _x: [f64; 4]) -> VelDiffusion {
        let j = self.pivot_inertia();
        VelDiffusion {
            d33: 0.5 * self.torque_std * self.torque_std / (j * j),
            d34: 0.0,
            d44: 0.0,
        }
    }
    fn diffusion_varies_with_velocity(&self) -> bool {
        false
    }
    fn constant_diffusion(&self) -> Option<VelDiffusion> {
        Some(self.diffusion([0.0; 4]))
    }
}
