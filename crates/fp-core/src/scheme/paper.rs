//! The paper's scheme: TVD flux-limited advection along the angles, sub-cycled to the
//! Courant limit ([`crate::operator::advection`]); Chang–Cooper implicit Euler
//! drift–diffusion along each velocity ([`crate::operator::chang_cooper`]); the explicit
//! central cross term ([`crate::operator::cross_diffusion`]). Cell values are point
//! values of the density. Order: first in time (Lie), second in space where the limiter
//! is inactive. Equations and conditions: `docs/method.md`.

use crate::grid::Grid;
use crate::layout::{sum_fixed, transpose};
use crate::model::PlaneCoeffs;
use crate::operator::advection::{advect_lanes, n_substeps};
use crate::operator::chang_cooper::{
    chang_cooper_implicit, chang_cooper_matrix, chang_cooper_solve, chang_cooper_solve_shared,
    lanes_share_weights, matrix_len, ChangCooperWork,
};
use crate::operator::cross_diffusion::cross_diffusion_explicit;
use crate::operator::limiter::Limiter;

use super::angle::AngleWork;
use super::{PlaneLu, PlaneScratch, PlaneStats, Stages};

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
        mut lu: Option<PlaneLu>,
        wk: &mut PlaneScratch,
    ) -> PlaneStats {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let (dwh, dwk) = (grid.d[2], grid.d[3]);
        let (cc, tr) = (&mut wk.cc, &mut wk.trans);
        drift_diffusion(grid, coeffs, plane, dt_dd, false, lu.as_mut(), cc, tr);
        let m_dd = sum_fixed(plane);
        let nx =
            cross_diffusion_explicit(plane, nwh, nwk, &coeffs.d34, dwh, dwk, dt_cross, &mut wk.q);
        if symmetric {
            let (cc, tr) = (&mut wk.cc, &mut wk.trans);
            drift_diffusion(grid, coeffs, plane, dt_dd, true, lu.as_mut(), cc, tr);
        }
        PlaneStats {
            mass_after_drift_diffusion: m_dd,
            cross_substeps: nx,
            drift_substeps: 0,
            violations: 0,
        }
    }
}

/// Stages 3 and 4 on one velocity plane (4 then 3 when `reverse`). With `lu`, the
/// factorizations are taken from it (computed into it first unless it is `ready`, which
/// it is afterwards).
#[allow(clippy::too_many_arguments)]
fn drift_diffusion(
    grid: &Grid,
    coeffs: &PlaneCoeffs,
    plane: &mut [f64],
    dt: f64,
    reverse: bool,
    lu: Option<&mut PlaneLu>,
    cc: &mut ChangCooperWork,
    tr: &mut Vec<f64>,
) {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let ready = lu.as_ref().is_some_and(|l| l.ready);
    let do_h = |plane: &mut [f64], cc: &mut ChangCooperWork, f: Option<Kept>| {
        if nwh > 1 {
            let (b, d) = (&coeffs.bh[..], &coeffs.dh[..]);
            line(plane, nwh, nwk, b, d, grid.d[2], dt, ready, f, cc);
        }
    };
    let do_k = |plane: &mut [f64], cc: &mut ChangCooperWork, tr: &mut Vec<f64>, f| {
        if nwk > 1 {
            tr.resize(nwh * nwk, 0.0);
            transpose(plane, tr, nwh, nwk);
            let (b, d) = (&coeffs.bk[..], &coeffs.dk[..]);
            line(tr, nwk, nwh, b, d, grid.d[3], dt, ready, f, cc);
            transpose(tr, plane, nwk, nwh);
        }
    };
    let (fh, fk) = match lu {
        Some(l) => {
            l.ready = true;
            let [sh, sk] = &mut *l.shared;
            (Some((&mut *l.h, sh)), Some((&mut *l.k, sk)))
        }
        None => (None, None),
    };
    if reverse {
        do_k(plane, cc, tr, fk);
        do_h(plane, cc, fh);
    } else {
        do_h(plane, cc, fh);
        do_k(plane, cc, tr, fk);
    }
}

/// A kept matrix of one axis and whether its lanes share their weights ([`PlaneLu`]).
type Kept<'a> = (&'a mut [f64], &'a mut bool);

/// One Chang–Cooper stage on the `n x nb` block `p`: with a kept matrix `f` (its face
/// weights), compute it into `f` unless `ready` (and record whether its lanes share
/// them), then solve with it, with one lane's weights where they are kept so; without,
/// the one-off [`chang_cooper_implicit`]. All bitwise the same.
#[allow(clippy::too_many_arguments)]
fn line(
    p: &mut [f64],
    n: usize,
    nb: usize,
    b: &[f64],
    d: &[f64],
    dw: f64,
    dt: f64,
    ready: bool,
    f: Option<Kept>,
    cc: &mut ChangCooperWork,
) {
    match f {
        Some((f, shared)) => {
            if !ready {
                chang_cooper_matrix(n, nb, b, d, dw, dt, f);
                *shared = lanes_share_weights(f, nb);
            }
            // The kept form says which solve: the full matrix until the pass that
            // computed it ends (the second half of a Strang stage within that pass
            // too), then one line's weights where the lanes share them. With one lane
            // the two forms are the same numbers in the same places.
            if f.len() != matrix_len(n, nb) {
                chang_cooper_solve_shared(p, n, nb, f, cc);
            } else {
                chang_cooper_solve(p, n, nb, f, cc);
            }
        }
        None => chang_cooper_implicit(p, n, nb, b, d, dw, dt, cc),
    }
}
