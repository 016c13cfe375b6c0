//! The noiseless trajectory of the same model, for the median-vs-noiseless comparison.
//!
//! **Equation.** `theta' = omega`, `omega' = a(theta, omega)` from the initial mean.
//! **Discretization.** Classical fourth-order Runge–Kutta with `n_sub` steps per solver
//! step. **Order.** 4 (Butcher, *Numerical Methods for ODEs*, 3rd ed., §32).

use crate::model::Model;

/// `dx/dt` of the deterministic system.
#[inline]
pub fn rhs(model: &dyn Model, x: [f64; 4]) -> [f64; 4] {
    let a = model.accel(x);
    [x[2], x[3], a[0], a[1]]
}

/// One RK4 step of size `h`.
pub fn rk4_step(model: &dyn Model, x: [f64; 4], h: f64) -> [f64; 4] {
    let add = |x: [f64; 4], k: [f64; 4], s: f64| -> [f64; 4] {
        [
            x[0] + s * k[0],
            x[1] + s * k[1],
            x[2] + s * k[2],
            x[3] + s * k[3],
        ]
    };
    let k1 = rhs(model, x);
    let k2 = rhs(model, add(x, k1, 0.5 * h));
    let k3 = rhs(model, add(x, k2, 0.5 * h));
    let k4 = rhs(model, add(x, k3, h));
    let mut out = x;
    for i in 0..4 {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

/// Integrate from `x0` at the given output times (increasing, starting at or after 0),
/// with RK4 steps no longer than `h_max`. Returns one state per time.
pub fn noiseless_trajectory(
    model: &dyn Model,
    x0: [f64; 4],
    times: &[f64],
    h_max: f64,
) -> Vec<[f64; 4]> {
    let mut out = Vec::with_capacity(times.len());
    let mut x = x0;
    let mut t = 0.0;
    for &te in times {
        let span = te - t;
        if span > 0.0 {
            let n = (span / h_max).ceil().max(1.0) as usize;
            let h = span / n as f64;
            for _ in 0..n {
                x = rk4_step(model, x, h);
            }
            t = te;
        }
        out.push(x);
    }
    out
}
