//! The local Péclet number `w = b dw / D` (paper §4.1): the ratio of drift to diffusion
//! across one velocity cell, the paper's quantitative limit of deterministic prediction.
//!
//! `|w| >> 1`: drift dominates (the motion is predictable); `|w| ~ 1`: drift and
//! diffusion balance (largest relative uncertainty); `|w| << 1`: diffusion dominates. The
//! zone edges used here are a factor 2 either side of 1 ([`ZONE_EDGES`]), our reading of
//! the paper's `>>`, `~`, `<<`.

use serde::Serialize;

use crate::grid::{Axis, Grid};
use crate::model::PlaneCoeffs;
use crate::problem::Problem;

/// `|w|` below the first edge: diffusion dominated; above the second: drift dominated.
pub const ZONE_EDGES: [f64; 2] = [0.5, 2.0];

/// Regime of a Péclet number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Zone {
    Diffusion,
    Balanced,
    Drift,
}

/// The zone of `w`.
pub fn zone(w: f64) -> Zone {
    let a = w.abs();
    if a < ZONE_EDGES[0] {
        Zone::Diffusion
    } else if a <= ZONE_EDGES[1] {
        Zone::Balanced
    } else {
        Zone::Drift
    }
}

/// Péclet numbers on one `(omega_h, omega_k)` plane, at the cell centres (the face
/// values of the solver averaged to centres): `w_h[i * nwk + j]` along `omega_h`,
/// `w_k[..]` along `omega_k` (NaN where `D = 0`).
#[derive(Debug, Clone, Serialize)]
pub struct PecletPlane {
    pub theta_h: f64,
    pub theta_k: f64,
    pub w_h: Vec<f64>,
    pub w_k: Vec<f64>,
}

fn cell(grid: &Grid, axis: Axis, x: f64) -> usize {
    let a = axis as usize;
    let j = ((x - grid.lo[a]) / grid.d[a]).floor();
    (j.max(0.0) as usize).min(grid.n[a] - 1)
}

/// The Péclet plane at the angle cell containing `(theta_h, theta_k)`.
pub fn peclet_plane(problem: &Problem, theta_h: f64, theta_k: f64) -> PecletPlane {
    let g = &problem.grid;
    let (ih, ik) = (
        cell(g, Axis::ThetaH, theta_h),
        cell(g, Axis::ThetaK, theta_k),
    );
    let mut co = PlaneCoeffs::new(g);
    problem.model.fill_velocity_plane(g, ih, ik, &mut co);
    let [_, _, nwh, nwk] = g.n;
    let w = |b: f64, d: f64, dw: f64| if d > 0.0 { b * dw / d } else { f64::NAN };
    let mut w_h = vec![f64::NAN; nwh * nwk];
    let mut w_k = vec![f64::NAN; nwh * nwk];
    for i in 0..nwh {
        for j in 0..nwk {
            // Average of the interior faces around the cell.
            let mut s = 0.0;
            let mut c = 0;
            for f in [i, i + 1] {
                if f > 0 && f < nwh {
                    s += w(co.bh[f * nwk + j], co.dh[f * nwk + j], g.d[2]);
                    c += 1;
                }
            }
            if c > 0 {
                w_h[i * nwk + j] = s / c as f64;
            }
            let (mut s, mut c) = (0.0, 0);
            for f in [j, j + 1] {
                if f > 0 && f < nwk {
                    s += w(co.bk[f * nwh + i], co.dk[f * nwh + i], g.d[3]);
                    c += 1;
                }
            }
            if c > 0 {
                w_k[i * nwk + j] = s / c as f64;
            }
        }
    }
    PecletPlane {
        theta_h: g.centre(Axis::ThetaH, ih),
        theta_k: g.centre(Axis::ThetaK, ik),
        w_h,
        w_k,
    }
}

/// `w = a(x) dw / D(x)` for each velocity axis at the given states (e.g. the noiseless
/// trajectory or the mean path), with the grid's cell widths.
pub fn peclet_along(problem: &Problem, states: &[[f64; 4]]) -> Vec<[f64; 2]> {
    let g = &problem.grid;
    states
        .iter()
        .map(|&x| {
            let a = problem.model.accel(x);
            let d = problem.model.diffusion(x);
            let f = |a: f64, d: f64, dw: f64| if d > 0.0 { a * dw / d } else { f64::NAN };
            [f(a[0], d.d33, g.d[2]), f(a[1], d.d44, g.d[3])]
        })
        .collect()
}
