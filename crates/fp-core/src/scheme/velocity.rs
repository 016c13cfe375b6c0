//! The velocity pass (stages 3–5 of the splitting): drift, diffusion and the cross term
//! on the `(omega_h, omega_k)` planes of one angle block at a time, with coefficients
//! filled per plane by the model. The per-plane stages are the scheme's
//! ([`Stages::velocity_plane`]).

use rayon::prelude::*;

use crate::grid::Grid;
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
    planes: Vec<f64>,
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
///
/// **Shared matrices.** Planes often have the same matrix along an axis: the drift along
/// `omega_h` of the linear model depends on `theta_h` and `omega_h` only, so every plane
/// of one `theta_h` solves the same systems along `omega_h`. After the pass that computes
/// them, the matrices equal bit for bit to an earlier plane's are stored once
/// ([`SharedFactors`]), so later passes read a few distinct matrices, which stay in
/// cache, instead of streaming one per plane from memory (the linear model at 64^4: 128
/// matrices, 8.5 MB, instead of 8192, 545 MB). Where fewer than half of them repeat (the
/// two-link leg, whose drift couples all four coordinates) they are kept per plane.
pub(crate) struct VelocityFactors {
    /// The drift–diffusion step the factorizations are for (`None`: not computed yet).
    dt: Option<f64>,
    /// One buffer per angle block: its planes in order, each `[omega_h | omega_k]`
    /// (empty once they are shared).
    blocks: Vec<Vec<f64>>,
    shared: Option<SharedFactors>,
}

/// Kept matrices with repeats stored once: the distinct matrices along `omega_h` and
/// along `omega_k` in order of first appearance, and for each angle block and plane the
/// index of its own.
struct SharedFactors {
    h: Vec<f64>,
    k: Vec<f64>,
    of: Vec<Vec<[u32; 2]>>,
}

/// Distinct matrices of one length, found by a hash of their bits and then compared bit
/// for bit (so equal means identical, `-0.0` and NaN payloads included).
struct Pool {
    len: usize,
    data: Vec<f64>,
    seen: std::collections::HashMap<u64, Vec<u32>>,
}

impl Pool {
    fn new(len: usize) -> Self {
        Pool {
            len,
            data: Vec::new(),
            seen: std::collections::HashMap::new(),
        }
    }

    /// The index of `m` (hash `hash`), added when it is new.
    fn index(&mut self, m: &[f64], hash: u64) -> u32 {
        let same = |a: &[f64]| a.iter().zip(m).all(|(x, y)| x.to_bits() == y.to_bits());
        let ids = self.seen.entry(hash).or_default();
        for &i in ids.iter() {
            let i0 = i as usize * self.len;
            if same(&self.data[i0..i0 + self.len]) {
                return i;
            }
        }
        let i = (self.data.len() / self.len) as u32;
        self.data.extend_from_slice(m);
        ids.push(i);
        i
    }

    fn count(&self) -> usize {
        self.data.len() / self.len
    }
}

/// A hash of the bits of `m` (four interleaved multiply–xor chains, then mixed).
fn bits_hash(m: &[f64]) -> u64 {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut h = [1u64, 2, 3, 4];
    let mut chunks = m.chunks_exact(4);
    for c in &mut chunks {
        for (h, x) in h.iter_mut().zip(c) {
            *h = (*h ^ x.to_bits()).wrapping_mul(K);
        }
    }
    for (h, x) in h.iter_mut().zip(chunks.remainder()) {
        *h = (*h ^ x.to_bits()).wrapping_mul(K);
    }
    h.iter().fold(m.len() as u64, |a, &b| {
        (a.rotate_left(23) ^ b).wrapping_mul(K)
    })
}

impl VelocityFactors {
    /// Bytes the factorizations take on `grid` while they are computed (and afterwards,
    /// unless they are shared).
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
            blocks: Vec::new(),
            shared: None,
        }
    }

    /// Store the matrices that repeat once ([`SharedFactors`]), if at least half of them
    /// do; `fh`, `fk`: the lengths of a plane's matrices along `omega_h`, `omega_k`.
    fn share(&mut self, fh: usize, fk: usize) {
        let hashes: Vec<Vec<[u64; 2]>> = self
            .blocks
            .par_iter()
            .map(|b| {
                b.chunks_exact(fh + fk)
                    .map(|m| [bits_hash(&m[..fh]), bits_hash(&m[fh..])])
                    .collect()
            })
            .collect();
        let planes: usize = hashes.iter().map(Vec::len).sum();
        let (mut ph, mut pk) = (Pool::new(fh), Pool::new(fk));
        let mut of = Vec::with_capacity(self.blocks.len());
        for (b, hs) in self.blocks.iter().zip(&hashes) {
            let mut ids = Vec::with_capacity(hs.len());
            for (m, h) in b.chunks_exact(fh + fk).zip(hs) {
                ids.push([ph.index(&m[..fh], h[0]), pk.index(&m[fh..], h[1])]);
            }
            if ph.count() + pk.count() > planes {
                return;
            }
            of.push(ids);
        }
        self.blocks = Vec::new();
        self.shared = Some(SharedFactors {
            h: ph.data,
            k: pk.data,
            of,
        });
    }

    /// How many distinct matrices of lengths `fh`, `fk` are kept along `omega_h` and
    /// `omega_k`, when they are shared.
    #[cfg(test)]
    fn distinct(&self, fh: usize, fk: usize) -> Option<[usize; 2]> {
        self.shared
            .as_ref()
            .map(|s| [s.h.len() / fh, s.k.len() / fk])
    }
}

/// Where one angle block's planes find their kept matrices in a velocity pass.
enum BlockLu<'a> {
    None,
    /// To be computed into the block's buffer.
    Fill(&'a mut Vec<f64>),
    /// Kept in the block's buffer.
    Kept(&'a [f64]),
    Shared(&'a SharedFactors),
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
    let factors = factors.filter(|_| params.scheme.keeps_factorizations());
    let ready = factors.as_ref().is_some_and(|f| f.dt == Some(dt_dd));
    let block = |u: usize, mut lu: BlockLu| {
        PLANE_WORK.with_borrow_mut(|wk| {
            let (ib, jb) = (u / nbk, u % nbk);
            let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
            if wk.grid_n != grid.n {
                wk.coeffs = PlaneCoeffs::new(grid);
                wk.grid_n = grid.n;
            }
            wk.planes.resize(e0 * e1 * pl, 0.0);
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
                let at = r01 * (fh + fk)..(r01 + 1) * (fh + fk);
                let lu = match &mut lu {
                    BlockLu::None => None,
                    BlockLu::Fill(f) => {
                        let (h, k) = f[at].split_at_mut(fh);
                        Some(PlaneLu::Fill {
                            h,
                            k,
                            filled: false,
                        })
                    }
                    BlockLu::Kept(f) => {
                        let (h, k) = f[at].split_at(fh);
                        Some(PlaneLu::Kept { h, k })
                    }
                    BlockLu::Shared(s) => {
                        let [ih, ik] = s.of[u][r01].map(|i| i as usize);
                        Some(PlaneLu::Kept {
                            h: &s.h[ih * fh..(ih + 1) * fh],
                            k: &s.k[ik * fk..(ik + 1) * fk],
                        })
                    }
                };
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
        Some(f) if ready => match &f.shared {
            Some(s) => (0..n_blocks)
                .into_par_iter()
                .map(|u| block(u, BlockLu::Shared(s)))
                .collect(),
            None => f
                .blocks
                .par_iter()
                .enumerate()
                .map(|(u, lu)| block(u, BlockLu::Kept(lu)))
                .collect(),
        },
        Some(f) => {
            f.shared = None;
            if f.blocks.len() != n_blocks {
                f.blocks = (0..n_blocks)
                    .map(|u| vec![0.0; blk.ext(0, u / nbk) * blk.ext(1, u % nbk) * (fh + fk)])
                    .collect();
            }
            f.dt = Some(dt_dd);
            let r = f
                .blocks
                .par_iter_mut()
                .enumerate()
                .map(|(u, lu)| block(u, BlockLu::Fill(lu)))
                .collect();
            f.share(fh, fk);
            r
        }
        None => (0..n_blocks)
            .into_par_iter()
            .map(|u| block(u, BlockLu::None))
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

#[cfg(test)]
mod tests {
    use super::{velocity_pass, velocity_pass_with, VelocityFactors};
    use crate::grid::Grid;
    use crate::layout::Blocking;
    use crate::model::linear::LinearModel;
    use crate::model::two_link::{Preset, TwoLinkModel};
    use crate::model::Model;
    use crate::operator::chang_cooper::matrix_len;
    use crate::scheme::SchemeParams;
    use crate::solver::gaussian_density;

    /// The linear model's planes share their matrices along each velocity (one per
    /// `theta_h` along `omega_h`, one per `theta_k` along `omega_k`); the two-link leg's
    /// do not, and stay per plane. Either way the passes that reuse them are bitwise the
    /// passes that recompute everything.
    #[test]
    fn repeated_matrices_are_kept_once_and_solve_the_same() {
        let grid = Grid::two_dof([10, 9, 12, 11], [-5.0, 5.0], [-6.0, 8.0]).unwrap();
        let blk = Blocking::new(grid.n);
        let (fh, fk) = (matrix_len(12, 11), matrix_len(11, 12));
        let linear: Box<dyn Model> = Box::new(LinearModel::reference_oscillator());
        let two_link: Box<dyn Model> = Box::new(TwoLinkModel::preset(Preset::Adult, 75.0, 1.75));
        for (model, distinct) in [(linear, Some([10, 9])), (two_link, None)] {
            let params = SchemeParams::default();
            let p0 = gaussian_density(&grid, [0.3, 0.2, 1.0, 0.5], [0.5, 0.5, 1.0, 1.0]);
            let mut a = vec![0.0; p0.len()];
            blk.to_blocked(&p0, &mut a);
            let mut b = a.clone();
            let mut f = VelocityFactors::new();
            for pass in 0..3 {
                velocity_pass(&grid, &blk, &*model, &mut a, 0.01, 0.01, pass == 1, &params);
                let mut fb = Some(&mut f);
                velocity_pass_with(
                    &grid,
                    &blk,
                    &*model,
                    &mut b,
                    0.01,
                    0.01,
                    pass == 1,
                    &params,
                    fb.take(),
                );
                assert_eq!(f.distinct(fh, fk), distinct, "{}", model.name());
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "{} pass {pass}", model.name());
            }
        }
    }
}
