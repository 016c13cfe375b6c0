//! The paper's scheme: TVD flux-limited advection along the angles, sub-cycled to the
//! Courant limit ([`crate::operator::advection`]); Chang–Cooper implicit Euler
//! drift–diffusion along each velocity ([`crate::operator::chang_cooper`]); the explicit
//! central cross term ([`crate::operator::cross_diffusion`]). Cell values are point
//! values of the density. Order: first in time (Lie), second in space where the limiter
//! is inactive. Equations and conditions: `docs/method.md`.

use crate::grid::Grid;
use crate::layout::sum_fixed;
use crate::model::PlaneCoeffs;
use crate::operator::advection::{advect_lanes, n_substeps};
use crate::operator::chang_cooper::{chang_cooper_implicit, ChangCooperWork};
use crate::operator::cross_diffusion::cross_diffusion_explicit;
use crate::operator::limiter::Limiter;

use super::angle::AngleWork;
use super::{transpose, PlaneScratch, PlaneStats, Stages};

/// The paper's stages, with the angle advection's Courant limit and limiter.
pub(crate) struct Paper {
    pub cfl_max: f64,
    pub limiter: Limiter,
}

impl Stages for Paper {
    fn angle_substeps(&self, c: f64) -> usize {
        n_substeps(c, self.cfl_max)
    }

    fn advect_line(
        &self,
        rows: &mut [f64],
        n: usize,
        nb: usize,
        c: &[f64],
        periodic: bool,
        wk: &mut AngleWork,
    ) -> (usize, [f64; 2]) {
        advect_lanes(
            rows,
            n,
            nb,
            c,
            self.cfl_max,
            self.limiter,
            periodic,
            &mut wk.adv,
        )
    }

    fn velocity_plane(
        &self,
        grid: &Grid,
        coeffs: &mut PlaneCoeffs,
        plane: &mut [f64],
        dt_dd: f64,
        dt_cross: f64,
        symmetric: bool,
        wk: &mut PlaneScratch,
    ) -> PlaneStats {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let (dwh, dwk) = (grid.d[2], grid.d[3]);
        drift_diffusion(grid, coeffs, plane, dt_dd, false, &mut wk.cc, &mut wk.trans);
        let m_dd = sum_fixed(plane);
        let nx =
            cross_diffusion_explicit(plane, nwh, nwk, &coeffs.d34, dwh, dwk, dt_cross, &mut wk.q);
        if symmetric {
            drift_diffusion(grid, coeffs, plane, dt_dd, true, &mut wk.cc, &mut wk.trans);
        }
        PlaneStats {
            mass_after_drift_diffusion: m_dd,
            cross_substeps: nx,
            drift_substeps: 0,
            violations: 0,
        }
    }
}

/// Stages 3 and 4 on one velocity plane (4 then 3 when `reverse`).
fn drift_diffusion(
    grid: &Grid,
    coeffs: &PlaneCoeffs,
    plane: &mut [f64],
    dt: f64,
    reverse: bool,
    cc: &mut ChangCooperWork,
    tr: &mut Vec<f64>,
) {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let do_h = |plane: &mut [f64], cc: &mut ChangCooperWork| {
        if nwh > 1 {
            chang_cooper_implicit(plane, nwh, nwk, &coeffs.bh, &coeffs.dh, grid.d[2], dt, cc);
        }
    };
    let do_k = |plane: &mut [f64], cc: &mut ChangCooperWork, tr: &mut Vec<f64>| {
        if nwk > 1 {
            tr.resize(nwh * nwk, 0.0);
            transpose(plane, tr, nwh, nwk);
            chang_cooper_implicit(tr, nwk, nwh, &coeffs.bk, &coeffs.dk, grid.d[3], dt, cc);
            transpose(tr, plane, nwk, nwh);
        }
    };
    if reverse {
        do_k(plane, cc, tr);
        do_h(plane, cc);
    } else {
        do_h(plane, cc);
        do_k(plane, cc, tr);
    }
}
