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
use crate::operator::advection::{advect_lanes, n_substeps, AdvectionWork};
use crate::operator::chang_cooper::{chang_cooper_implicit, ChangCooperWork};
use crate::operator::cross_diffusion::{
    cross_diffusion_diagonal, cross_diffusion_explicit, split_cross_diffusion, CrossSplit,
};
use crate::operator::diffusion::{diffuse_implicit, DiffusionWork};
use crate::operator::drift_advection::{advect_drift, DriftWork};
use crate::operator::lattice_diffusion::{lattice_diffusion, split_lattice, LatticeSplit};
use crate::operator::limiter::Limiter;
use crate::operator::remap::{remap_lanes, RemapWork};

/// Which discretization the stages use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// The paper's scheme (DESIGN §5), reproducible: TVD advection sub-cycled along the
    /// angles, Chang–Cooper implicit Euler along the velocities, explicit central cross
    /// term. Cell values are point values of the density.
    #[default]
    Paper,
    /// Higher accuracy per cost, still conservative and positive: third-order
    /// flux-form semi-Lagrangian remap along the angles ([`remap`]); along each velocity
    /// the drift by third-order upwind-biased advection with SSP-RK2 ([`drift_advection`])
    /// and the diffusion by implicit central differences, Crank–Nicolson where positive
    /// ([`diffusion`]); the cross term split into reduced axis diffusions plus a positive
    /// diagonal diffusion ([`split_cross_diffusion`]); Strang splitting by default. Cell
    /// values are cell averages (initial condition and moments are taken consistently).
    ///
    /// Positivity holds exactly when `|D34| <= D33 dwk/dwh` and `|D34| <= D44 dwh/dwk` at
    /// every cell (otherwise the excess goes through the central mixed difference and
    /// negative values are reported, as for the paper scheme); every other stage is
    /// positive for any `dt`.
    ///
    /// Why these: the paper's error is dominated by Chang–Cooper's upwinding at cell
    /// Péclet numbers of several units and by limiter clipping at the density's peak
    /// (NUMERICS-NOTES). Separating drift from diffusion removes the first; a remap is
    /// exact in time for the constant-per-line angle speed, needs no sub-cycling, and its
    /// positivity-only (FCT) limiter leaves smooth peaks alone, which removes the second.
    /// This is the combination used by transport codes in atmospheric modelling (Lin–Rood
    /// FFSL) and kinetic plasma codes (positivity-limited semi-Lagrangian Vlasov solvers).
    ///
    /// [`remap`]: crate::operator::remap
    /// [`drift_advection`]: crate::operator::drift_advection
    /// [`diffusion`]: crate::operator::diffusion
    HighOrder,
}

impl Scheme {
    /// Whether the density's cell values are cell averages (else point values).
    pub fn cell_averages(self) -> bool {
        self == Scheme::HighOrder
    }
}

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

/// How `high_order` discretizes the correlated part of the velocity diffusion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CrossScheme {
    /// Reduced axis diffusions plus the nearest cell diagonal
    /// ([`split_cross_diffusion`]); positive when the cell aspect ratio suits the
    /// correlation.
    #[default]
    Diagonal,
    /// Selling's lattice decomposition ([`crate::operator::lattice_diffusion`]):
    /// positive for any correlation where one stencil fits the plane. Used on moving
    /// frames, whose cell aspect ratio follows the density rather than the noise.
    Lattice,
}

/// Parameters of the splitting scheme.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchemeParams {
    pub scheme: Scheme,
    pub splitting: Splitting,
    /// Largest Courant number of an advection sub-step (paper: 0.8).
    pub cfl_max: f64,
    pub limiter: Limiter,
    /// Cross-term discretization of `high_order` (ignored by `paper`).
    pub cross: CrossScheme,
}

impl Default for SchemeParams {
    fn default() -> Self {
        SchemeParams {
            scheme: Scheme::Paper,
            splitting: Splitting::Lie,
            cfl_max: 0.8,
            limiter: Limiter::VanLeer,
            cross: CrossScheme::Diagonal,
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
    /// Mass (`sum p dV`) that left through the window edges: `theta_h` lower, upper,
    /// `theta_k` lower, upper (zero on periodic axes).
    pub exit: [f64; 4],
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
    /// Largest number of drift-advection sub-steps on a line (`high_order`).
    pub drift_substeps: usize,
    /// Cells where the positive cross-diffusion splitting did not apply (`high_order`;
    /// summed over planes and stages).
    pub cross_positivity_violations: usize,
}

#[derive(Default)]
struct TileWork {
    tile: Vec<f64>,
    ch: Vec<f64>,
    ck: Vec<f64>,
    adv: AdvectionWork,
    remap: RemapWork,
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
    let results: Vec<(f64, f64, f64, usize, [f64; 4])> = (0..nbwh * nbwk)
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
                    let mut wk_speed = grid.centre(Axis::OmegaK, lb * blk.b[3] + l % e3);
                    if grid.kshear != 0.0 {
                        // Sheared knee velocity of a moving frame: omega_k = v + s omega_h.
                        wk_speed += grid.kshear * grid.centre(Axis::OmegaH, kb * blk.b[2] + l / e3);
                    }
                    wk.ck.push(wk_speed * dt / grid.d[1]);
                }
                let (mut maxc, mut maxn) = (0.0f64, 0usize);
                let remap = params.scheme == Scheme::HighOrder;
                let mut note = |c: &[f64], n: usize| {
                    for &ci in c {
                        if ci != 0.0 {
                            let ns = if remap {
                                1
                            } else {
                                n_substeps(ci, params.cfl_max)
                            };
                            maxc = maxc.max(ci.abs() / ns as f64);
                        }
                    }
                    maxn = maxn.max(n);
                };
                let mut exit = [0.0f64; 4];
                // Advect `rows` (n cells x nb lanes) along its outer axis.
                let line = |rows: &mut [f64],
                            n: usize,
                            nb: usize,
                            c: &[f64],
                            periodic: bool,
                            wk: &mut TileWork,
                            e: &mut [f64]|
                 -> usize {
                    let (ns, ex) = if remap {
                        (1, remap_lanes(rows, n, nb, c, periodic, &mut wk.remap))
                    } else {
                        advect_lanes(
                            rows,
                            n,
                            nb,
                            c,
                            params.cfl_max,
                            params.limiter,
                            periodic,
                            &mut wk.adv,
                        )
                    };
                    e[0] += ex[0];
                    e[1] += ex[1];
                    ns
                };
                let stage_h = |wk: &mut TileWork, exit: &mut [f64; 4]| -> usize {
                    if nh > 1 {
                        let mut tile = std::mem::take(&mut wk.tile);
                        let ch = std::mem::take(&mut wk.ch);
                        let n = line(
                            &mut tile,
                            nh,
                            nk * nl,
                            &ch,
                            grid.periodic[0],
                            wk,
                            &mut exit[0..2],
                        );
                        wk.tile = tile;
                        wk.ch = ch;
                        n
                    } else {
                        0
                    }
                };
                let stage_k = |wk: &mut TileWork, exit: &mut [f64; 4]| -> usize {
                    let mut n = 0;
                    if nk > 1 {
                        let mut tile = std::mem::take(&mut wk.tile);
                        let ck = std::mem::take(&mut wk.ck);
                        for rows in tile.chunks_exact_mut(nk * nl) {
                            n = line(rows, nk, nl, &ck, grid.periodic[1], wk, &mut exit[2..4]);
                        }
                        wk.tile = tile;
                        wk.ck = ck;
                    }
                    n
                };
                match order {
                    AngleOrder::Forward => {
                        let n = stage_h(wk, &mut exit);
                        note(&wk.ch[..nl], n);
                        let n = stage_k(wk, &mut exit);
                        note(&wk.ck, n);
                    }
                    AngleOrder::Reverse => {
                        let n = stage_k(wk, &mut exit);
                        note(&wk.ck, n);
                        let n = stage_h(wk, &mut exit);
                        note(&wk.ch[..nl], n);
                    }
                }
                let tile = &mut wk.tile;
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
                (m_in, m_out, maxc, maxn, exit)
            })
        })
        .collect();
    let mut info = AnglePassInfo::default();
    for (mi, mo, c, n, e) in results {
        info.mass_in += mi;
        info.mass_out += mo;
        info.max_courant = info.max_courant.max(c);
        info.max_substeps = info.max_substeps.max(n);
        for (a, b) in info.exit.iter_mut().zip(e) {
            *a += b;
        }
    }
    info.mass_in *= dv;
    info.mass_out *= dv;
    for e in &mut info.exit {
        *e *= dv;
    }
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
    drift: DriftWork,
    diff: DiffusionWork,
    split: CrossSplit,
    lattice: LatticeSplit,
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
    scheme: Scheme,
) -> VelocityPassInfo {
    velocity_pass_with(
        grid,
        blk,
        model,
        p,
        dt_dd,
        dt_cross,
        symmetric,
        scheme,
        CrossScheme::Diagonal,
    )
}

/// [`velocity_pass`] with the `high_order` cross-term discretization chosen.
#[allow(clippy::too_many_arguments)]
pub fn velocity_pass_with(
    grid: &Grid,
    blk: &Blocking,
    model: &dyn Model,
    p: &mut [f64],
    dt_dd: f64,
    dt_cross: f64,
    symmetric: bool,
    scheme: Scheme,
    cross: CrossScheme,
) -> VelocityPassInfo {
    assert_eq!(p.len(), grid.cells(), "velocity_pass: density length");
    let [_nh, _nk, nwh, nwk] = grid.n;
    let pl = nwh * nwk;
    let (dwh, dwk) = (grid.d[2], grid.d[3]);
    let dv = grid.dv();
    let nbk = blk.n_blocks(1);
    let ptr = SyncPtr(p.as_mut_ptr());
    let results: Vec<(f64, f64, f64, f64, usize, usize, usize)> = (0..blk.n_blocks(0) * nbk)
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
                let mut acc = (0.0, 0.0, f64::INFINITY, 0.0, 0usize, 0usize, 0usize);
                for r01 in 0..e0 * e1 {
                    let (ih, ik) = (ib * blk.b[0] + r01 / e1, jb * blk.b[1] + r01 % e1);
                    let plane = &mut wk.planes[r01 * pl..(r01 + 1) * pl];
                    model.fill_velocity_plane(grid, ih, ik, &mut wk.coeffs);
                    let (m_dd, nx) = match scheme {
                        Scheme::Paper => {
                            let coeffs = &wk.coeffs;
                            drift_diffusion(
                                grid,
                                coeffs,
                                plane,
                                dt_dd,
                                false,
                                &mut wk.cc,
                                &mut wk.trans,
                            );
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
                            (m_dd, nx)
                        }
                        Scheme::HighOrder => {
                            let c = &mut wk.coeffs;
                            match cross {
                                CrossScheme::Diagonal => split_cross_diffusion(
                                    nwh,
                                    nwk,
                                    &c.d34,
                                    &mut c.bh,
                                    &mut c.dh,
                                    &mut c.bk,
                                    &mut c.dk,
                                    dwh,
                                    dwk,
                                    &mut wk.split,
                                ),
                                CrossScheme::Lattice => split_lattice(
                                    nwh,
                                    nwk,
                                    &c.d34,
                                    &mut c.bh,
                                    &mut c.dh,
                                    &mut c.bk,
                                    &mut c.dk,
                                    dwh,
                                    dwk,
                                    &mut wk.lattice,
                                ),
                            }
                            let mut ho = HoWork {
                                drift: &mut wk.drift,
                                diff: &mut wk.diff,
                                trans: &mut wk.trans,
                            };
                            let nd =
                                ho_drift_diffusion(grid, &wk.coeffs, plane, dt_dd, false, &mut ho);
                            let m_dd = sum_fixed(plane);
                            // The positive part of the cross term, then what it cannot
                            // carry by the central mixed difference.
                            let (mut nx, violations, residual) = match cross {
                                CrossScheme::Diagonal => (
                                    cross_diffusion_diagonal(
                                        plane, nwh, nwk, &wk.split, dwh, dwk, dt_cross, &mut wk.q,
                                    ),
                                    wk.split.violations,
                                    &wk.split.residual,
                                ),
                                CrossScheme::Lattice => (
                                    lattice_diffusion(
                                        plane,
                                        nwh,
                                        nwk,
                                        &wk.lattice,
                                        dt_cross,
                                        &mut wk.q,
                                    ),
                                    wk.lattice.violations,
                                    &wk.lattice.residual,
                                ),
                            };
                            if violations > 0 {
                                nx = nx.max(cross_diffusion_explicit(
                                    plane, nwh, nwk, residual, dwh, dwk, dt_cross, &mut wk.q,
                                ));
                                acc.6 += violations;
                            }
                            let nd2 = if symmetric {
                                ho_drift_diffusion(grid, &wk.coeffs, plane, dt_dd, true, &mut ho)
                            } else {
                                0
                            };
                            acc.5 = acc.5.max(nd).max(nd2);
                            (m_dd, nx)
                        }
                    };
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
    for (md, mo, mn, wall, nx, nd, nv) in results {
        info.drift_substeps = info.drift_substeps.max(nd);
        info.cross_positivity_violations += nv;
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

struct HoWork<'a> {
    drift: &'a mut DriftWork,
    diff: &'a mut DiffusionWork,
    trans: &'a mut Vec<f64>,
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
                ns = ns.max(advect_drift(plane, nwh, nwk, &coeffs.bh, dwh, dt, w.drift));
            } else {
                ns = ns.max(advect_drift(plane, nwh, nwk, &coeffs.bh, dwh, dt, w.drift));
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
                n = advect_drift(w.trans, nwk, nwh, &coeffs.bk, dwk, dt, w.drift);
            } else {
                n = advect_drift(w.trans, nwk, nwh, &coeffs.bk, dwk, dt, w.drift);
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
