//! Local-linear (Nadaraya–Watson type) kernel regression of the velocity drift on the grid, with a physical
//! prior where the data are sparse (the paper's Fig. 2: far from the telemetry the model
//! reverts to the pendulum).
//!
//! **Estimate.** With samples `(x_i, a_i)` (state, measured acceleration) and a Gaussian
//! product kernel `K(u) = exp(-1/2 sum_j (u_j / h_j)^2)` over the active axes, the
//! local-linear estimate (a weighted least-squares plane `a ~ b0 + b . (x_i - x)` with
//! weights `K(x - x_i)`, whose intercept `b0` is the estimate; it removes the
//! Nadaraya–Watson bias at the edge of the data, and falls back to the Nadaraya–Watson
//! mean `sum K a / sum K` where the local design is too thin to fit a plane):
//!
//! ```text
//! n(x)    = sum_i K(x - x_i)                       (effective number of samples near x)
//! w(x)    = n(x) / (n(x) + n0)
//! a(x)    = w b0(x) + (1 - w) a_prior(x)
//! ```
//!
//! so the estimate is the data's where `n >> n0` and the prior's where `n << n0` (a
//! shrinkage estimator; `n0` is the number of samples the prior is worth). Angles are
//! compared by their periodic difference on periodic axes.
//!
//! **Bandwidth.** Default per axis: Scott's rule `h_j = sigma_j m^(-1/(d+4))` (`d` active
//! axes, `m` samples), the standard choice for a smooth field and a Gaussian kernel.
//!
//! **Cost.** Samples are bucketed by grid cell and the kernel is truncated at `3 h_j`, so
//! each node visits only the buckets within that box.
//!
//! References: E. A. Nadaraya, Theory Probab. Appl. 9 (1964) 141–142; G. S. Watson,
//! Sankhya A 26 (1964) 359–372; D. W. Scott, *Multivariate Density Estimation*, Wiley
//! 1992, §6.3.

use rayon::prelude::*;

use crate::error::{FpError, Result};
use crate::grid::{wrap_angle, Axis};
use crate::problem::Problem;

/// Result on the grid (C order over all cells).
#[derive(Debug, Clone)]
pub struct KernelField {
    pub a3: Vec<f64>,
    pub a4: Vec<f64>,
    /// `w(x)`, the weight of the data.
    pub weight: Vec<f64>,
    /// `n(x)`, the effective number of samples.
    pub n_eff: Vec<f64>,
    pub bandwidth: [f64; 4],
}

/// Scott's-rule bandwidth per axis over the active axes (0 elsewhere).
pub fn scott_bandwidth(x: &[[f64; 4]], active: [bool; 4]) -> [f64; 4] {
    let m = x.len().max(1) as f64;
    let d = active.iter().filter(|&&a| a).count().max(1) as f64;
    let mut h = [0.0; 4];
    for j in 0..4 {
        if !active[j] {
            continue;
        }
        let mean = x.iter().map(|v| v[j]).sum::<f64>() / m;
        let var = x.iter().map(|v| (v[j] - mean).powi(2)).sum::<f64>() / (m - 1.0).max(1.0);
        h[j] = var.sqrt() * m.powf(-1.0 / (d + 4.0));
    }
    h
}

/// Estimate `(a3, a4)` on every cell of `problem.grid` from samples `x` (states) and `a`
/// (accelerations), with `problem.model` as the prior.
///
/// # Errors
/// [`FpError::InvalidConfig`] for mismatched lengths, no samples, non-finite samples, a
/// non-positive bandwidth on an active axis or `n0 < 0`.
pub fn kernel_regression(
    problem: &Problem,
    x: &[[f64; 4]],
    a: &[[f64; 2]],
    bandwidth: Option<[f64; 4]>,
    n0: f64,
) -> Result<KernelField> {
    let g = &problem.grid;
    if x.len() != a.len() {
        return Err(FpError::config(
            "accelerations",
            a.len(),
            format!("one acceleration per state ({} states)", x.len()),
        ));
    }
    if x.is_empty() {
        return Err(FpError::config("states", 0, "at least one sample"));
    }
    if let Some(i) = (0..x.len())
        .find(|&i| !(x[i].iter().all(|v| v.is_finite()) && a[i].iter().all(|v| v.is_finite())))
    {
        return Err(FpError::config(
            "states",
            format!("sample {i}: x = {:?}, a = {:?}", x[i], a[i]),
            "finite states and accelerations",
        ));
    }
    if !(n0 >= 0.0 && n0.is_finite()) {
        return Err(FpError::config(
            "n0",
            n0,
            "a prior weight >= 0 (in samples)",
        ));
    }
    let active = [0, 1, 2, 3].map(|j| g.n[j] > 1);
    let h = bandwidth.unwrap_or_else(|| scott_bandwidth(x, active));
    for j in 0..4 {
        if active[j] && !(h[j] > 0.0 && h[j].is_finite()) {
            return Err(FpError::config(
                "bandwidth",
                format!("{h:?}"),
                "a positive bandwidth on every active axis",
            ));
        }
    }
    // Bucket samples by cell.
    let axes = [Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK];
    let cell_of = |v: &[f64; 4]| -> Option<[usize; 4]> {
        let mut c = [0usize; 4];
        for j in 0..4 {
            if !active[j] {
                continue;
            }
            let mut y = v[j];
            if j < 2 && g.periodic[j] {
                y = wrap_angle(y);
            }
            let k = ((y - g.lo[j]) / g.d[j]).floor();
            if k < 0.0 || k >= g.n[j] as f64 {
                return None;
            }
            c[j] = k as usize;
        }
        Some(c)
    };
    let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); g.cells()];
    let mut outside = Vec::new();
    for (i, v) in x.iter().enumerate() {
        match cell_of(v) {
            Some(c) => buckets[g.index(c)].push(i as u32),
            None => outside.push(i as u32),
        }
    }
    let reach: [isize; 4] = [0, 1, 2, 3].map(|j| {
        if active[j] {
            (3.0 * h[j] / g.d[j]).ceil() as isize
        } else {
            0
        }
    });
    let [nh, nk, nwh, nwk] = g.n;
    let act: Vec<usize> = (0..4).filter(|&j| active[j]).collect();
    let per_cell: Vec<(f64, f64, f64, f64)> = (0..g.cells())
        .into_par_iter()
        .map(|c| {
            let idx = [
                c / (nk * nwh * nwk),
                (c / (nwh * nwk)) % nk,
                (c / nwk) % nwh,
                c % nwk,
            ];
            let xc = [0, 1, 2, 3].map(|j| {
                if active[j] {
                    g.centre(axes[j], idx[j])
                } else {
                    0.0
                }
            });
            // Weighted normal equations of the local plane in scaled coordinates
            // u = (x_i - x) / h over the active axes: M b = r (M is (d+1) x (d+1)).
            let d = act.len();
            let mut m = [[0.0f64; 5]; 5];
            let mut r = [[0.0f64; 5]; 2];
            let mut visit = |i: u32| {
                let v = &x[i as usize];
                let mut q = 0.0;
                let mut z = [1.0f64; 5];
                for (t, &j) in act.iter().enumerate() {
                    let mut dx = v[j] - xc[j];
                    if j < 2 && g.periodic[j] {
                        dx = wrap_angle(dx);
                    }
                    let u = dx / h[j];
                    z[t + 1] = u;
                    q += u * u;
                }
                let k = (-0.5 * q).exp();
                for p in 0..=d {
                    for c in 0..=d {
                        m[p][c] += k * z[p] * z[c];
                    }
                    r[0][p] += k * z[p] * a[i as usize][0];
                    r[1][p] += k * z[p] * a[i as usize][1];
                }
            };
            let n = [nh, nk, nwh, nwk];
            let range = |j: usize| -> Vec<usize> {
                let r = reach[j];
                let lo = idx[j] as isize - r;
                let hi = idx[j] as isize + r;
                (lo..=hi)
                    .filter_map(|k| {
                        if j < 2 && g.periodic[j] && active[j] {
                            Some(k.rem_euclid(n[j] as isize) as usize)
                        } else if (0..n[j] as isize).contains(&k) {
                            Some(k as usize)
                        } else {
                            None
                        }
                    })
                    .collect::<Vec<_>>()
            };
            let mut r0 = range(0);
            let mut r1 = range(1);
            // A reach wider than a periodic axis would visit buckets twice.
            r0.sort_unstable();
            r0.dedup();
            r1.sort_unstable();
            r1.dedup();
            let (r2, r3) = (range(2), range(3));
            for &a0 in &r0 {
                for &a1 in &r1 {
                    for &a2 in &r2 {
                        for &a3 in &r3 {
                            for &i in &buckets[g.index([a0, a1, a2, a3])] {
                                visit(i);
                            }
                        }
                    }
                }
            }
            for &i in &outside {
                visit(i);
            }
            let prior = problem.model.accel([xc[0], xc[1], xc[2], xc[3]]);
            let s = m[0][0];
            let w = s / (s + n0);
            let (e3, e4) = if s > 0.0 {
                match solve_intercepts(&m, &r, d) {
                    Some(b) => (b[0], b[1]),
                    None => (r[0][0] / s, r[1][0] / s),
                }
            } else {
                (0.0, 0.0)
            };
            (
                w * e3 + (1.0 - w) * prior[0],
                w * e4 + (1.0 - w) * prior[1],
                if s + n0 > 0.0 { w } else { 0.0 },
                s,
            )
        })
        .collect();
    Ok(KernelField {
        a3: per_cell.iter().map(|v| v.0).collect(),
        a4: per_cell.iter().map(|v| v.1).collect(),
        weight: per_cell.iter().map(|v| v.2).collect(),
        n_eff: per_cell.iter().map(|v| v.3).collect(),
        bandwidth: h,
    })
}

/// Intercepts `b0` of the two local planes from the normal equations `m b = r` (size
/// `d + 1`), by Gaussian elimination with partial pivoting; `None` when the local design
/// is too thin (relative pivot below 1e-8), so the caller falls back to the mean.
fn solve_intercepts(m: &[[f64; 5]; 5], r: &[[f64; 5]; 2], d: usize) -> Option<[f64; 2]> {
    let n = d + 1;
    let mut a = [[0.0f64; 7]; 5];
    for i in 0..n {
        for j in 0..n {
            a[i][j] = m[i][j];
        }
        a[i][n] = r[0][i];
        a[i][n + 1] = r[1][i];
    }
    let scale = (0..n).map(|i| m[i][i].abs()).fold(0.0, f64::max);
    for col in 0..n {
        let piv = (col..n).max_by(|&p, &q| a[p][col].abs().total_cmp(&a[q][col].abs()))?;
        if a[piv][col].abs() < 1e-8 * scale {
            return None;
        }
        a.swap(col, piv);
        for row in col + 1..n {
            let f = a[row][col] / a[col][col];
            for k in col..n + 2 {
                a[row][k] -= f * a[col][k];
            }
        }
    }
    let mut b = [[0.0f64; 5]; 2];
    for rhs in 0..2 {
        for i in (0..n).rev() {
            let mut v = a[i][n + rhs];
            for k in i + 1..n {
                v -= a[i][k] * b[rhs][k];
            }
            b[rhs][i] = v / a[i][i];
        }
    }
    Some([b[0][0], b[1][0]])
}
