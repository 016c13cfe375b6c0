//! What `fpgait check` reports before a solve: stability numbers of the chosen `dt` and
//! the local Péclet range of the model on the grid. Nothing large is allocated.

use rayon::prelude::*;

use crate::model::PlaneCoeffs;
use crate::operator::cross_diffusion::cross_substeps;
use crate::problem::Problem;
use crate::scheme::angle_substeps;

/// Stability and regime numbers of a problem.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Preflight {
    pub cells: usize,
    pub memory_bytes: u64,
    /// Memory of the Chang–Cooper factorizations the solver keeps between steps when it
    /// fits in a quarter of the available memory (the paper scheme on a fixed grid; zero
    /// otherwise), in full: the first step computes them so, and matrices whose lines all
    /// have the same weights are then kept as one line's. Not part of `memory_bytes`,
    /// which is what the solve needs.
    pub factor_bytes: u64,
    /// Largest advection sub-step Courant number.
    pub max_courant: f64,
    /// Most advection sub-steps on any line.
    pub max_advection_substeps: usize,
    /// Largest `|D34|` on the grid and the cross-diffusion sub-steps it needs.
    pub max_abs_d34: f64,
    pub max_cross_substeps: usize,
    /// Range of `|w| = |b| d omega / D` over interior velocity faces with `D > 0`.
    pub peclet_min: f64,
    pub peclet_max: f64,
    /// Fraction of those faces with `|w| > 1` (Chang–Cooper close to upwind).
    pub peclet_fraction_above_1: f64,
    /// Fraction with `|w| > 2`: there the scheme's numerical diffusion (about
    /// `|b| d omega / 2 = D |w| / 2` for upwind-like Chang–Cooper) exceeds the physical one.
    pub peclet_fraction_above_2: f64,
    /// Velocity-cell aspect ratios `dwk / dwh` for which the `high_order` cross-term
    /// splitting is positive at every angle cell: `[max |D34|/D33, min D44/|D34|]`
    /// (empty when `lo > hi`; `[0, inf]` without correlation).
    pub positive_aspect_range: [f64; 2],
    /// The grid's `dwk / dwh`.
    pub aspect: f64,
}

/// Per velocity plane: the numbers `preflight` reduces (Courant and Peclet maxima, sub-step
/// counts, cross-condition counts, velocity-wall drift).
type PlaneReport = (f64, f64, f64, usize, usize, usize, [f64; 2]);

/// Compute the [`Preflight`] numbers for `problem` on `threads` threads.
pub fn preflight(problem: &Problem, threads: usize) -> Preflight {
    let solver_grid = problem.solver_grid();
    let g = &solver_grid;
    let (c, ns) = angle_substeps(g, problem.dt, problem.scheme.cfl_max);
    let [nh, nk, nwh, nwk] = g.n;
    let per_plane: Vec<PlaneReport> = (0..nh * nk)
        .into_par_iter()
        .map_init(
            || PlaneCoeffs::new(g),
            |co, ip| {
                problem.model.fill_velocity_plane(g, ip / nk, ip % nk, co);
                let d34 = co.d34.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let (mut lo, mut hi, mut above, mut count) =
                    (f64::INFINITY, 0.0f64, 0usize, 0usize);
                let mut above2 = 0usize;
                let mut visit = |b: f64, d: f64, dw: f64| {
                    if d > 0.0 {
                        let w = (b * dw / d).abs();
                        lo = lo.min(w);
                        hi = hi.max(w);
                        count += 1;
                        if w > 1.0 {
                            above += 1;
                        }
                        if w > 2.0 {
                            above2 += 1;
                        }
                    }
                };
                for f in 1..nwh {
                    for l in 0..nwk {
                        visit(co.bh[f * nwk + l], co.dh[f * nwk + l], g.d[2]);
                    }
                }
                for f in 1..nwk {
                    for l in 0..nwh {
                        visit(co.bk[f * nwh + l], co.dk[f * nwh + l], g.d[3]);
                    }
                }
                // Admissible aspect ratios on this plane, from the centre-cell D.
                let (th, tk) = (
                    g.centre(crate::grid::Axis::ThetaH, ip / nk),
                    g.centre(crate::grid::Axis::ThetaK, ip % nk),
                );
                let mut ar = [0.0f64, f64::INFINITY];
                for i in 0..nwh {
                    for j in 0..nwk {
                        let x = [
                            th,
                            tk,
                            g.centre(crate::grid::Axis::OmegaH, i),
                            g.centre(crate::grid::Axis::OmegaK, j),
                        ];
                        let d = problem.model.diffusion(x);
                        if d.d34 != 0.0 {
                            ar[0] = ar[0].max(d.d34.abs() / d.d33);
                            ar[1] = ar[1].min(d.d44 / d.d34.abs());
                        }
                    }
                    if !problem.model.diffusion_varies_with_velocity() {
                        break;
                    }
                }
                (d34, lo, hi, above, count, above2, ar)
            },
        )
        .collect();
    let mut d34 = 0.0f64;
    let (mut lo, mut hi, mut above, mut count) = (f64::INFINITY, 0.0f64, 0usize, 0usize);
    let mut above2 = 0usize;
    let mut ar = [0.0f64, f64::INFINITY];
    for (a, b, c, d, e, f, r) in per_plane {
        ar[0] = ar[0].max(r[0]);
        ar[1] = ar[1].min(r[1]);
        above2 += f;
        d34 = d34.max(a);
        lo = lo.min(b);
        hi = hi.max(c);
        above += d;
        count += e;
    }
    let nx = if d34 > 0.0 && nwh > 1 && nwk > 1 {
        cross_substeps(d34, problem.dt, g.d[2], g.d[3])
    } else {
        0
    };
    Preflight {
        cells: g.cells(),
        memory_bytes: g.memory_bytes(threads),
        factor_bytes: if problem.scheme.scheme.keeps_factorizations() && problem.frame.is_none() {
            crate::scheme::VelocityFactors::bytes(g)
        } else {
            0
        },
        max_courant: c,
        max_advection_substeps: ns,
        max_abs_d34: d34,
        max_cross_substeps: nx,
        peclet_min: if count > 0 { lo } else { 0.0 },
        peclet_max: hi,
        peclet_fraction_above_1: if count > 0 {
            above as f64 / count as f64
        } else {
            0.0
        },
        peclet_fraction_above_2: if count > 0 {
            above2 as f64 / count as f64
        } else {
            0.0
        },
        positive_aspect_range: ar,
        aspect: g.d[3] / g.d[2],
    }
}
