//! The angle pass (stages 1–2 of the splitting): advection along `theta_h` and `theta_k`
//! on the `(theta_h, theta_k)` planes of one velocity block at a time, the block's tiles
//! copied into cache-resident scratch. The per-line advection is the scheme's
//! ([`Stages::advect_line`]).

use rayon::prelude::*;

use crate::grid::{Axis, Grid, PageBuf};
use crate::layout::{copy_velocity_block, sum_fixed, Blocking, SyncPtr};
use crate::operator::advection::{n_substeps, AdvectionWork};
use crate::operator::remap::RemapWork;

use super::{AnglePassInfo, SchemeParams};

/// Per-thread scratch of the angle pass.
#[derive(Default)]
pub(crate) struct AngleWork {
    tile: PageBuf,
    ch: Vec<f64>,
    ck: Vec<f64>,
    pub(super) adv: AdvectionWork,
    pub(super) remap: RemapWork,
}

thread_local! {
    // Kept across passes so no pass allocates (and page-faults) fresh buffers; their
    // contents never influence results.
    static ANGLE_WORK: std::cell::RefCell<AngleWork> = std::cell::RefCell::new(AngleWork::default());
}

/// Which angle stages an angle pass runs, in order.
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
    let stages = params.stages();
    let stages = &*stages;
    let [nh, nk, _nwh, _nwk] = grid.n;
    let (nbwh, nbwk) = (blk.n_blocks(2), blk.n_blocks(3));
    let ptr = SyncPtr(p.as_mut_ptr());
    let dv = grid.dv();
    let results: Vec<(f64, f64, f64, usize, [f64; 4])> = (0..nbwh * nbwk)
        .into_par_iter()
        .map(|u| {
            ANGLE_WORK.with_borrow_mut(|wk| {
                let (kb, lb) = (u / nbwk, u % nbwk);
                let (e2, e3) = (blk.ext(2, kb), blk.ext(3, lb));
                let nl = e2 * e3;
                wk.tile.resize(nh * nk * nl);
                let tile = &mut wk.tile;
                // SAFETY: this task alone owns the tiles of velocity block (kb, lb).
                unsafe { copy_velocity_block(blk, ptr.get(), kb, lb, tile, scale, false) };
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
                let mut note = |c: &[f64], n: usize| {
                    for &ci in c {
                        if ci != 0.0 {
                            let ns = stages.angle_substeps(ci);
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
                            wk: &mut AngleWork,
                            e: &mut [f64]|
                 -> usize {
                    let (ns, ex) = stages.advect_line(rows, n, nb, c, periodic, wk);
                    e[0] += ex[0];
                    e[1] += ex[1];
                    ns
                };
                let stage_h = |wk: &mut AngleWork, exit: &mut [f64; 4]| -> usize {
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
                let stage_k = |wk: &mut AngleWork, exit: &mut [f64; 4]| -> usize {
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
                let m_out = sum_fixed(&wk.tile);
                // SAFETY: as for the copy in.
                unsafe { copy_velocity_block(blk, ptr.get(), kb, lb, &mut wk.tile, 1.0, true) };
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
