//! The `high_order` scheme: flux-form semi-Lagrangian remap along the angles
//! ([`crate::operator::remap`], positive for any Courant number); along each velocity,
//! upwind-biased drift advection ([`crate::operator::drift_advection`]) then implicit
//! diffusion ([`crate::operator::diffusion`]); the cross term split into positive parts
//! ([`crate::operator::cross_diffusion`] on the cell diagonals, or
//! [`crate::operator::lattice_diffusion`] for any correlation) with the residual central.
//! Cell averages throughout. Order: second in time (Strang), third in space for smooth
//! angle transport. Equations and conditions: `docs/method.md`.

use crate::grid::Grid;
use crate::layout::{sum_fixed, transpose};
use crate::model::PlaneCoeffs;
use crate::operator::cross_diffusion::{
    cross_diffusion_diagonal, cross_diffusion_explicit, split_cross_diffusion_cached, CrossSplit,
};
use crate::operator::diffusion::{diffuse_implicit, DiffusionWork};
use crate::operator::drift_advection::{advect_drift_kept, DriftWork};
use crate::operator::lattice_diffusion::{lattice_diffusion, split_lattice, LatticeSplit};
use crate::operator::remap::remap_lanes;

use super::angle::AngleWork;
use super::{CrossScheme, PlaneLu, PlaneScratch, PlaneStats, Stages};

/// The `high_order` stages, with the cross-term discretization.
pub(crate) struct HighOrder {
    pub cross: CrossScheme,
}

impl Stages for HighOrder {
    fn angle_substeps(&self, _c: f64) -> usize {
        1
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
        (1, remap_lanes(rows, n, nb, c, periodic, &mut wk.remap))
    }

    fn velocity_plane(
        &self,
        grid: &Grid,
        c: &mut PlaneCoeffs,
        plane: &mut [f64],
        dt_dd: f64,
        dt_cross: f64,
        symmetric: bool,
        _lu: Option<PlaneLu>,
        wk: &mut PlaneScratch,
    ) -> PlaneStats {
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let (dwh, dwk) = (grid.d[2], grid.d[3]);
        let cross: &mut dyn PositiveCross = match self.cross {
            CrossScheme::Diagonal => &mut wk.split,
            CrossScheme::Lattice => &mut wk.lattice,
        };
        cross.split(c, nwh, nwk, dwh, dwk);
        let mut ho = HoWork {
            drift: PlaneDrift {
                work: &mut wk.drift,
                substeps: [None; 2],
            },
            diff: &mut wk.diff,
            trans: &mut wk.trans,
        };
        let nd = ho_drift_diffusion(grid, c, plane, dt_dd, false, &mut ho);
        let m_dd = sum_fixed(plane);
        // The positive part of the cross term, then what it cannot carry by the central
        // mixed difference.
        let mut nx = cross.apply(plane, nwh, nwk, dwh, dwk, dt_cross, &mut wk.q);
        let violations = cross.violations();
        if violations > 0 {
            nx = nx.max(cross_diffusion_explicit(
                plane,
                nwh,
                nwk,
                cross.residual(),
                dwh,
                dwk,
                dt_cross,
                &mut wk.q,
            ));
        }
        let nd2 = if symmetric {
            ho_drift_diffusion(grid, c, plane, dt_dd, true, &mut ho)
        } else {
            0
        };
        PlaneStats {
            mass_after_drift_diffusion: m_dd,
            cross_substeps: nx,
            drift_substeps: nd.max(nd2),
            violations,
        }
    }
}

/// A positive splitting of the velocity-plane cross term: [`split`](Self::split) reduces
/// the axis diffusions of the plane's coefficients and keeps the off-axis weights,
/// [`apply`](Self::apply) takes the positive off-axis step, and what the split could not
/// carry is [`residual`](Self::residual) (a `D34` for the central difference) on
/// [`violations`](Self::violations) cells.
trait PositiveCross {
    fn split(&mut self, c: &mut PlaneCoeffs, nwh: usize, nwk: usize, dwh: f64, dwk: f64);
    #[allow(clippy::too_many_arguments)]
    fn apply(
        &self,
        plane: &mut [f64],
        nwh: usize,
        nwk: usize,
        dwh: f64,
        dwk: f64,
        dt: f64,
        q: &mut Vec<f64>,
    ) -> usize;
    fn violations(&self) -> usize;
    fn residual(&self) -> &[f64];
}

/// The cell-diagonal stencil ([`split_cross_diffusion_cached`], [`cross_diffusion_diagonal`]).
impl PositiveCross for CrossSplit {
    fn split(&mut self, c: &mut PlaneCoeffs, nwh: usize, nwk: usize, dwh: f64, dwk: f64) {
        split_cross_diffusion_cached(
            nwh, nwk, &c.d34, &mut c.bh, &mut c.dh, &mut c.bk, &mut c.dk, dwh, dwk, self,
        );
    }
    fn apply(
        &self,
        plane: &mut [f64],
        nwh: usize,
        nwk: usize,
        dwh: f64,
        dwk: f64,
        dt: f64,
        q: &mut Vec<f64>,
    ) -> usize {
        cross_diffusion_diagonal(plane, nwh, nwk, self, dwh, dwk, dt, q)
    }
    fn violations(&self) -> usize {
        self.violations
    }
    fn residual(&self) -> &[f64] {
        &self.residual
    }
}

/// Selling's lattice stencil ([`split_lattice`], [`lattice_diffusion`]).
impl PositiveCross for LatticeSplit {
    fn split(&mut self, c: &mut PlaneCoeffs, nwh: usize, nwk: usize, dwh: f64, dwk: f64) {
        split_lattice(
            nwh, nwk, &c.d34, &mut c.bh, &mut c.dh, &mut c.bk, &mut c.dk, dwh, dwk, self,
        );
    }
    fn apply(
        &self,
        plane: &mut [f64],
        nwh: usize,
        nwk: usize,
        _dwh: f64,
        _dwk: f64,
        dt: f64,
        q: &mut Vec<f64>,
    ) -> usize {
        lattice_diffusion(plane, nwh, nwk, self, dt, q)
    }
    fn violations(&self) -> usize {
        self.violations
    }
    fn residual(&self) -> &[f64] {
        &self.residual
    }
}

struct HoWork<'a> {
    drift: PlaneDrift<'a>,
    diff: &'a mut DiffusionWork,
    trans: &'a mut Vec<f64>,
}

/// The drift advection of one velocity plane.
struct PlaneDrift<'a> {
    work: &'a mut DriftWork,
    /// Per velocity axis, the sub-step count of the plane's drifts
    /// ([`advect_drift_kept`]): formed by the first drift advection along the axis, reused
    /// by the second (the reverse half of a Strang step has the same drifts and step).
    substeps: [Option<usize>; 2],
}

impl PlaneDrift<'_> {
    /// [`crate::operator::drift_advection::advect_drift`] along velocity axis `axis`
    /// (0: `omega_h`, 1: `omega_k`) of the plane whose drifts `b` this work was made for.
    #[allow(clippy::too_many_arguments)]
    fn advect(
        &mut self,
        axis: usize,
        p: &mut [f64],
        n: usize,
        nb: usize,
        b: &[f64],
        dw: f64,
        dt: f64,
    ) -> usize {
        advect_drift_kept(p, n, nb, b, dw, dt, &mut self.substeps[axis], self.work)
    }
}

/// `high_order` stages 3 and 4 on one velocity plane: along `omega_h` drift advection
/// then diffusion, then the same along `omega_k`; `reverse` runs the mirror image
/// (`omega_k` diffusion, drift, then `omega_h`), so a forward and a reverse call make a
/// symmetric (Strang) composition. Returns the largest drift sub-step count.
fn ho_drift_diffusion(
    grid: &Grid,
    coeffs: &PlaneCoeffs,
    plane: &mut [f64],
    dt: f64,
    reverse: bool,
    w: &mut HoWork,
) -> usize {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let (dwh, dwk) = (grid.d[2], grid.d[3]);
    let mut ns = 0;
    let mut along_h = |plane: &mut [f64], w: &mut HoWork| {
        if nwh > 1 {
            if reverse {
                diffuse_implicit(plane, nwh, nwk, &coeffs.dh, dwh, dt, w.diff);
                ns = ns.max(w.drift.advect(0, plane, nwh, nwk, &coeffs.bh, dwh, dt));
            } else {
                ns = ns.max(w.drift.advect(0, plane, nwh, nwk, &coeffs.bh, dwh, dt));
                diffuse_implicit(plane, nwh, nwk, &coeffs.dh, dwh, dt, w.diff);
            }
        }
    };
    let along_k = |plane: &mut [f64], w: &mut HoWork| -> usize {
        let mut n = 0;
        if nwk > 1 {
            w.trans.resize(nwh * nwk, 0.0);
            transpose(plane, w.trans, nwh, nwk);
            if reverse {
                diffuse_implicit(w.trans, nwk, nwh, &coeffs.dk, dwk, dt, w.diff);
                n = w.drift.advect(1, w.trans, nwk, nwh, &coeffs.bk, dwk, dt);
            } else {
                n = w.drift.advect(1, w.trans, nwk, nwh, &coeffs.bk, dwk, dt);
                diffuse_implicit(w.trans, nwk, nwh, &coeffs.dk, dwk, dt, w.diff);
            }
            transpose(w.trans, plane, nwk, nwh);
        }
        n
    };
    if reverse {
        let n = along_k(plane, w);
        along_h(plane, w);
        ns.max(n)
    } else {
        along_h(plane, w);
        let n = along_k(plane, w);
        ns.max(n)
    }
}
