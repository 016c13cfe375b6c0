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
//! density is stored in 4D tiles ([`crate::layout`]), so both passes read whole,
//! contiguous tiles: the *angle pass* takes all tiles of one velocity block (the
//! `theta_h x theta_k` planes of up to 16 velocity cells, a few hundred KiB), runs stages
//! 1–2 on them in cache with every line vectorized over the block's lanes, and writes
//! them back; the *velocity pass* takes all tiles of one angle block and runs stages 3–5
//! on each of its velocity planes, with coefficients computed per plane by the model. A
//! Lie step therefore reads and writes the density twice (32 bytes per cell).
//! Renormalization (stage 6) is folded into the next read of the density: the factor
//! `1/M` is applied while the angle pass copies the tiles in.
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
use crate::layout::{sum_fixed, sum_min_fixed, Blocking, SyncPtr};
use crate::model::{Model, PlaneCoeffs};
use crate::operator::advection::{advect_periodic_lanes, n_substeps, AdvectionWork};
use crate::operator::chang_cooper::{chang_cooper_implicit, ChangCooperWork};
use crate::operator::cross_diffusion::cross_diffusion_explicit;
use crate::operator::limiter::Limiter;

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

#[derive(Default)]
struct TileWork {
    tile: Vec<f64>,
    ch: Vec<f64>,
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

/// Stages 1–2 on the whole (blocked) density: advect along both angles for `dt`, after
/// multiplying by `scale` (the pending renormalization).
///
/// One task per velocity block `(K, L)`: its tiles are copied into a scratch
/// `theta_h x theta_k x lanes` array (lanes = the block's `(omega_h, omega_k)` cells),
/// advected there with per-lane Courant numbers, and copied back.
pub fn angle_pass(
    grid: &Grid,
    blk: &Blocking,
    p: &mut [f64],
    dt: f64,
    order: AngleOrder,
    scale: f64,
    params: &SchemeParams,
) -> AnglePassInfo {
    assert_eq!(p.len(), grid.cells(), "angle_pass: density length");
    let [nh, nk, _nwh, _nwk] = grid.n;
    let (nbh, nbk, nbwh, nbwk) = (
        blk.n_blocks(0),
        blk.n_blocks(1),
        blk.n_blocks(2),
        blk.n_blocks(3),
    );
    let ptr = SyncPtr(p.as_mut_ptr());
    let dv = grid.dv();
    let results: Vec<(f64, f64, f64, usize)> = (0..nbwh * nbwk)
        .into_par_iter()
        .map(|u| {
            TILE_WORK.with_borrow_mut(|wk| {
                let ptr = ptr;
                let (kb, lb) = (u / nbwk, u % nbwk);
                let (e2, e3) = (blk.ext(2, kb), blk.ext(3, lb));
                let nl = e2 * e3;
                wk.tile.resize(nh * nk * nl, 0.0);
                let tile = &mut wk.tile;
                // Copy in: runs of `nl` lanes per (theta_h, theta_k) cell.
                for ib in 0..nbh {
                    for jb in 0..nbk {
                        let t = [ib, jb, kb, lb];
                        let [e0, e1, _, _] = blk.tile_ext(t);
                        let off = blk.tile_offset(t);
                        // SAFETY: the tile lies in p and belongs to this task only.
                        let src =
                            unsafe { std::slice::from_raw_parts(ptr.0.add(off), e0 * e1 * nl) };
                        for r0 in 0..e0 {
                            for r1 in 0..e1 {
                                let i = ((ib * blk.b[0] + r0) * nk + jb * blk.b[1] + r1) * nl;
                                let run = &src[(r0 * e1 + r1) * nl..(r0 * e1 + r1 + 1) * nl];
                                for (d, &v) in tile[i..i + nl].iter_mut().zip(run) {
                                    *d = v * scale;
                                }
                            }
                        }
                    }
                }
                let m_in = sum_fixed(tile);
                // Courant numbers: theta_h stage over lanes (theta_k, lane), theta_k stage
                // over lanes (lane).
                wk.ch.clear();
                for _ in 0..nk {
                    for l in 0..nl {
                        let wh = grid.centre(Axis::OmegaH, kb * blk.b[2] + l / e3);
                        wk.ch.push(wh * dt / grid.d[0]);
                    }
                }
                wk.ck.clear();
                for l in 0..nl {
                    wk.ck
                        .push(grid.centre(Axis::OmegaK, lb * blk.b[3] + l % e3) * dt / grid.d[1]);
                }
                let (mut maxc, mut maxn) = (0.0f64, 0usize);
                let mut note = |c: &[f64], n: usize| {
                    for &ci in c {
                        if ci != 0.0 {
                            maxc = maxc.max(ci.abs() / n_substeps(ci, params.cfl_max) as f64);
                        }
                    }
                    maxn = maxn.max(n);
                };
                let stage_h = |tile: &mut [f64], adv: &mut AdvectionWork, ch: &[f64]| -> usize {
                    if nh > 1 {
                        advect_periodic_lanes(
                            tile,
                            nh,
                            nk * nl,
                            ch,
                            params.cfl_max,
                            params.limiter,
                            adv,
                        )
                    } else {
                        0
                    }
                };
                let stage_k = |tile: &mut [f64], adv: &mut AdvectionWork, ck: &[f64]| -> usize {
                    let mut n = 0;
                    if nk > 1 {
                        for rows in tile.chunks_exact_mut(nk * nl) {
                            n = advect_periodic_lanes(
                                rows,
                                nk,
                                nl,
                                ck,
                                params.cfl_max,
                                params.limiter,
                                adv,
                            );
                        }
                    }
                    n
                };
                match order {
                    AngleOrder::Forward => {
                        let n = stage_h(tile, &mut wk.adv, &wk.ch);
                        note(&wk.ch[..nl], n);
                        let n = stage_k(tile, &mut wk.adv, &wk.ck);
                        note(&wk.ck, n);
                    }
                    AngleOrder::Reverse => {
                        let n = stage_k(tile, &mut wk.adv, &wk.ck);
                        note(&wk.ck, n);
                        let n = stage_h(tile, &mut wk.adv, &wk.ch);
                        note(&wk.ch[..nl], n);
                    }
                }
                let m_out = sum_fixed(tile);
                for ib in 0..nbh {
                    for jb in 0..nbk {
                        let t = [ib, jb, kb, lb];
                        let [e0, e1, _, _] = blk.tile_ext(t);
                        let off = blk.tile_offset(t);
                        // SAFETY: as for the copy in.
                        let dst =
                            unsafe { std::slice::from_raw_parts_mut(ptr.0.add(off), e0 * e1 * nl) };
                        for r0 in 0..e0 {
                            for r1 in 0..e1 {
                                let i = ((ib * blk.b[0] + r0) * nk + jb * blk.b[1] + r1) * nl;
                                for (d, &v) in dst[(r0 * e1 + r1) * nl..(r0 * e1 + r1 + 1) * nl]
                                    .iter_mut()
                                    .zip(&tile[i..i + nl])
                                {
                                    *d = v;
                                }
                            }
                        }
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
    planes: Vec<f64>,
    coeffs: PlaneCoeffs,
    cc: ChangCooperWork,
    trans: Vec<f64>,
    q: Vec<f64>,
}

/// Copy the velocity planes of angle block `(I, J)` out of the blocked buffer into
/// `planes` (`e0 * e1` planes of `nwh x nwk`, C order), or back when `back` is set.
///
/// # Safety
/// `p` must point to the blocked density of `blk`, and no other task may touch the tiles
/// of angle block `(ib, jb)` meanwhile.
pub(crate) unsafe fn copy_angle_block(
    blk: &Blocking,
    p: *mut f64,
    ib: usize,
    jb: usize,
    planes: &mut [f64],
    back: bool,
) {
    let [_, _, nwh, nwk] = blk.n;
    let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
    let pl = nwh * nwk;
    for kb in 0..blk.n_blocks(2) {
        for lb in 0..blk.n_blocks(3) {
            let t = [ib, jb, kb, lb];
            let [_, _, e2, e3] = blk.tile_ext(t);
            let off = blk.tile_offset(t);
            let tile = std::slice::from_raw_parts_mut(p.add(off), e0 * e1 * e2 * e3);
            for r01 in 0..e0 * e1 {
                for r2 in 0..e2 {
                    let src = (r01 * e2 + r2) * e3;
                    let dst = r01 * pl + (kb * blk.b[2] + r2) * nwk + lb * blk.b[3];
                    // Short runs: a plain loop, not a memcpy call per run.
                    if back {
                        for (t, &v) in tile[src..src + e3].iter_mut().zip(&planes[dst..dst + e3]) {
                            *t = v;
                        }
                    } else {
                        for (d, &v) in planes[dst..dst + e3].iter_mut().zip(&tile[src..src + e3]) {
                            *d = v;
                        }
                    }
                }
            }
        }
    }
}

/// Stages 3–5 on the whole (blocked) density: Chang–Cooper along `omega_h` then
/// `omega_k` for `dt_dd`, cross diffusion for `dt_cross`; with `symmetric`, the
/// Chang–Cooper stages are repeated in reverse order after the cross stage (Strang).
///
/// One task per angle block `(I, J)`: its velocity planes are copied into scratch,
/// each plane gets its coefficients from the model and the three stages, and the planes
/// are copied back.
pub fn velocity_pass(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt_dd: f64,
    dt_cross: f64,
    symmetric: bool,
) -> VelocityPassInfo {
    assert_eq!(p.len(), grid.cells(), "velocity_pass: density length");
    let [_nh, _nk, nwh, nwk] = grid.n;
    let pl = nwh * nwk;
    let (dwh, dwk) = (grid.d[2], grid.d[3]);
    let dv = grid.dv();
    let nbk = blk.n_blocks(1);
    let ptr = SyncPtr(p.as_mut_ptr());
    let results: Vec<(f64, f64, f64, f64, usize)> = (0..blk.n_blocks(0) * nbk)
        .into_par_iter()
        .map(|u| {
            PLANE_WORK.with_borrow_mut(|wk| {
                let ptr = ptr;
                let (ib, jb) = (u / nbk, u % nbk);
                let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
                if wk.grid_n != grid.n {
                    wk.coeffs = PlaneCoeffs::new(grid);
                    wk.grid_n = grid.n;
                }
                wk.planes.resize(e0 * e1 * pl, 0.0);
                // SAFETY: this task alone owns the tiles of angle block (ib, jb).
                unsafe { copy_angle_block(blk, ptr.0, ib, jb, &mut wk.planes, false) };
                let mut acc = (0.0, 0.0, f64::INFINITY, 0.0, 0usize);
                for r01 in 0..e0 * e1 {
                    let (ih, ik) = (ib * blk.b[0] + r01 / e1, jb * blk.b[1] + r01 % e1);
                    let plane = &mut wk.planes[r01 * pl..(r01 + 1) * pl];
                    model.fill_velocity_plane(grid, ih, ik, &mut wk.coeffs);
                    let coeffs = &wk.coeffs;
                    drift_diffusion(grid, coeffs, plane, dt_dd, false, &mut wk.cc, &mut wk.trans);
                    let m_dd = sum_fixed(plane);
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
                        drift_diffusion(
                            grid,
                            coeffs,
                            plane,
                            dt_dd,
                            true,
                            &mut wk.cc,
                            &mut wk.trans,
                        );
                    }
                    let (m_out, mn) = sum_min_fixed(plane);
                    let mut wall = 0.0;
                    if nwh > 1 {
                        wall += sum_fixed(&plane[..nwk]) + sum_fixed(&plane[(nwh - 1) * nwk..]);
                    }
                    if nwk > 1 {
                        for i in 0..nwh {
                            wall += plane[i * nwk] + plane[i * nwk + nwk - 1];
                        }
                    }
                    acc.0 += m_dd;
                    acc.1 += m_out;
                    acc.2 = acc.2.min(mn);
                    acc.3 += wall;
                    acc.4 = acc.4.max(nx);
                }
                // SAFETY: as above.
                unsafe { copy_angle_block(blk, ptr.0, ib, jb, &mut wk.planes, true) };
                acc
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
