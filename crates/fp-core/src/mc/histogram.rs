//! Histograms of the ensemble on the FP grid: the per-block integer counts and moment
//! sums (reduced in block order, so exactly the same on any thread count) and the
//! densities they give, normalized like the solver's marginals.

use crate::grid::Grid;

use super::{McResult, PathFunctionals};

/// Block partials, reduced in block order.
pub(super) struct BlockOut {
    pub(super) counts_theta: Vec<Vec<u64>>,
    pub(super) counts_omega: Vec<Vec<u64>>,
    pub(super) counts_joint: Vec<Vec<u64>>,
    pub(super) alive: Vec<u64>,
    pub(super) s1: Vec<[f64; 4]>,
    pub(super) s2: Vec<[[f64; 4]; 4]>,
    pub(super) func: PathFunctionals,
}

impl BlockOut {
    /// Empty counts for `n_frames` saved times on `grid`.
    pub(super) fn new(grid: &Grid, n_frames: usize) -> Self {
        let [nh, nk, nwh, nwk] = grid.n;
        BlockOut {
            counts_theta: vec![vec![0; nh * nk]; n_frames],
            counts_omega: vec![vec![0; nwh * nwk]; n_frames],
            counts_joint: vec![vec![0; if nk == 1 { nh * nwh } else { 0 }]; n_frames],
            alive: vec![0; n_frames],
            s1: vec![[0.0; 4]; n_frames],
            s2: vec![[[0.0; 4]; 4]; n_frames],
            func: PathFunctionals::default(),
        }
    }

    /// Count a path in the domain at state `x` into frame `frame`.
    pub(super) fn record(&mut self, grid: &Grid, frame: usize, x: &[f64; 4]) {
        let [_, nk, nwh, nwk] = grid.n;
        let bin = |x: f64, a: usize| -> usize {
            (((x - grid.lo[a]) / grid.d[a]).floor().max(0.0) as usize).min(grid.n[a] - 1)
        };
        self.counts_theta[frame][bin(x[0], 0) * nk + bin(x[1], 1)] += 1;
        self.counts_omega[frame][bin(x[2], 2) * nwk + bin(x[3], 3)] += 1;
        if nk == 1 {
            self.counts_joint[frame][bin(x[0], 0) * nwh + bin(x[2], 2)] += 1;
        }
        self.alive[frame] += 1;
        for i in 0..4 {
            self.s1[frame][i] += x[i];
            for j in 0..4 {
                self.s2[frame][i][j] += x[i] * x[j];
            }
        }
    }
}

impl McResult {
    /// Histogram densities of frame `k` on the FP grid, normalized like the solver's
    /// marginals (they integrate to the fraction of paths still in the domain):
    /// `(p_theta, p_theta_h, p_theta_k, p_omega)`.
    pub fn marginals(&self, grid: &Grid, k: usize) -> [Vec<f64>; 4] {
        let f = &self.frames[k];
        let n = self.paths as f64;
        let [nh, nk, _, _] = grid.n;
        let (dth, dtk, dwh, dwk) = (grid.d[0], grid.d[1], grid.d[2], grid.d[3]);
        let p_theta: Vec<f64> = f
            .counts_theta
            .iter()
            .map(|&c| c as f64 / (n * dth * dtk))
            .collect();
        let mut p_h = vec![0.0; nh];
        let mut p_k = vec![0.0; nk];
        for a in 0..nh {
            for b in 0..nk {
                let c = f.counts_theta[a * nk + b] as f64;
                p_h[a] += c / (n * dth);
                p_k[b] += c / (n * dtk);
            }
        }
        let p_omega = f
            .counts_omega
            .iter()
            .map(|&c| c as f64 / (n * dwh * dwk))
            .collect();
        [p_theta, p_h, p_k, p_omega]
    }

    /// 1-DOF: the joint `(theta, omega)` histogram density of frame `k` (C order).
    pub fn joint(&self, grid: &Grid, k: usize) -> Vec<f64> {
        let n = self.paths as f64;
        self.frames[k]
            .counts_joint
            .iter()
            .map(|&c| c as f64 / (n * grid.d[0] * grid.d[2]))
            .collect()
    }
}
