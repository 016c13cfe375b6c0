//! The velocity pass (stages 3–5 of the splitting): drift, diffusion and the cross term
//! on the `(omega_h, omega_k)` planes of one angle block at a time, with coefficients
//! filled per plane by the model. The per-plane stages are the scheme's
//! ([`Stages::velocity_plane`]).

use rayon::prelude::*;

use crate::grid::{Grid, PageBuf};
use crate::layout::{copy_angle_block, sum_fixed, sum_fixed_by, sum_min_fixed, Blocking, SyncPtr};
use crate::model::{Model, PlaneCoeffs};

use crate::operator::chang_cooper::{matrix_len, shared_matrix_len, shared_weights};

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
    /// The length of the block's kept matrices (after [`compact_block`]).
    kept: usize,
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
///
/// A matrix whose lanes all have the same weights (a drift and diffusion along one
/// velocity that do not depend on the other velocity, as the linear oscillator's) is
/// kept as one lane's weights
/// ([`chang_cooper_solve_shared`](crate::operator::chang_cooper::chang_cooper_solve_shared)):
/// 2 numbers per face instead of 2 per face and lane, and its solve reads no weights per
/// cell. The pass that computes the matrices finds which they are and compacts the
/// buffer (docs/method.md, "The schemes", stage 3).
pub(crate) struct VelocityFactors {
    /// The drift–diffusion step the factorizations are for (`None`: not computed yet).
    dt: Option<f64>,
    /// Every angle block's planes in block order, each plane `[omega_h | omega_k]`, in one
    /// buffer advised as huge pages ([`crate::grid::alloc_density`]); each matrix in full
    /// ([`matrix_len`]) or, where its lanes share their weights, as one lane's
    /// ([`shared_matrix_len`]).
    buf: Vec<f64>,
    /// Where each block starts in `buf`, and the end.
    starts: Vec<usize>,
    /// Per plane, in block order: whether its `omega_h` and `omega_k` matrices are kept as
    /// one lane's weights.
    shared: Vec<[bool; 2]>,
    /// Where each block's planes start in `shared`, and the end.
    plane_starts: Vec<usize>,
    /// The blocking and the full plane length (`omega_h` and `omega_k` matrices) the
    /// factorizations are for.
    layout: Option<(Blocking, usize)>,
}

impl VelocityFactors {
    /// Bytes the factorizations take on `grid` in full, as the pass that computes them
    /// holds them (less afterwards where lines share their matrices).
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
            shared: Vec::new(),
            plane_starts: Vec::new(),
            layout: None,
        }
    }

    /// Whether they hold the factorizations of a step `dt` on the blocking `blk` with full
    /// planes of `plane` values.
    fn ready(&self, blk: &Blocking, plane: usize, dt: f64) -> bool {
        self.dt == Some(dt) && self.layout == Some((*blk, plane))
    }

    /// A fresh buffer of full matrices for the planes of `blk` (`plane` values each), to
    /// be computed by the next pass.
    fn reset(&mut self, blk: &Blocking, plane: usize) {
        let nbk = blk.n_blocks(1);
        let n_blocks = blk.n_blocks(0) * nbk;
        self.plane_starts = std::iter::once(0)
            .chain((0..n_blocks).scan(0, |end, u| {
                *end += blk.ext(0, u / nbk) * blk.ext(1, u % nbk);
                Some(*end)
            }))
            .collect();
        self.starts = self.plane_starts.iter().map(|&q| q * plane).collect();
        self.shared = vec![[false; 2]; self.plane_starts[n_blocks]];
        self.buf = Vec::new();
        self.buf = crate::grid::alloc_density(self.starts[n_blocks]);
        self.layout = Some((*blk, plane));
        self.dt = None;
    }

    /// After the pass that computed them, each block `u` holding its kept matrices in its
    /// first `kept[u]` values ([`compact_block`]): close the gaps between the blocks into a
    /// new buffer when that frees at least half of it (else the gaps stay, unread).
    fn settle(&mut self, kept: &[usize], dt: f64) {
        self.dt = Some(dt);
        let total: usize = kept.iter().sum();
        if 2 * total > self.buf.len() {
            return;
        }
        let mut buf = crate::grid::alloc_density(total);
        let mut end = 0;
        for (u, &len) in kept.iter().enumerate() {
            let s = self.starts[u];
            buf[end..end + len].copy_from_slice(&self.buf[s..s + len]);
            self.starts[u] = end;
            end += len;
        }
        self.starts[kept.len()] = end;
        self.buf = buf;
    }
}

/// The lengths of a plane's `omega_h` and `omega_k` matrices as kept, given whether each
/// is kept as one lane's weights.
fn kept_lens(shared: [bool; 2], nwh: usize, nwk: usize) -> (usize, usize) {
    let len = |s: bool, n: usize, nb: usize| {
        if s {
            shared_matrix_len(n)
        } else {
            matrix_len(n, nb)
        }
    };
    (len(shared[0], nwh, nwk), len(shared[1], nwk, nwh))
}

/// Compact one block's full matrices (`part`, a plane every `matrix_len(nwh, nwk) +
/// matrix_len(nwk, nwh)` values) in place: each plane's matrices follow the previous
/// plane's, the ones whose lanes share their weights (`shared`) as one lane's. Returns
/// the kept length.
fn compact_block(part: &mut [f64], shared: &[[bool; 2]], nwh: usize, nwk: usize) -> usize {
    let (fh, fk) = (matrix_len(nwh, nwk), matrix_len(nwk, nwh));
    let mut one = vec![0.0; shared_matrix_len(nwh.max(nwk))];
    let mut w = 0;
    for (q, &sh) in shared.iter().enumerate() {
        let r = q * (fh + fk);
        // `w <= src` throughout: no matrix grows.
        for (src, full, n, nb, s) in [(r, fh, nwh, nwk, sh[0]), (r + fh, fk, nwk, nwh, sh[1])] {
            if s {
                let one = &mut one[..shared_matrix_len(n)];
                shared_weights(&part[src..src + full], n, nb, one);
                part[w..w + one.len()].copy_from_slice(one);
                w += one.len();
            } else {
                part.copy_within(src..src + full, w);
                w += full;
            }
        }
    }
    w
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
    let ready = factors
        .as_ref()
        .is_some_and(|f| f.ready(blk, fh + fk, dt_dd));
    if let Some(f) = factors.as_deref_mut() {
        if !ready {
            f.reset(blk, fh + fk);
        }
    }
    let block = |u: usize, mut lu: Option<(&mut [f64], &mut [[bool; 2]])>| {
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
                kept: 0,
            };
            // Where the next plane's matrices start in the block's part of the buffer.
            let mut at = 0;
            for r01 in 0..e0 * e1 {
                let (ih, ik) = (ib * blk.b[0] + r01 / e1, jb * blk.b[1] + r01 % e1);
                let plane = &mut wk.planes[r01 * pl..(r01 + 1) * pl];
                if ready {
                    model.fill_cross_plane(grid, ih, ik, &mut wk.coeffs);
                } else {
                    model.fill_velocity_plane(grid, ih, ik, &mut wk.coeffs);
                }
                let lu = lu.as_mut().map(|(f, shared)| {
                    let shared = &mut shared[r01];
                    let (hl, kl) = if ready {
                        kept_lens(*shared, nwh, nwk)
                    } else {
                        (fh, fk)
                    };
                    let (h, k) = f[at..at + hl + kl].split_at_mut(hl);
                    at += hl + kl;
                    PlaneLu {
                        h,
                        k,
                        ready,
                        shared,
                    }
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
            acc.kept = match lu {
                Some((f, shared)) if !ready => compact_block(f, shared, nwh, nwk),
                _ => at,
            };
            acc
        })
    };
    let results: Vec<BlockAcc> = match factors {
        Some(f) => {
            let mut parts = Vec::with_capacity(n_blocks);
            let (mut rest, mut rest_shared) = (&mut f.buf[..], &mut f.shared[..]);
            for (w, q) in f.starts.windows(2).zip(f.plane_starts.windows(2)) {
                let (part, tail) = rest.split_at_mut(w[1] - w[0]);
                let (shared, tail_shared) = rest_shared.split_at_mut(q[1] - q[0]);
                parts.push((part, shared));
                (rest, rest_shared) = (tail, tail_shared);
            }
            let results: Vec<BlockAcc> = parts
                .into_par_iter()
                .enumerate()
                .map(|(u, lu)| block(u, Some(lu)))
                .collect();
            if !ready {
                let kept: Vec<usize> = results.iter().map(|a| a.kept).collect();
                f.settle(&kept, dt_dd);
            }
            results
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Axis;
    use crate::model::linear::LinearModel;
    use crate::solver::gaussian_density;

    /// The linear oscillator with an `omega_k`-dependent `omega_h` drift (and with `both`,
    /// an `omega_h`-dependent `omega_k` drift) on the planes with `theta_h > from` only:
    /// there those matrices' lanes differ; elsewhere every matrix shares its weights.
    struct PartlyShared {
        lin: LinearModel,
        from: f64,
        both: bool,
    }

    impl Model for PartlyShared {
        fn name(&self) -> &str {
            "partly shared"
        }
        fn accel(&self, x: [f64; 4]) -> [f64; 2] {
            let [ah, ak] = self.lin.accel(x);
            let on = (x[0] - self.from).max(0.0);
            let ak = if self.both { ak + 0.3 * x[2] * on } else { ak };
            [ah + 0.4 * x[3] * on, ak]
        }
        fn diffusion(&self, x: [f64; 4]) -> crate::model::VelDiffusion {
            self.lin.diffusion(x)
        }
    }

    /// Velocity passes with kept factorizations, and with changes of step that rebuild
    /// them from their compacted buffer, give bitwise the passes that recompute them; the
    /// matrices whose lanes share their weights are the expected ones, kept as one lane's,
    /// and the buffer is closed up when that frees half of it.
    #[test]
    fn kept_matrices_with_shared_lanes_solve_bitwise_as_recomputed() {
        // Ragged blocks along both angles (4 x 4 angle blocks).
        let grid = Grid::two_dof([7, 6, 9, 8], [-5.0, 5.0], [-4.0, 6.0]).unwrap();
        let blk = Blocking::new(grid.n);
        let (nwh, nwk) = (grid.n[2], grid.n[3]);
        let (fh, fk) = (matrix_len(nwh, nwk), matrix_len(nwk, nwh));
        let (uh, uk) = (shared_matrix_len(nwh), shared_matrix_len(nwk));
        let planes = grid.n[0] * grid.n[1];
        let planes_above = |from: f64| {
            let rows = (0..grid.n[0])
                .filter(|&i| grid.centre(Axis::ThetaH, i) > from)
                .count();
            rows * grid.n[1]
        };
        let lin = LinearModel::reference_oscillator();
        let partly = |from: f64, both: bool| -> Box<dyn Model> {
            Box::new(PartlyShared {
                lin: lin.clone(),
                from,
                both,
            })
        };
        let two_link = crate::model::two_link::TwoLinkModel::preset(
            crate::model::two_link::Preset::Adult,
            75.0,
            1.75,
        );
        // (model, unshared omega_h matrices, unshared omega_k matrices)
        let cases: [(&str, Box<dyn Model>, usize, usize); 4] = [
            ("two_link", Box::new(two_link), planes, planes),
            ("linear", Box::new(lin.clone()), 0, 0),
            ("theta_h > 0", partly(0.0, false), planes_above(0.0), 0),
            (
                "theta_h > -1, both",
                partly(-1.0, true),
                planes_above(-1.0),
                planes_above(-1.0),
            ),
        ];
        let params = SchemeParams::default();
        for (name, model, not_h, not_k) in cases {
            let kept = planes * (uh + uk) + not_h * (fh - uh) + not_k * (fk - uk);
            let full = planes * (fh + fk);
            let expect_len = if 2 * kept > full { full } else { kept };
            for symmetric in [false, true] {
                let p0 = gaussian_density(&grid, [0.3, -0.2, 0.4, 0.5], [0.5, 0.5, 1.5, 1.5]);
                let (mut fresh, mut with) = (p0.clone(), p0);
                let mut factors = VelocityFactors::new();
                for (s, dt) in [0.02, 0.02, 0.02, 0.013, 0.013, 0.02]
                    .into_iter()
                    .enumerate()
                {
                    let (m, p) = (&*model, &params);
                    let a = velocity_pass(&grid, &blk, m, &mut fresh, dt, dt, symmetric, p);
                    let f = Some(&mut factors);
                    let b = velocity_pass_with(&grid, &blk, m, &mut with, dt, dt, symmetric, p, f);
                    assert!(
                        fresh
                            .iter()
                            .zip(&with)
                            .all(|(x, y)| x.to_bits() == y.to_bits()),
                        "{name}, symmetric {symmetric}, pass {s}: kept matrices differ"
                    );
                    assert_eq!(a.mass_out.to_bits(), b.mass_out.to_bits());
                    let unshared = |axis: usize| factors.shared.iter().filter(|s| !s[axis]).count();
                    assert_eq!((unshared(0), unshared(1)), (not_h, not_k), "{name}");
                    assert_eq!(factors.buf.len(), expect_len, "{name}: buffer length");
                    assert_eq!(*factors.starts.last().unwrap(), expect_len);
                }
            }
        }
    }
}
