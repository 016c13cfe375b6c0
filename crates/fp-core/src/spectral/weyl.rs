//! Weyl-law counting and the mode budget.
//!
//! `N(Lambda) = #{k : |lambda_k| <= Lambda}` over the computed eigenvalues. For the
//! Ornstein–Uhlenbeck generator in `d` phase-space dimensions the spectrum is the lattice
//! `{ sum_i n_i mu_i }` (docs/method.md, "Exact answers"), whose counting function grows
//! like `Lambda^d`; that is the Weyl-type prediction the fitted exponent is compared with
//! (for a second-order elliptic operator the classical Weyl law would give `d/2`; the
//! Kolmogorov operator of a damped mechanical system is hypoelliptic and its low-lying
//! spectrum is OU-like near a stable rest state).
//!
//! **Mode budget.** A density written as `sum_k c_k e^{lambda_k t} v_k` and observed from
//! `t_min` on (e.g. the first saved frame) needs the modes with
//! `e^{Re lambda_k t_min} >= eps`, i.e. `|Re lambda_k| <= ln(1/eps) / t_min`; their count
//! `K` (extrapolated with the fitted law beyond the computed eigenvalues) sizes a
//! tabular or neuromorphic controller: `K` mode shapes on the grid (`K * cells` numbers)
//! and `K` complex coefficients evolving by `e^{lambda t}`.

use serde::Serialize;

/// The counting function and the fitted growth law.
#[derive(Debug, Clone, Serialize)]
pub struct WeylFit {
    pub lambda: Vec<f64>,
    pub count: Vec<usize>,
    /// Least-squares slope of `ln N` against `ln Lambda` (NaN with too few points).
    pub exponent_fit: f64,
    /// `ln C` of `N ~ C Lambda^alpha`.
    pub log_prefactor: f64,
    /// The OU-lattice prediction `d` (active phase-space dimensions).
    pub exponent_predicted: f64,
}

/// Counting function of the moduli (`|lambda| > 1e-9 * max`, i.e. the zero eigenvalue is
/// excluded) and its power-law fit over the upper 2/3 of the points.
pub fn weyl_fit(moduli: &[f64], dims: usize) -> WeylFit {
    let mut m: Vec<f64> = moduli.to_vec();
    m.sort_by(f64::total_cmp);
    let top = m.last().copied().unwrap_or(0.0);
    let m: Vec<f64> = m.into_iter().filter(|&v| v > 1e-9 * top).collect();
    let lambda = m.clone();
    let count: Vec<usize> = (1..=m.len()).collect();
    let start = m.len() / 3;
    let pts: Vec<(f64, f64)> = m
        .iter()
        .zip(&count)
        .skip(start)
        .map(|(&l, &c)| (l.ln(), (c as f64).ln()))
        .collect();
    let (alpha, lnc) = if pts.len() >= 3 {
        let n = pts.len() as f64;
        let (sx, sy) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
        let (mx, my) = (sx / n, sy / n);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for p in &pts {
            sxx += (p.0 - mx) * (p.0 - mx);
            sxy += (p.0 - mx) * (p.1 - my);
        }
        let a = sxy / sxx;
        (a, my - a * mx)
    } else {
        (f64::NAN, f64::NAN)
    };
    WeylFit {
        lambda,
        count,
        exponent_fit: alpha,
        log_prefactor: lnc,
        exponent_predicted: dims as f64,
    }
}

/// The mode budget for accuracy `eps` from time `t_min` on.
#[derive(Debug, Clone, Serialize)]
pub struct ModeBudget {
    pub epsilon: f64,
    pub t_min: f64,
    /// `ln(1/eps) / t_min` (1/s).
    pub rate_cutoff: f64,
    /// Computed eigenvalues with `|Re lambda| <= rate_cutoff`.
    pub modes_counted: usize,
    /// Whether all computed eigenvalues are below the cutoff (then `modes_estimated` is an
    /// extrapolation of the fitted law, `C rate_cutoff^alpha`).
    pub extrapolated: bool,
    pub modes_estimated: f64,
    /// Storage of the mode shapes on the grid, float64 (bytes).
    pub table_bytes: f64,
}

/// See the module docs; `re` are the real parts of the computed eigenvalues.
pub fn mode_budget(re: &[f64], fit: &WeylFit, eps: f64, t_min: f64, cells: usize) -> ModeBudget {
    let cut = (1.0 / eps).ln() / t_min;
    let counted = re.iter().filter(|r| r.abs() <= cut).count();
    let extrapolated = counted == re.len();
    let est = if extrapolated && fit.exponent_fit.is_finite() {
        (fit.log_prefactor + fit.exponent_fit * cut.ln())
            .exp()
            .max(counted as f64)
    } else {
        counted as f64
    };
    ModeBudget {
        epsilon: eps,
        t_min,
        rate_cutoff: cut,
        modes_counted: counted,
        extrapolated,
        modes_estimated: est,
        table_bytes: est * cells as f64 * 8.0,
    }
}
