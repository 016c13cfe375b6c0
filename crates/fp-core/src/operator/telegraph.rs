//! Coloured noise: the telegraph equation `tau_c p_tt + p_t = L p` (docs/method.md, "The
//! equations").
//!
//! **Equation.** With exponentially correlated noise (correlation time `tau_c`) the
//! density obeys `tau_c p_tt + p_t = L p`, `L` the Fokker–Planck operator, equivalently
//! `p_t = v`, `tau_c v_t = L p - v`: the rate `v` relaxes to `L p` with time constant
//! `tau_c`. Fronts travel at most at `sqrt(D / tau_c)`.
//!
//! **Discretization.** Let `S` be one step `dt` of the Fokker–Planck splitting scheme
//! (the same operators, [`crate::scheme`]) and `Delta_n = S p_n - p_n` its increment
//! (`~ dt L p_n`). The rate is relaxed exactly over the step,
//!
//! ```text
//! v_{n+1} = a v_n + (1 - a) Delta_n,   a = exp(-dt / tau_c),     p_{n+1} = p_n + v_{n+1},
//! ```
//!
//! which is the exact solution of `tau_c v_t = Delta_n/dt - v` over the step for the
//! increment per step. The stiff relaxation is therefore unconditionally stable, and for
//! `tau_c -> 0` (`a -> 0`) the step is exactly `p_{n+1} = S p_n`, the Fokker–Planck
//! scheme. Initial rate: `v_0 = 0` (`p_t(0) = 0`) or `v_0 = Delta_0` (`p_t(0) = L p_0`).
//!
//! **Conservation, positivity.** Every increment has zero mass, so mass is conserved to
//! round-off. The telegraph equation itself does not preserve positivity; negative
//! values and their mass are measured every step and reported, never clipped.
//!
//! **Order.** First order in `dt` (with `dt << tau_c` to resolve the relaxation); the
//! difference to the Fokker–Planck solution is `O(tau_c)`.
//!
//! References: M. Kac, Rocky Mountain J. Math. 4 (1974) 497–509 (Goldstein–Kac
//! process); S. Goldstein, Q. J. Mech. Appl. Math. 4 (1951) 129–156.

use rayon::prelude::*;

use crate::layout::sum_fixed;

/// The rate `p_t(0)` the telegraph solve starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialRate {
    /// `p_t(0) = 0`.
    #[default]
    Zero,
    /// `p_t(0) = L p_0` (the first step equals the Fokker–Planck step).
    Consistent,
}

/// Cells per reduction chunk (fixed, for thread-count independent sums).
const CHUNK: usize = 1 << 14;

/// The rate update of one step, given `p_old = p_n` and `p = S p_n / f` (the splitting
/// step's result before its renormalization by `f`):
/// `v <- a v + (1 - a) (f p - p_old)`, `p <- p_old + v`. With `init_rate` the rate is
/// first set to the increment (`p_t(0) = L p_0`). Returns `(sum p, sum of negative parts,
/// min p)` over the new `p` (not yet multiplied by the cell volume).
pub fn telegraph_update(
    p_old: &[f64],
    p: &mut [f64],
    v: &mut [f64],
    a: f64,
    f: f64,
    init_rate: bool,
) -> (f64, f64, f64) {
    assert!(p_old.len() == p.len() && v.len() == p.len());
    let parts: Vec<(f64, f64, f64)> = p
        .par_chunks_mut(CHUNK)
        .zip(v.par_chunks_mut(CHUNK))
        .zip(p_old.par_chunks(CHUNK))
        .map(|((p, v), po)| {
            let mut neg = 0.0;
            let mut mn = f64::INFINITY;
            for i in 0..p.len() {
                let inc = f * p[i] - po[i];
                let prev = if init_rate { inc } else { v[i] };
                let vi = a * prev + (1.0 - a) * inc;
                v[i] = vi;
                let x = po[i] + vi;
                p[i] = x;
                neg += x.min(0.0);
                mn = mn.min(x);
            }
            (sum_fixed(p), -neg, mn)
        })
        .collect();
    parts.iter().fold((0.0, 0.0, f64::INFINITY), |acc, x| {
        (acc.0 + x.0, acc.1 + x.1, acc.2.min(x.2))
    })
}
