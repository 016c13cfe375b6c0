//! What the user reads off a density: marginals, moments, quantiles.
//!
//! All reductions are taken in a fixed order (per plane, then over angle blocks in index
//! order), so they are bitwise reproducible on any number of
//! threads.

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::layout::copy_angle_block;
use crate::layout::{Blocking, SyncPtr};

/// Per-plane moment sums `(plane index, [s0, s_wh, s_wk, s_whwh, s_whwk, s_wkwk])` of an
/// angle block and its contribution to `p_omega`.
type BlockSums = (Vec<(usize, [f64; 6])>, Vec<f64>);
/// Marginals and moments of a density at one time.
#[derive(Debug, Clone, PartialEq)]
pub struct Observables {
    /// `p_theta(theta_h, theta_k) = int p d omega_h d omega_k`, C order.
    pub p_theta: Vec<f64>,
    /// `p_theta_h = int p_theta d theta_k`.
    pub p_theta_h: Vec<f64>,
    /// `p_theta_k = int p_theta d theta_h`.
    pub p_theta_k: Vec<f64>,
    /// `p_omega(omega_h, omega_k) = int p d theta_h d theta_k`, C order.
    pub p_omega: Vec<f64>,
    /// `sum p dV`.
    pub mass: f64,
    /// Mean of `(theta_h, theta_k, omega_h, omega_k)` (angles as linear coordinates
    /// on `[-pi, pi)`).
    pub mean: [f64; 4],
    /// Covariance matrix of the same coordinates.
    pub cov: [[f64; 4]; 4],
}

impl Observables {
    /// Compute everything from the density `p` (stored with blocking `blk`; use
    /// [`Blocking::c_order`] for a C-order array) times `scale`.
    pub fn compute(grid: &Grid, blk: &Blocking, p: &[f64], scale: f64) -> Self {
        assert_eq!(p.len(), grid.cells());
        let [nh, nk, nwh, nwk] = grid.n;
        let pl = nwh * nwk;
        let wh = grid.centres(Axis::OmegaH);
        let wk = grid.centres(Axis::OmegaK);
        let nbk = blk.n_blocks(1);
        let ptr = SyncPtr(p.as_ptr() as *mut f64);
        // Per angle block: per-plane sums [s0, s_wh, s_wk, s_whwh, s_whwk, s_wkwk] and the
        // block's contribution to p_omega.
        let per_unit: Vec<BlockSums> = (0..blk.n_blocks(0) * nbk)
            .into_par_iter()
            .map(|u| {
                let (ib, jb) = (u / nbk, u % nbk);
                let (e0, e1) = (blk.ext(0, ib), blk.ext(1, jb));
                let mut planes = vec![0.0; e0 * e1 * pl];
                // SAFETY: read-only copy out of the tiles of this angle block.
                unsafe { copy_angle_block(blk, ptr.get(), ib, jb, &mut planes, false) };
                let mut acc = vec![0.0; pl];
                let mut sums = Vec::with_capacity(e0 * e1);
                for r01 in 0..e0 * e1 {
                    let plane = &planes[r01 * pl..(r01 + 1) * pl];
                    let mut s = [0.0; 6];
                    for i in 0..nwh {
                        let row = &plane[i * nwk..(i + 1) * nwk];
                        let (mut r0, mut r1, mut r2) = (0.0, 0.0, 0.0);
                        for (j, &v) in row.iter().enumerate() {
                            r0 += v;
                            r1 += v * wk[j];
                            r2 += v * wk[j] * wk[j];
                        }
                        s[0] += r0;
                        s[1] += r0 * wh[i];
                        s[2] += r1;
                        s[3] += r0 * wh[i] * wh[i];
                        s[4] += r1 * wh[i];
                        s[5] += r2;
                    }
                    for (a, &v) in acc.iter_mut().zip(plane) {
                        *a += v;
                    }
                    let (ih, ik) = (ib * blk.b[0] + r01 / e1, jb * blk.b[1] + r01 % e1);
                    sums.push((ih * nk + ik, s));
                }
                (sums, acc)
            })
            .collect();
        let mut per_plane = vec![[0.0; 6]; nh * nk];
        let mut p_omega = vec![0.0; pl];
        for (sums, acc) in &per_unit {
            for &(ip, s) in sums {
                per_plane[ip] = s;
            }
            for (a, v) in p_omega.iter_mut().zip(acc) {
                *a += v;
            }
        }
        let dv = grid.dv();
        let (dth, dtk, dwh, dwk) = (grid.d[0], grid.d[1], grid.d[2], grid.d[3]);
        let f = scale * dv;
        p_omega.iter_mut().for_each(|v| *v *= scale * dth * dtk);
        let p_theta: Vec<f64> = per_plane.iter().map(|s| s[0] * scale * dwh * dwk).collect();
        let mut p_theta_h = vec![0.0; nh];
        let mut p_theta_k = vec![0.0; nk];
        for a in 0..nh {
            for b in 0..nk {
                p_theta_h[a] += p_theta[a * nk + b] * dtk;
                p_theta_k[b] += p_theta[a * nk + b] * dth;
            }
        }
        // Raw moments E[x_a x_b] from per-plane sums.
        let th = grid.centres(Axis::ThetaH);
        let tk = grid.centres(Axis::ThetaK);
        let mut m1 = [0.0; 4];
        let mut m2 = [[0.0; 4]; 4];
        let mut mass = 0.0;
        for a in 0..nh {
            for b in 0..nk {
                let s = per_plane[a * nk + b];
                let (x, y) = (th[a], tk[b]);
                mass += s[0];
                m1[0] += x * s[0];
                m1[1] += y * s[0];
                m1[2] += s[1];
                m1[3] += s[2];
                m2[0][0] += x * x * s[0];
                m2[0][1] += x * y * s[0];
                m2[1][1] += y * y * s[0];
                m2[0][2] += x * s[1];
                m2[0][3] += x * s[2];
                m2[1][2] += y * s[1];
                m2[1][3] += y * s[2];
                m2[2][2] += s[3];
                m2[2][3] += s[4];
                m2[3][3] += s[5];
            }
        }
        let mass = mass * f;
        let mut mean = [0.0; 4];
        for i in 0..4 {
            mean[i] = m1[i] * f / mass;
        }
        let mut cov = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in i..4 {
                let c = m2[i][j] * f / mass - mean[i] * mean[j];
                cov[i][j] = c;
                cov[j][i] = c;
            }
        }
        Observables {
            p_theta,
            p_theta_h,
            p_theta_k,
            p_omega,
            mass,
            mean,
            cov,
        }
    }
}

impl Observables {
    /// Sheppard's correction for cell averages: the second moment of cell averages of a
    /// smooth density over cells of width `d` exceeds the true one by `d^2 / 12`, so that
    /// is subtracted from the variance of every active axis (W. F. Sheppard, Proc. London
    /// Math. Soc. 29 (1898) 353–380). Point values (the `paper` scheme) need none.
    pub fn sheppard_correction(&mut self, grid: &Grid) {
        for a in 0..4 {
            if grid.n[a] > 1 {
                self.cov[a][a] -= grid.d[a] * grid.d[a] / 12.0;
            }
        }
    }
}

/// Slopes of the piecewise-linear reconstruction of a 1D marginal: the central slope
/// `(m_{j+1} - m_{j-1}) / (2 d)` (one-sided at the ends), limited so the density stays
/// `>= 0` inside the cell (`|s| d / 2 <= m_j`). Cell masses are kept exactly, so the CDF
/// at the faces is unchanged; inside a cell it is a quadratic, second-order accurate.
fn slopes(m: &[f64], d: f64) -> Vec<f64> {
    let n = m.len();
    (0..n)
        .map(|j| {
            if n < 2 {
                return 0.0;
            }
            let (a, b) = (
                if j > 0 { m[j - 1] } else { m[j] },
                if j + 1 < n { m[j + 1] } else { m[j] },
            );
            let den = if j > 0 && j + 1 < n { 2.0 * d } else { d };
            let s = (b - a) / den;
            let lim = 2.0 * m[j].max(0.0) / d;
            s.clamp(-lim, lim)
        })
        .collect()
}

/// Mass of cell `j` left of `x` (`x` inside the cell) under the linear reconstruction.
#[inline]
fn partial(mj: f64, sj: f64, x0: f64, d: f64, x: f64) -> f64 {
    let c = x0 + 0.5 * d;
    mj * (x - x0) + 0.5 * sj * ((x - c).powi(2) - (x0 - c).powi(2))
}

/// Quantile `q` of a 1D marginal density given per cell on a uniform grid starting at
/// `lo` with width `d`, normalized by its own total: the inverse of the CDF of the
/// piecewise-linear reconstruction (limited slopes), exact at the faces and second order
/// inside a cell.
pub fn quantile(marginal: &[f64], lo: f64, d: f64, q: f64) -> f64 {
    let total: f64 = marginal.iter().sum::<f64>() * d;
    let target = q * total;
    let sl = slopes(marginal, d);
    let mut c = 0.0;
    for (j, &m) in marginal.iter().enumerate() {
        let mass = m * d;
        if c + mass >= target && mass > 0.0 {
            // Solve partial(x) = target - c on [x0, x0 + d] by bisection (monotone).
            let x0 = lo + j as f64 * d;
            let want = target - c;
            let (mut a, mut b) = (x0, x0 + d);
            for _ in 0..60 {
                let mid = 0.5 * (a + b);
                if partial(m, sl[j], x0, d, mid) < want {
                    a = mid;
                } else {
                    b = mid;
                }
            }
            return 0.5 * (a + b);
        }
        c += mass;
    }
    lo + marginal.len() as f64 * d
}

/// Mass of a 1D marginal outside `[a, b]`; partial cells are integrated over the
/// piecewise-linear reconstruction (limited slopes).
pub fn mass_outside(marginal: &[f64], lo: f64, d: f64, a: f64, b: f64) -> f64 {
    let sl = slopes(marginal, d);
    let mut inside = 0.0;
    let mut total = 0.0;
    for (j, &m) in marginal.iter().enumerate() {
        let (x0, x1) = (lo + j as f64 * d, lo + (j + 1) as f64 * d);
        total += m * d;
        let (u, v) = (x0.max(a), x1.min(b));
        if v > u {
            inside += partial(m, sl[j], x0, d, v) - partial(m, sl[j], x0, d, u);
        }
    }
    (total - inside).max(0.0)
}
