//! The controlled Markov chain of the swing SDE on the grid: the monotone backward
//! operator of the dynamic-programming step (docs/method.md, "Risk-optimal valve control").
//!
//! **Equation.** For each admissible control `u`, the backward generator
//! `L_u^* V = omega . grad_theta V + a(x, u) . grad_omega V + D(x, u) : grad_omega^2 V`
//! of `d theta = omega dt`, `d omega = a(x, u) dt + b dW`, `D = b b^T / 2`.
//!
//! **Discretization (Kushner–Dupuis).** `L_u^*` is approximated by the generator `Q_u`
//! of a continuous-time Markov chain on the cell centres, so every off-diagonal rate is
//! non-negative and every row sums to zero:
//!
//! * angles and velocity drift, upwind: a jump to the neighbour downstream with rate
//!   `|speed| / d` (`omega` for the angles, `a(x, u)` for the velocities);
//! * velocity diffusion, Selling's obtuse superbase of the index-unit tensor
//!   `A = M^-1 D M^-1` (`M = diag(d omega_h, d omega_k)`): `A = sum_k lambda_k e_k e_k^T`
//!   with `lambda_k >= 0` ([`crate::operator::lattice_diffusion::selling_decomposition`]),
//!   a jump to each of `x + e_k`, `x - e_k` with rate `lambda_k`, so
//!   `sum_k lambda_k (V(x + e_k) - 2 V(x) + V(x - e_k))` is `A : grad^2 V` at second order;
//! * boundaries: a jump across a velocity wall is dropped (reflection); a jump across a
//!   periodic angle wraps; a jump out of an angle window leaves the chain. Leaving through
//!   the knee window's upper face counts as the barrier (`barrier` rate) when the
//!   objective has one, every other exit as `exit`.
//!
//! The explicit step `V_n = V_{n+1} + h (Q_u V_{n+1} + absorbed + cost)` has non-negative
//! weights summing to one when `h <= 1 / max_x max_u |Q_u(x, x)|`: it is an expectation
//! under the chain, so it is monotone, and a value that is a probability stays in
//! `[0, 1]` exactly; minimizing over `u` cell by cell keeps both properties. The forward
//! step `p_{n+1} = (I + h Q_u)^T p_n` is its exact adjoint.
//!
//! **Order.** One in the cell sizes (upwind drift) and in the time step; consistent with
//! the Hamilton–Jacobi–Bellman equation and convergent to its viscosity solution
//! (monotone, stable, consistent). Reference: H. J. Kushner, P. Dupuis, *Numerical
//! Methods for Stochastic Control Problems in Continuous Time* (2nd ed., Springer 2001),
//! ch. 5; G. Barles, P. E. Souganidis, Asymptotic Anal. 4 (1991) 271–283; for the
//! superbase, J. Fehrenbach, J.-M. Mirebeau, J. Math. Imaging Vis. 49 (2014) 123–147.

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::model::VelDiffusion;
use crate::operator::lattice_diffusion::{selling_decomposition, selling_superbase};
use crate::spectral::Generator;

/// A system with a finite set of admissible controls, as the chain sees it.
pub trait ControlledSystem: Sync {
    /// The admissible control values.
    fn values(&self) -> &[f64];
    /// Velocity drift `a(x, u)` for control `values()[iu]` (rad/s²).
    fn accel(&self, iu: usize, x: [f64; 4]) -> [f64; 2];
    /// Velocity diffusion block `D(x, u)` (rad²/s³).
    fn diffusion(&self, iu: usize, x: [f64; 4]) -> VelDiffusion;
    /// Running cost per unit time at `x` under control `iu`.
    fn running_cost(&self, iu: usize, x: [f64; 4]) -> f64;
}

/// The chain of a [`ControlledSystem`] on a grid.
pub struct Chain {
    pub grid: Grid,
    pub values: Vec<f64>,
    /// `Q_u` per control, column `x` holding the rates out of `x` (its diagonal
    /// `-sum` of every rate out of `x`, absorptions included).
    pub q: Vec<Generator>,
    /// Running cost per control and cell.
    pub cost: Vec<Vec<f64>>,
    /// Rate of crossing the barrier (the knee window's upper face), per cell.
    pub barrier: Vec<f64>,
    /// Rate of leaving the domain elsewhere, per cell.
    pub exit: Vec<f64>,
    /// The largest `|Q_u(x, x)|`: the explicit step needs `h <= 1 / max_rate`.
    pub max_rate: f64,
}

/// Jumps of a cell: `(target cell or None for a barrier/exit, rate, is_barrier)`.
type Jump = (Option<usize>, f64, bool);

impl Chain {
    /// Build the chain of `sys` on `grid`; with `knee_barrier` the knee window's upper
    /// face is the barrier.
    pub fn new(sys: &dyn ControlledSystem, grid: &Grid, knee_barrier: bool) -> Chain {
        let g = grid;
        let nu = sys.values().len();
        let n = g.cells();
        let mut q = Vec::with_capacity(nu);
        let mut cost = Vec::with_capacity(nu);
        let mut barrier = vec![0.0; n];
        let mut exit = vec![0.0; n];
        let mut max_rate = 0.0f64;
        for iu in 0..nu {
            let per_cell: Vec<(Vec<Jump>, f64)> = (0..n)
                .into_par_iter()
                .map(|c| {
                    let x = state(g, c);
                    (
                        jumps(sys, g, iu, c, x, knee_barrier),
                        sys.running_cost(iu, x),
                    )
                })
                .collect();
            let mut trip = Vec::with_capacity(n * 12);
            let mut cu = Vec::with_capacity(n);
            for (c, (js, rc)) in per_cell.into_iter().enumerate() {
                let mut total = 0.0;
                let (mut b, mut e) = (0.0, 0.0);
                for (dst, rate, is_barrier) in js {
                    total += rate;
                    match dst {
                        Some(d) => trip.push((d, c, rate)),
                        None if is_barrier => b += rate,
                        None => e += rate,
                    }
                }
                trip.push((c, c, -total));
                max_rate = max_rate.max(total);
                if iu == 0 {
                    barrier[c] = b;
                    exit[c] = e;
                }
                cu.push(rc);
            }
            q.push(Generator::from_triplets(n, trip));
            cost.push(cu);
        }
        Chain {
            grid: g.clone(),
            values: sys.values().to_vec(),
            q,
            cost,
            barrier,
            exit,
            max_rate,
        }
    }

    /// `(Q_u V)(x)` for the cell `x` (a gather over its column).
    #[inline]
    pub fn apply_at(&self, iu: usize, x: usize, v: &[f64]) -> f64 {
        let g = &self.q[iu];
        let mut s = 0.0;
        for k in g.col_ptr[x]..g.col_ptr[x + 1] {
            s += g.val[k] * v[g.row_idx[k]];
        }
        s
    }

    /// One forward step of control `iu`: `p <- p + h Q_u^T p` (a serial scatter, in a
    /// fixed order), `scratch` the same length.
    pub fn forward_step(&self, iu: usize, h: f64, p: &mut [f64], scratch: &mut [f64]) {
        self.q[iu].matvec(p, scratch);
        for (a, b) in p.iter_mut().zip(scratch.iter()) {
            *a += h * b;
        }
    }
}

/// The state at the centre of cell `c`.
pub fn state(g: &Grid, c: usize) -> [f64; 4] {
    let [_, nk, nwh, nwk] = g.n;
    let j = c % nwk;
    let i = (c / nwk) % nwh;
    let ik = (c / (nwk * nwh)) % nk;
    let ih = c / (nwk * nwh * nk);
    [
        g.centre(Axis::ThetaH, ih),
        g.centre(Axis::ThetaK, ik),
        g.centre(Axis::OmegaH, i),
        g.centre(Axis::OmegaK, j),
    ]
}

/// The multi-index of cell `c`.
pub fn multi_index(g: &Grid, c: usize) -> [usize; 4] {
    let [_, nk, nwh, nwk] = g.n;
    [
        c / (nwk * nwh * nk),
        (c / (nwk * nwh)) % nk,
        (c / nwk) % nwh,
        c % nwk,
    ]
}

fn jumps(
    sys: &dyn ControlledSystem,
    g: &Grid,
    iu: usize,
    c: usize,
    x: [f64; 4],
    knee_barrier: bool,
) -> Vec<Jump> {
    let idx = multi_index(g, c);
    let mut out: Vec<Jump> = Vec::with_capacity(12);
    // The cell `idx + off` (None: outside), wrapping periodic angles.
    let shifted = |off: [isize; 4]| -> Result<usize, usize> {
        let mut m = [0usize; 4];
        for a in 0..4 {
            let v = idx[a] as isize + off[a];
            let n = g.n[a] as isize;
            if (0..n).contains(&v) {
                m[a] = v as usize;
            } else if a < 2 && g.periodic[a] {
                m[a] = v.rem_euclid(n) as usize;
            } else {
                return Err(a);
            }
        }
        Ok(g.index(m))
    };
    // Angles: upwind along omega.
    for a in 0..2 {
        if g.n[a] < 2 {
            continue;
        }
        let w = x[2 + a];
        if w == 0.0 {
            continue;
        }
        let rate = w.abs() / g.d[a];
        let mut off = [0isize; 4];
        off[a] = if w > 0.0 { 1 } else { -1 };
        match shifted(off) {
            Ok(d) => out.push((Some(d), rate, false)),
            Err(_) => out.push((None, rate, knee_barrier && a == 1 && w > 0.0)),
        }
    }
    // Velocities: upwind drift; a jump across a wall is dropped.
    let acc = sys.accel(iu, x);
    for a in 0..2 {
        if g.n[2 + a] < 2 || acc[a] == 0.0 {
            continue;
        }
        let mut off = [0isize; 4];
        off[2 + a] = if acc[a] > 0.0 { 1 } else { -1 };
        if let Ok(d) = shifted(off) {
            out.push((Some(d), acc[a].abs() / g.d[2 + a], false));
        }
    }
    // Velocity diffusion: Selling's lattice directions (one axis: its second difference).
    let dif = sys.diffusion(iu, x);
    let (two_h, two_k) = (g.n[2] > 1, g.n[3] > 1);
    let mut dirs: Vec<(f64, [isize; 2])> = Vec::with_capacity(3);
    if two_h && two_k {
        let (dh, dk) = (g.d[2], g.d[3]);
        let a = [
            [dif.d33 / (dh * dh), dif.d34 / (dh * dk)],
            [dif.d34 / (dh * dk), dif.d44 / (dk * dk)],
        ];
        let b = selling_superbase(a);
        for (lam, e) in selling_decomposition(a, &b) {
            // A negative weight (a semi-definite tensor) is rounding: drop it.
            if lam > 0.0 {
                dirs.push((lam, [e[0] as isize, e[1] as isize]));
            }
        }
    } else if two_h {
        dirs.push((dif.d33 / (g.d[2] * g.d[2]), [1, 0]));
    } else if two_k {
        dirs.push((dif.d44 / (g.d[3] * g.d[3]), [0, 1]));
    }
    for (lam, e) in dirs {
        if lam <= 0.0 {
            continue;
        }
        for s in [1isize, -1] {
            if let Ok(d) = shifted([0, 0, s * e[0], s * e[1]]) {
                out.push((Some(d), lam, false));
            }
        }
    }
    out
}
