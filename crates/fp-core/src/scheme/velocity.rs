//! The velocity pass (stages 3–5 of the splitting): drift, diffusion and the cross term
//! on the `(omega_h, omega_k)` planes of one angle block at a time, with coefficients
//! filled per plane by the model. The per-plane stages are the scheme's
//! ([`Stages::velocity_plane`]).

use rayon::prelude::*;

use crate::grid::{Grid, PageBuf};
use crate::layout::{copy_angle_block, sum_fixed, sum_fixed_by, sum_min_fixed, Blocking, SyncPtr};
use crate::model::{Model, PlaneCoeffs};

use crate::operator::chang_cooper::matrix_len;

use super::{PlaneLu, PlaneScratch, SchemeParams, VelocityPassInfo};

/// What one angle block's planes add to the pass statistics.
#[derive(Clone, Copy)]
struct BlockAcc {
    mass_dd: f64,
    mass_out: f64,
    min_p: f64,
    wall: f64,
    cross_substeps: usize,
    drift_substeps: usize,
    violations: usize,
    negative: f64,
    non_finite: Option<[usize; 4]>,
}

/// Per-thread scratch of the velocity pass.
#[derive(Default)]
struct PlaneWork {
    grid_n: [usize; 4],
    planes: PageBuf,
    coeffs: PlaneCoeffs,
    scratch: PlaneScratch,
}

thread_local! {
    // Kept across passes so no pass allocates fresh buffers; contents never influence
    // results.
    static PLANE_WORK: std::cell::RefCell<PlaneWork> = std::cell::RefCell::new(PlaneWork::default());
}

/// The Chang–Cooper matrices of every velocity plane, as their face weights, kept between
/// velocity passes whose coefficients and drift–diffusion step do not change (a fixed
/// grid and model): each later pass solves with them (a division and
/// eight additions and multiplications per cell and axis) instead of evaluating the
/// model's faces and recomputing the weights (an `expm1` and a division per face),
/// bitwise the same. About 32 bytes per cell.
pub(crate) struct VelocityFactors {
    /// The drift–diffusion step the factorizations are for (`None`: not computed yet).
    dt: Option<f64>,
    /// Every angle block's planes in block order, each plane `[omega_h | omega_k]`, in one
    /// buffer advised as huge pages ([`crate::grid::alloc_density`]).
    buf: Vec<f64>,
    /// Where each block starts in `buf`, and the end.
    starts: Vec<usize>,
    /// The blocking and the plane length (`omega_h` and `omega_k` matrices) `starts` are
    /// for.
    layout: Option<(Blocking, usize)>,
}

impl VelocityFactors {
    /// Bytes the factorizations take on `grid`.
    pub fn bytes(grid: &Grid) -> u64 {
        let [_, _, nwh, nwk] = grid.n;
        (8 * 2 * matrix_len(nwh, nwk) * grid.n[0] * grid.n[1]) as u64
    }

    /// Whether they would take at most a quarter of the memory available now: the rule
    /// by which the solver and the spectral propagator keep them.
    pub fn fit(grid: &Grid) -> bool {
        let avail = crate::grid::available_memory_bytes().unwrap_or(0);
        Self::bytes(grid) <= avail / 4
    }

    /// Empty: computed by the first pass that uses them.
    pub fn new() -> Self {
        VelocityFactors {
            dt: None,
            buf: Vec::new(),
            starts: Vec::new(),
            layout: None,
        }
    }
}

/// Stages 3–5 on the whole (blocked) density: Chang–Cooper along `omega_h` then
/// `omega_k` for `dt_dd`, cross diffusion for `dt_cross`; with `symmetric`, the
/// Chang–Cooper stages are repeated in reverse order after the cross stage (Strang).
///
/// One task per angle block `(I, J)`: its velocity planes are copied into scratch,
/// each plane gets its coefficients from the model and the three stages, and the planes
/// are copied back. The stages are `params.scheme`'s (with `params.cross`).
#[allow(clippy::too_many_arguments)]
pub fn velocity_pass(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt_dd: f64,
    dt_cross: f64,
    symmetric: bool,
    params: &SchemeParams,
) -> VelocityPassInfo {
    velocity_pass_with(
        grid, blk, model, p, dt_dd, dt_cross, symmetric, params, None,
    )
}

/// [`velocity_pass`], with the Chang–Cooper factorizations kept in `factors` (computed by
/// this pass when they are for another step), for the paper's scheme; bitwise the same.
#[allow(clippy::too_many_arguments)]
pub(crate) fn velocity_pass_with(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt_dd: f64,
    dt_cross: f64,
    symmetric: bool,
    params: &SchemeParams,
    factors: Option<&mut VelocityFactors>,
) -> VelocityPassInfo {
    assert_eq!(p.len(), grid.cells(), "velocity_pass: density length");
    let stages = params.stages();
    let stages = &*stages;
    let [_nh, _nk, nwh, nwk] = grid.n;
    let pl = nwh * nwk;
    let dv = grid.dv();
    let nbk = blk.n_blocks(1);
    let ptr = SyncPtr(p.as_mut_ptr());
    let n_blocks = blk.n_blocks(0) * nbk;
    let (fh, fk) = (matrix_len(nwh, nwk), matrix_len(nwk, nwh));
    let mut factors = factors.filter(|_| params.scheme.keeps_factorizations());
    if let Some(f) = factors.as_deref_mut() {
        // A new layout starts afresh: where each block's planes start, and the end.
        if f.layout != Some((*blk, fh + fk)) {
            f.starts = std::iter::once(0)
                .chain((0..n_blocks).scan(0, |end, u| {
                    *end += blk.ext(0, u / nbk) * blk.ext(1, u % nbk) * (fh + fk);
                    Some(*end)
                }))
                .collect();
            f.buf = crate::grid::alloc_density(f.starts[n_blocks]);
            f.layout = Some((*blk, fh + fk));
            f.dt = None;
        }
    }
    let ready = factors.as_ref().is_some_and(|f| f.dt == Some(dt_dd));
    let block = |u: usize, mut lu: Option<&mut [f64]>| {
        PLANE_WORK.with_borrow_mut(|wk| {
            let (ib, jb) = (u / nbk, u % nbk);
            let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
            if wk.grid_n != grid.n {
                wk.coeffs = PlaneCoeffs::new(grid);
                wk.grid_n = grid.n;
            }
            wk.planes.resize(e0 * e1 * pl);
            // SAFETY: this task alone owns the tiles of angle block (ib, jb).
            unsafe { copy_angle_block(blk, ptr.get(), ib, jb, &mut wk.planes, false) };
            let mut acc = BlockAcc {
                mass_dd: 0.0,
                mass_out: 0.0,
                min_p: f64::INFINITY,
                wall: 0.0,
                cross_substeps: 0,
                drift_substeps: 0,
                violations: 0,
                negative: 0.0,
                non_finite: None,
            };
            for r01 in 0..e0 * e1 {
                let (ih, ik) = (ib * blk.b[0] + r01 / e1, jb * blk.b[1] + r01 % e1);
                let plane = &mut wk.planes[r01 * pl..(r01 + 1) * pl];
                if ready {
                    model.fill_cross_plane(grid, ih, ik, &mut wk.coeffs);
                } else {
                    model.fill_velocity_plane(grid, ih, ik, &mut wk.coeffs);
                }
                let lu = lu.as_deref_mut().map(|f| {
                    let (h, k) = f[r01 * (fh + fk)..(r01 + 1) * (fh + fk)].split_at_mut(fh);
                    PlaneLu { h, k, ready }
                });
                let st = stages.velocity_plane(
                    grid,
                    &mut wk.coeffs,
                    plane,
                    dt_dd,
                    dt_cross,
                    symmetric,
                    lu,
                    &mut wk.scratch,
                );
                let (m_dd, nx) = (st.mass_after_drift_diffusion, st.cross_substeps);
                acc.drift_substeps = acc.drift_substeps.max(st.drift_substeps);
                acc.violations += st.violations;
                let (m_out, mn) = sum_min_fixed(plane);
                if !m_out.is_finite() && acc.non_finite.is_none() {
                    let q = plane.iter().position(|v| !v.is_finite()).unwrap_or(0);
                    acc.non_finite = Some([ih, ik, q / nwk, q % nwk]);
                }
                if mn < 0.0 {
                    acc.negative += sum_fixed_by(plane, |v| (-v).max(0.0));
                }
                let mut wall = 0.0;
                if nwh > 1 {
                    wall += sum_fixed(&plane[..nwk]) + sum_fixed(&plane[(nwh - 1) * nwk..]);
                }
                if nwk > 1 {
                    for i in 0..nwh {
                        wall += plane[i * nwk] + plane[i * nwk + nwk - 1];
                    }
                }
                acc.mass_dd += m_dd;
                acc.mass_out += m_out;
                acc.min_p = acc.min_p.min(mn);
                acc.wall += wall;
                acc.cross_substeps = acc.cross_substeps.max(nx);
            }
            // SAFETY: as above.
            unsafe { copy_angle_block(blk, ptr.get(), ib, jb, &mut wk.planes, true) };
            acc
        })
    };
    let results: Vec<BlockAcc> = match factors {
        Some(f) => {
            f.dt = Some(dt_dd);
            let mut parts = Vec::with_capacity(n_blocks);
            let mut rest = &mut f.buf[..];
            for w in f.starts.windows(2) {
                let (part, tail) = rest.split_at_mut(w[1] - w[0]);
                parts.push(part);
                rest = tail;
            }
            parts
                .into_par_iter()
                .enumerate()
                .map(|(u, lu)| block(u, Some(lu)))
                .collect()
        }
        None => (0..n_blocks)
            .into_par_iter()
            .map(|u| block(u, None))
            .collect(),
    };
    let mut info = VelocityPassInfo {
        min_p: f64::INFINITY,
        ..Default::default()
    };
    for a in results {
        info.drift_substeps = info.drift_substeps.max(a.drift_substeps);
        info.cross_positivity_violations += a.violations;
        info.mass_after_drift_diffusion += a.mass_dd;
        info.mass_out += a.mass_out;
        info.min_p = info.min_p.min(a.min_p);
        info.wall_mass += a.wall;
        info.cross_substeps = info.cross_substeps.max(a.cross_substeps);
        info.negative_mass += a.negative;
        info.non_finite = info.non_finite.or(a.non_finite);
    }
    info.mass_after_drift_diffusion *= dv;
    info.mass_out *= dv;
    info.wall_mass *= dv;
    info.negative_mass *= dv;
    info
}
