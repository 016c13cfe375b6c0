//! The stepping kernel: Euler–Maruyama paths of one block, with the boundary treatment
//! of the FP domain (periodic angles wrapped, windows absorbing with the exit time kept,
//! velocity walls reflecting), counted into the block's histograms at the saved times.
//!
//! **Coloured noise** (`noise.kind = "colored"`): the force is `L(x) eta` with `L L^T = 2 D(x)`
//! and `eta` a 2D Ornstein–Uhlenbeck process of correlation time `tau_c`,
//! `d eta = -eta / tau_c dt + dW / tau_c` (stationary covariance `I / (2 tau_c)`, so the
//! force's autocovariance is `(D / tau_c) exp(-|s| / tau_c)` and tends to white noise of
//! diffusion `D` as `tau_c -> 0`). `eta` starts stationary and is advanced exactly,
//! `eta <- rho eta + sqrt((1 - rho^2) / (2 tau_c)) z`, `rho = exp(-h / tau_c)`; the
//! velocities take `omega += (a + L eta) h` (weak order 1; the step `h` should be a small
//! fraction of `tau_c`). This is the SDE the telegraph equation approximates
//! (docs/method.md, "Coloured noise").

use crate::error::{FpError, Result};
use crate::grid::{wrap_angle, Axis};
use crate::model::Model;
use crate::problem::Problem;

use super::histogram::BlockOut;
use super::streams::{normal_pair, path_rng};

/// Reflect `w` into `[lo, hi]`.
#[inline]
fn reflect(mut w: f64, lo: f64, hi: f64) -> f64 {
    for _ in 0..8 {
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

pub(super) fn run_block(
    problem: &Problem,
    closed: Option<&super::ClosedLoop>,
    range: std::ops::Range<usize>,
    seed: u64,
    substeps: usize,
) -> Result<BlockOut> {
    let grid = &problem.grid;
    let model: &dyn Model = &*problem.model;
    let schedule = problem.schedule();
    let n_steps = problem.n_steps;
    let n_frames = schedule.times().len();
    let mut out = BlockOut::new(grid, n_frames);
    let two = grid.n[1] > 1;
    let dt = problem.dt / substeps as f64;
    let sq = dt.sqrt();
    let (wlo, whi) = (
        [grid.lo[2], grid.lo[3]],
        [grid.hi(Axis::OmegaH), grid.hi(Axis::OmegaK)],
    );
    let inside_angle = |x: f64, a: usize| -> bool {
        grid.periodic[a]
            || (x >= grid.lo[a] && x < grid.hi(if a == 0 { Axis::ThetaH } else { Axis::ThetaK }))
    };
    // Coloured noise: (rho, the stationary std of eta, the innovation std) per step.
    let ou = problem.telegraph.map(|(tau, _)| {
        let rho = (-dt / tau).exp();
        let var = 0.5 / tau;
        (rho, var.sqrt(), (var * (1.0 - rho * rho)).sqrt())
    });
    for path in range {
        let mut rng = path_rng(seed, path);
        let mut x = [0.0f64; 4];
        let (z0, z1) = normal_pair(&mut rng);
        let (z2, z3) = normal_pair(&mut rng);
        let z = [z0, z1, z2, z3];
        let mut eta = [0.0f64; 2];
        if let Some((_, s0, _)) = ou {
            let (e0, e1) = normal_pair(&mut rng);
            eta = [s0 * e0, s0 * e1];
        }
        for a in 0..4 {
            if grid.n[a] > 1 {
                x[a] = problem.initial_mean[a] + problem.initial_std[a] * z[a];
            }
        }
        for a in 0..2 {
            if grid.n[a] > 1 && grid.periodic[a] {
                x[a] = wrap_angle(x[a]);
            }
        }
        for a in 0..2 {
            if grid.n[2 + a] > 1 {
                x[2 + a] = reflect(x[2 + a], wlo[a], whi[a]);
            }
        }
        let mut alive = inside_angle(x[0], 0) && (!two || inside_angle(x[1], 1));
        let mut exit_time = if alive { f64::NAN } else { 0.0 };
        let knee = if two { 1 } else { 0 };
        let (mut kmax, mut tk) = (x[knee], 0.0);
        let (mut hmax, mut th) = (x[0], 0.0);
        let mut frame = 0;
        if alive {
            out.record(grid, frame, &x);
        }
        frame += 1;
        for k in 1..=n_steps {
            for sub in 0..substeps {
                let step = (k - 1) * substeps + sub + 1;
                if alive {
                    let m: &dyn Model = match closed {
                        None => model,
                        Some(c) => {
                            let t0 = (step - 1) as f64 * dt;
                            &*c.models[c.policy.valve_index(t0, &x, kmax)]
                        }
                    };
                    let a = m.accel(x);
                    let d = m.diffusion(x);
                    if !(a[0].is_finite() && a[1].is_finite()) {
                        return Err(FpError::NonFinitePath {
                            path,
                            t: step as f64 * dt,
                            state: x,
                        });
                    }
                    // Cholesky factor of 2 D (velocity block).
                    let l11 = (2.0 * d.d33).max(0.0).sqrt();
                    let l21 = if l11 > 0.0 { 2.0 * d.d34 / l11 } else { 0.0 };
                    let l22 = (2.0 * d.d44 - l21 * l21).max(0.0).sqrt();
                    let (n1, n2) = normal_pair(&mut rng);
                    // The noise increments: white `L sqrt(h) z`, or coloured `L eta h`
                    // (eta then advanced exactly by its own normals `z`).
                    let (f1, f2) = match ou {
                        None => (sq * l11 * n1, sq * (l21 * n1 + l22 * n2)),
                        Some((rho, _, s1)) => {
                            let f = (dt * l11 * eta[0], dt * (l21 * eta[0] + l22 * eta[1]));
                            eta = [rho * eta[0] + s1 * n1, rho * eta[1] + s1 * n2];
                            f
                        }
                    };
                    let w = [x[2], x[3]];
                    x[0] += w[0] * dt;
                    x[2] += a[0] * dt + f1;
                    if two {
                        x[1] += w[1] * dt;
                        x[3] += a[1] * dt + f2;
                    }
                    for a in 0..2 {
                        if grid.n[a] > 1 && grid.periodic[a] {
                            x[a] = wrap_angle(x[a]);
                        }
                        if grid.n[2 + a] > 1 {
                            x[2 + a] = reflect(x[2 + a], wlo[a], whi[a]);
                        }
                    }
                    let t = step as f64 * dt;
                    if !(inside_angle(x[0], 0) && (!two || inside_angle(x[1], 1))) {
                        alive = false;
                        exit_time = t;
                    } else {
                        if x[knee] > kmax {
                            kmax = x[knee];
                            tk = t;
                        }
                        if x[0] > hmax {
                            hmax = x[0];
                            th = t;
                        }
                    }
                }
            }
            if schedule.saves(k) {
                if alive {
                    out.record(grid, frame, &x);
                }
                frame += 1;
            }
        }
        out.func.theta_k_max.push(kmax);
        out.func.t_theta_k_max.push(tk);
        out.func.theta_h_max.push(hmax);
        out.func.t_theta_h_max.push(th);
        out.func.exit_time.push(exit_time);
    }
    Ok(out)
}
