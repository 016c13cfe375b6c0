//! One time step of the directional splitting (DESIGN §5), organised in two cache-sized
//! passes over the density.
//!
//! **Lie–Trotter** (the paper's scheme), one step `dt`:
//!
//! 1. advect along `theta_h` with speed `omega_h` ([`advection`]), sub-cycled per line;
//! 2. advect along `theta_k` with speed `omega_k`, the same way;
//! 3. Chang–Cooper implicit drift–diffusion along `omega_h` ([`chang_cooper`]);
//! 4. the same along `omega_k`;
//! 5. explicit cross diffusion `D34` ([`cross_diffusion`]), sub-cycled;
//! 6. renormalize to unit mass.
//!
//! **Strang** (`splitting = "strang"`): stages 1–4 for `dt/2`, stage 5 for `dt`, stages
//! 4–1 for `dt/2`, then 6.
//!
//! **Passes.** Stages 1–2 only move mass within `(theta_h, theta_k)` planes at fixed
//! velocities; stages 3–5 only within `(omega_h, omega_k)` planes at fixed angles. The
//! *angle pass* gathers a tile of [`TILE_WIDTH`] `omega_k` values at one `omega_h`
//! (`n_theta_h x n_theta_k x W`, a few hundred KiB: the gather copies contiguous runs and
//! both advection stages vectorize over the innermost lanes), runs stages 1–2 on it in
//! cache and writes it back; the *velocity pass* runs stages 3–5 on each contiguous velocity plane,
//! with coefficients computed per plane by the model. A Lie step therefore reads and
//! writes the density twice (32 bytes per cell). Renormalization (stage 6) is folded into
//! the next read of the density: the factor `1/M` is applied while gathering.
//!
//! Every line is processed with the same arithmetic regardless of which thread runs it,
//! and every sum is taken in a fixed order (per tile or plane, then over tiles or planes
//! in index order), so a step is bitwise identical on any number of threads.
//!
//! [`advection`]: crate::operator::advection
//! [`chang_cooper`]: crate::operator::chang_cooper
//! [`cross_diffusion`]: crate::operator::cross_diffusion

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::model::{Model, PlaneCoeffs};
use crate::operator::advection::{
    advect_periodic, advect_periodic_lanes, n_substeps, AdvectionWork,
};
use crate::operator::chang_cooper::{chang_cooper_implicit, ChangCooperWork};
use crate::operator::cross_diffusion::cross_diffusion_explicit;
use crate::operator::limiter::Limiter;

/// `omega_k` cells per angle-pass tile (one 64-byte cache line of `f64`).
pub const TILE_WIDTH: usize = 8;

/// Operator-splitting order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Splitting {
    /// Lie–Trotter, first order (the paper).
    #[default]
    Lie,
    /// Strang, symmetric: second order in `dt` for smooth problems.
    Strang,
}

/// Parameters of the splitting scheme.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchemeParams {
    pub splitting: Splitting,
    /// Largest Courant number of an advection sub-step (paper: 0.8).
    pub cfl_max: f64,
    pub limiter: Limiter,
}

impl Default for SchemeParams {
    fn default() -> Self {
        SchemeParams {
            splitting: Splitting::Lie,
            cfl_max: 0.8,
            limiter: Limiter::VanLeer,
        }
    }
}

/// Statistics of an angle pass.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AnglePassInfo {
    /// `sum p dV` entering the pass (after the pending renormalization).
    pub mass_in: f64,
    /// `sum p dV` leaving the pass.
    pub mass_out: f64,
    /// Largest sub-step Courant number.
    pub max_courant: f64,
    /// Largest number of advection sub-steps on a line (either angle).
    pub max_substeps: usize,
}

/// Statistics of a velocity pass.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VelocityPassInfo {
    /// `sum p dV` after the Chang–Cooper stages (before cross diffusion).
    pub mass_after_drift_diffusion: f64,
    /// `sum p dV` leaving the pass (before renormalization).
    pub mass_out: f64,
    /// Smallest density value leaving the pass.
    pub min_p: f64,
    /// Mass in the outermost cells of either velocity axis (a domain-too-small alarm).
    pub wall_mass: f64,
    /// Largest number of cross-diffusion sub-steps on a plane.
    pub cross_substeps: usize,
}

#[derive(Clone, Copy)]
struct SyncPtr(*mut f64);
// SAFETY: the angle pass hands each task a disjoint set of indices (one omega_h value
// and one omega_k chunk); no two tasks read or write the same element.
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}

#[derive(Default)]
struct TileWork {
    tile: Vec<f64>,
    ck: Vec<f64>,
    adv: AdvectionWork,
}

/// Which angle stages an angle pass runs, in order, with their time steps.
#[derive(Debug, Clone, Copy)]
pub enum AngleOrder {
    /// `theta_h` then `theta_k`.
    Forward,
    /// `theta_k` then `theta_h` (second half of a Strang step).
    Reverse,
}

/// Stages 1–2 on the whole density: advect along both angles for `dt`, after
/// multiplying by `scale` (the pending renormalization).
pub fn angle_pass(
    grid: &Grid,
    p: &mut [f64],
    dt: f64,
    order: AngleOrder,
    scale: f64,
    params: &SchemeParams,
) -> AnglePassInfo {
    assert_eq!(p.len(), grid.cells(), "angle_pass: density length");
    let [nh, nk, nwh, nwk] = grid.n;
    let chunks = nwk.div_ceil(TILE_WIDTH);
    let units = nwh * chunks;
    let len = p.len();
    let ptr = SyncPtr(p.as_mut_ptr());
    let plane = nh * nk;
    let dv = grid.dv();
    let results: Vec<(f64, f64, f64, usize)> = (0..units)
        .into_par_iter()
        .map(|u| {
            TILE_WORK.with_borrow_mut(|wk| {
                let ptr = ptr;
                let (ih, ch) = (u / chunks, u % chunks);
                let k0 = ch * TILE_WIDTH;
                let w = TILE_WIDTH.min(nwk - k0);
                wk.tile.resize(w * plane, 0.0);
                let tile = &mut wk.tile;
                // Gather tile[th][tk][l] = scale * p[th, tk, ih, k0 + l] (runs of w values).
                let stride = nwh * nwk;
                for (ab, run) in tile.chunks_exact_mut(w).enumerate() {
                    let base = (ab * nwh + ih) * nwk + k0;
                    prefetch(ptr.0, base + PREFETCH_AHEAD * stride, len);
                    // SAFETY: base..base + w lies in p and belongs to this unit only.
                    let src = unsafe { std::slice::from_raw_parts(ptr.0.add(base), w) };
                    for (t, &v) in run.iter_mut().zip(src) {
                        *t = v * scale;
                    }
                }
                let m_in: f64 = tile.iter().sum();
                let wh = grid.centre(Axis::OmegaH, ih);
                let ch_h = wh * dt / grid.d[0];
                wk.ck.clear();
                wk.ck
                    .extend((0..w).map(|l| grid.centre(Axis::OmegaK, k0 + l) * dt / grid.d[1]));
                let (mut maxc, mut maxn) = (0.0f64, 0usize);
                let stage_h = |tile: &mut [f64],
                               adv: &mut AdvectionWork,
                               maxc: &mut f64,
                               maxn: &mut usize| {
                    if nh > 1 {
                        let n = advect_periodic(
                            tile,
                            nh,
                            nk * w,
                            ch_h,
                            params.cfl_max,
                            params.limiter,
                            adv,
                        );
                        if n > 0 {
                            *maxc = maxc.max(ch_h.abs() / n as f64);
                            *maxn = (*maxn).max(n);
                        }
                    }
                };
                let stage_k = |tile: &mut [f64],
                               adv: &mut AdvectionWork,
                               ck: &[f64],
                               maxc: &mut f64,
                               maxn: &mut usize| {
                    if nk > 1 {
                        let mut n = 0;
                        for rows in tile.chunks_exact_mut(nk * w) {
                            n = advect_periodic_lanes(
                                rows,
                                nk,
                                w,
                                ck,
                                params.cfl_max,
                                params.limiter,
                                adv,
                            );
                        }
                        for &c in ck {
                            if c != 0.0 {
                                *maxc = maxc.max(c.abs() / n_substeps(c, params.cfl_max) as f64);
                            }
                        }
                        *maxn = (*maxn).max(n);
                    }
                };
                match order {
                    AngleOrder::Forward => {
                        stage_h(tile, &mut wk.adv, &mut maxc, &mut maxn);
                        stage_k(tile, &mut wk.adv, &wk.ck, &mut maxc, &mut maxn);
                    }
                    AngleOrder::Reverse => {
                        stage_k(tile, &mut wk.adv, &wk.ck, &mut maxc, &mut maxn);
                        stage_h(tile, &mut wk.adv, &mut maxc, &mut maxn);
                    }
                }
                let m_out: f64 = tile.iter().sum();
                for (ab, run) in tile.chunks_exact(w).enumerate() {
                    let base = (ab * nwh + ih) * nwk + k0;
                    prefetch(ptr.0, base + PREFETCH_AHEAD * stride, len);
                    // SAFETY: as for the gather.
                    let dst = unsafe { std::slice::from_raw_parts_mut(ptr.0.add(base), w) };
                    for (d, &v) in dst.iter_mut().zip(run) {
                        *d = v;
                    }
                }
                (m_in, m_out, maxc, maxn)
            })
        })
        .collect();
    let mut info = AnglePassInfo::default();
    for (mi, mo, c, n) in results {
        info.mass_in += mi;
        info.mass_out += mo;
        info.max_courant = info.max_courant.max(c);
        info.max_substeps = info.max_substeps.max(n);
    }
    info.mass_in *= dv;
    info.mass_out *= dv;
    info
}

/// How many strided runs ahead the angle pass prefetches (its reads jump by one
/// velocity plane, which hardware prefetchers do not follow).
const PREFETCH_AHEAD: usize = 64;

#[inline(always)]
fn prefetch(p: *const f64, idx: usize, len: usize) {
    #[cfg(target_arch = "x86_64")]
    if idx < len {
        // SAFETY: a prefetch of an in-bounds address has no architectural effect.
        unsafe {
            std::arch::x86_64::_mm_prefetch(
                p.add(idx) as *const i8,
                std::arch::x86_64::_MM_HINT_T0,
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (p, idx, len);
}

/// Largest sub-step Courant number and sub-step count the angle stages will use for a
/// step `dt` (what `fpgait check` prints).
pub fn angle_substeps(grid: &Grid, dt: f64, cfl_max: f64) -> (f64, usize) {
    let mut c: f64 = 0.0;
    let mut n = 1;
    for (ax, vel) in [(0usize, Axis::OmegaH), (1, Axis::OmegaK)] {
        if grid.n[ax] < 2 {
            continue;
        }
        for j in 0..grid.n[vel as usize] {
            let cc = grid.centre(vel, j) * dt / grid.d[ax];
            let ns = n_substeps(cc, cfl_max);
            c = c.max(cc.abs() / ns as f64);
            n = n.max(ns);
        }
    }
    (c, n)
}

thread_local! {
    // Per-thread workspaces, kept across passes so no pass allocates (and page-faults)
    // fresh buffers. Their contents never influence results.
    static TILE_WORK: std::cell::RefCell<TileWork> = std::cell::RefCell::new(TileWork::default());
    static PLANE_WORK: std::cell::RefCell<PlaneWork> = std::cell::RefCell::new(PlaneWork::default());
}

#[derive(Default)]
struct PlaneWork {
    grid_n: [usize; 4],
    coeffs: PlaneCoeffs,
    cc: ChangCooperWork,
    trans: Vec<f64>,
    q: Vec<f64>,
}

/// Stages 3–5 on the whole density: Chang–Cooper along `omega_h` then `omega_k` for
/// `dt_dd`, cross diffusion for `dt_cross`; with `symmetric`, the Chang–Cooper stages are
/// repeated in reverse order after the cross stage (Strang).
pub fn velocity_pass(
    grid: &Grid,
    model: &dyn Model,
    p: &mut [f64],
    dt_dd: f64,
    dt_cross: f64,
    symmetric: bool,
) -> VelocityPassInfo {
    assert_eq!(p.len(), grid.cells(), "velocity_pass: density length");
    let [_nh, nk, nwh, nwk] = grid.n;
    let pl = nwh * nwk;
    let (dwh, dwk) = (grid.d[2], grid.d[3]);
    let dv = grid.dv();
    let results: Vec<(f64, f64, f64, f64, usize)> = p
        .par_chunks_mut(pl)
        .enumerate()
        .map(|(ip, plane)| {
            PLANE_WORK.with_borrow_mut(|wk| {
                if wk.grid_n != grid.n {
                    wk.coeffs = PlaneCoeffs::new(grid);
                    wk.grid_n = grid.n;
                }
                let coeffs = &mut wk.coeffs;
                model.fill_velocity_plane(grid, ip / nk, ip % nk, coeffs);
                let coeffs = &*coeffs;
                drift_diffusion(grid, coeffs, plane, dt_dd, false, &mut wk.cc, &mut wk.trans);
                let m_dd: f64 = plane.iter().sum();
                let nx = cross_diffusion_explicit(
                    plane,
                    nwh,
                    nwk,
                    &coeffs.d34,
                    dwh,
                    dwk,
                    dt_cross,
                    &mut wk.q,
                );
                if symmetric {
                    drift_diffusion(grid, coeffs, plane, dt_dd, true, &mut wk.cc, &mut wk.trans);
                }
                let mut m_out = 0.0;
                let mut mn = f64::INFINITY;
                for &v in plane.iter() {
                    m_out += v;
                    mn = mn.min(v);
                }
                let mut wall = 0.0;
                if nwh > 1 {
                    wall += plane[..nwk].iter().sum::<f64>()
                        + plane[(nwh - 1) * nwk..].iter().sum::<f64>();
                }
                if nwk > 1 {
                    for i in 0..nwh {
                        wall += plane[i * nwk] + plane[i * nwk + nwk - 1];
                    }
                }
                (m_dd, m_out, mn, wall, nx)
            })
        })
        .collect();
    let mut info = VelocityPassInfo {
        min_p: f64::INFINITY,
        ..Default::default()
    };
    for (md, mo, mn, wall, nx) in results {
        info.mass_after_drift_diffusion += md;
        info.mass_out += mo;
        info.min_p = info.min_p.min(mn);
        info.wall_mass += wall;
        info.cross_substeps = info.cross_substeps.max(nx);
    }
    info.mass_after_drift_diffusion *= dv;
    info.mass_out *= dv;
    info.wall_mass *= dv;
    info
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

/// `dst (cols x rows) = src (rows x cols)^T`, both row-major.
fn transpose(src: &[f64], dst: &mut [f64], rows: usize, cols: usize) {
    const B: usize = 8;
    for i0 in (0..rows).step_by(B) {
        for j0 in (0..cols).step_by(B) {
            for i in i0..(i0 + B).min(rows) {
                for j in j0..(j0 + B).min(cols) {
                    dst[j * rows + i] = src[i * cols + j];
                }
            }
        }
    }
}
