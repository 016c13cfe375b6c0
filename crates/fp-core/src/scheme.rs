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
//! (`W x n_theta_h x n_theta_k`, a few hundred KiB), runs stages 1–2 on it in cache and
//! writes it back; the *velocity pass* runs stages 3–5 on each contiguous velocity plane,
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
use crate::operator::advection::{advect_periodic, n_substeps, AdvectionWork};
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
    let ptr = SyncPtr(p.as_mut_ptr());
    let plane = nh * nk;
    let dv = grid.dv();
    let results: Vec<(f64, f64, f64, usize)> = (0..units)
        .into_par_iter()
        .map_init(TileWork::default, |wk, u| {
            let ptr = ptr;
            let (ih, ch) = (u / chunks, u % chunks);
            let k0 = ch * TILE_WIDTH;
            let w = TILE_WIDTH.min(nwk - k0);
            wk.tile.resize(w * plane, 0.0);
            let tile = &mut wk.tile;
            // Gather tile[l][th][tk] = scale * p[th, tk, ih, k0 + l].
            let mut m_in = 0.0;
            for a in 0..nh {
                for b in 0..nk {
                    let base = ((a * nk + b) * nwh + ih) * nwk + k0;
                    for l in 0..w {
                        // SAFETY: base + l < cells and belongs to this unit only.
                        let v = unsafe { *ptr.0.add(base + l) } * scale;
                        tile[l * plane + a * nk + b] = v;
                    }
                }
            }
            for l in 0..w {
                m_in += tile[l * plane..(l + 1) * plane].iter().sum::<f64>();
            }
            let wh = grid.centre(Axis::OmegaH, ih);
            let ch_h = wh * dt / grid.d[0];
            let mut maxc: f64 = 0.0;
            let mut maxn = 0usize;
            let mut stage_h = |tile: &mut [f64], adv: &mut AdvectionWork| {
                if nh > 1 {
                    for l in 0..w {
                        let n = advect_periodic(
                            &mut tile[l * plane..(l + 1) * plane],
                            nh,
                            nk,
                            ch_h,
                            params.cfl_max,
                            params.limiter,
                            adv,
                        );
                        if n > 0 {
                            maxc = maxc.max(ch_h.abs() / n as f64);
                            maxn = maxn.max(n);
                        }
                    }
                }
            };
            let mut maxc_k: f64 = 0.0;
            let mut maxn_k = 0usize;
            let mut stage_k = |tile: &mut [f64], adv: &mut AdvectionWork| {
                if nk > 1 {
                    for l in 0..w {
                        let wkv = grid.centre(Axis::OmegaK, k0 + l);
                        let ck = wkv * dt / grid.d[1];
                        let pl = &mut tile[l * plane..(l + 1) * plane];
                        let mut n = 0;
                        for row in pl.chunks_exact_mut(nk) {
                            n = advect_periodic(
                                row,
                                nk,
                                1,
                                ck,
                                params.cfl_max,
                                params.limiter,
                                adv,
                            );
                        }
                        if n > 0 {
                            maxc_k = maxc_k.max(ck.abs() / n as f64);
                            maxn_k = maxn_k.max(n);
                        }
                    }
                }
            };
            match order {
                AngleOrder::Forward => {
                    stage_h(tile, &mut wk.adv);
                    stage_k(tile, &mut wk.adv);
                }
                AngleOrder::Reverse => {
                    stage_k(tile, &mut wk.adv);
                    stage_h(tile, &mut wk.adv);
                }
            }
            let mut m_out = 0.0;
            for l in 0..w {
                m_out += tile[l * plane..(l + 1) * plane].iter().sum::<f64>();
            }
            for a in 0..nh {
                for b in 0..nk {
                    let base = ((a * nk + b) * nwh + ih) * nwk + k0;
                    for l in 0..w {
                        // SAFETY: as for the gather.
                        unsafe { *ptr.0.add(base + l) = tile[l * plane + a * nk + b] };
                    }
                }
            }
            (m_in, m_out, maxc.max(maxc_k), maxn.max(maxn_k))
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

#[derive(Default)]
struct PlaneWork {
    coeffs: Option<PlaneCoeffs>,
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
        .map_init(PlaneWork::default, |wk, (ip, plane)| {
            let coeffs = wk.coeffs.get_or_insert_with(|| PlaneCoeffs::new(grid));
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
                wall +=
                    plane[..nwk].iter().sum::<f64>() + plane[(nwh - 1) * nwk..].iter().sum::<f64>();
            }
            if nwk > 1 {
                for i in 0..nwh {
                    wall += plane[i * nwk] + plane[i * nwk + nwk - 1];
                }
            }
            (m_dd, m_out, mn, wall, nx)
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
