//! First passage of the knee angle over a level, from the Fokker–Planck equation with an
//! absorbing barrier (docs/method.md, "First passage").
//!
//! The probability that the knee angle exceeds a level `L` at some time of the swing,
//!
//! ```text
//! P(max_{0 <= t <= T} theta_k(t) > L),
//! ```
//!
//! is the mass that an absorbing barrier at `theta_k = L` has taken by `T`. The knee
//! angle is a `C^1` function of time (the noise enters the velocities only), so paths
//! reach the barrier by advection with `omega_k > 0` and none comes back: the absorbing
//! condition of this kinetic equation is an outflow edge with zero inflow, which is what
//! an angle window's edge already is ([`crate::grid`]). The barrier solve is therefore the
//! problem itself on the knee window cut at `L` — same cells, same scheme, the cut on a
//! cell face — and the answer is its exit through that edge plus the initial mass that
//! starts beyond `L` (the Gaussian's exact tail; the solver's initial density is
//! normalized inside the window).
//!
//! * Discretization and order: those of the scheme that solves it; the barrier sits on
//!   a cell face, so no interpolation error is added. The stability condition is the
//!   scheme's (Courant sub-cycling along the angles).
//! * A ladder of levels gives the distribution of the maximum knee angle,
//!   `F(L) = P(max theta_k <= L)` (the paper's Fig. 8), one solve per level.
//! * The limit state over the swing: `P(max > hi) + P(max < lo)`, the knee exceeding the
//!   safe band or never reaching it; two solves.
//!
//! Reference: Gardiner, *Stochastic Methods* (4th ed., 2009), §5.4 (first passage and
//! absorbing boundaries of the Fokker–Planck equation); for the kinetic (velocity-
//! driven) boundary condition, Risken, *The Fokker–Planck Equation* (1989), §10.

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};

use crate::error::{FpError, Result};
use crate::grid::{Axis, Dofs};
use crate::problem::{LimitDefinition, LimitState, Problem};
use crate::solver::{Solver, StepInfo};

/// The knee axis (the angle of a 1-DOF grid).
fn knee_axis(problem: &Problem) -> Axis {
    match problem.grid.dofs {
        Dofs::Two => Axis::ThetaK,
        Dofs::One => Axis::ThetaH,
    }
}

/// `problem` with an absorbing barrier at knee angle `level` (rad): its knee axis cut at
/// `level` with the same cell width (the cut on a cell face; the lower edge moves down by
/// less than one cell when the width does not divide the remaining range), saving only
/// the last step.
pub fn barrier_problem(problem: &Problem, level: f64) -> Result<Problem> {
    let a = knee_axis(problem) as usize;
    let mut p = problem.clone();
    let g = &mut p.grid;
    let hi = g.hi(knee_axis(problem));
    let lo = g.lo[a];
    if !(level.is_finite() && level > lo + 2.0 * g.d[a]) {
        return Err(FpError::config(
            "analysis.first_passage.levels_deg",
            format!("{:.3}", level.to_degrees()),
            format!(
                "knee levels above the knee domain's lower edge plus two cells ({:.3} deg)",
                (lo + 2.0 * g.d[a]).to_degrees()
            ),
        ));
    }
    if level < hi {
        let n = ((level - lo) / g.d[a] - 1e-9).ceil() as usize;
        g.n[a] = n;
        g.lo[a] = level - n as f64 * g.d[a];
        g.periodic[a] = false;
    }
    p.save_every_steps = p.n_steps.max(1);
    p.full_density = false;
    Ok(p)
}

/// `P(theta_k(0) > level)` of the initial Gaussian.
pub(crate) fn initial_tail(problem: &Problem, level: f64) -> f64 {
    let a = knee_axis(problem) as usize;
    let (m, s) = (problem.initial_mean[a], problem.initial_std[a]);
    0.5 * libm::erfc((level - m) / (s * std::f64::consts::SQRT_2))
}

/// One barrier solve: `P(max theta_k > level)` and how it is made up.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Exceedance {
    pub level_deg: f64,
    /// `P(max_{[0, T]} theta_k > level)`.
    pub probability: f64,
    /// Of it, the initial Gaussian's mass beyond the level.
    pub initial_beyond: f64,
    /// Probability that left through the other window edges first (reported; not part
    /// of the exceedance).
    pub other_exits: f64,
    pub wall_s: f64,
}

/// Solve `problem` with a barrier at `level` (rad) ([`barrier_problem`]). `on_step` sees
/// the barrier solve's steps.
pub fn exceedance(
    problem: &Problem,
    level: f64,
    pool: Option<&rayon::ThreadPool>,
    on_step: &mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
) -> Result<Exceedance> {
    let bp = barrier_problem(problem, level)?;
    let mut solver = match pool {
        Some(p) => p.install(|| Solver::for_problem(&bp)),
        None => Solver::for_problem(&bp),
    };
    let wall = solver.run(bp.schedule(), pool, &mut |_| Ok(()), on_step)?;
    Ok(exceedance_of(problem, level, &solver, wall))
}

/// The exceedance of `level` (rad) from the finished barrier solve `solver` of `problem`.
pub(crate) fn exceedance_of(
    problem: &Problem,
    level: f64,
    solver: &Solver,
    wall: f64,
) -> Exceedance {
    let e = solver.exit_probability();
    let k = 2 * knee_axis(problem) as usize;
    let q0 = initial_tail(problem, level);
    // The initial density is the Gaussian restricted to the window; what starts beyond
    // the barrier has already exceeded the level.
    let inside = 1.0 - q0;
    Exceedance {
        level_deg: level.to_degrees(),
        probability: q0 + inside * e[k + 1],
        initial_beyond: q0,
        other_exits: inside * (e.iter().sum::<f64>() - e[k + 1]),
        wall_s: wall,
    }
}

/// The distribution of the maximum knee angle over `[0, T]` at a ladder of levels.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MaxKneeDistribution {
    pub levels_deg: Vec<f64>,
    /// `P(max theta_k > L)` at each level.
    pub p_exceed: Vec<f64>,
    /// `P(max theta_k <= L) = 1 - p_exceed`.
    pub cdf: Vec<f64>,
    pub solves: Vec<Exceedance>,
}

/// The limit state over the whole swing: the knee exceeds the band or never reaches it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OverSwingResult {
    /// `"over_swing"`.
    pub definition: &'static str,
    pub band_deg: [f64; 2],
    pub threshold: f64,
    /// `P(max theta_k > hi)`.
    pub p_above: f64,
    /// `P(max theta_k < lo)`: the knee never reaches the band.
    pub p_below: f64,
    /// `p_above + p_below`.
    pub probability_outside: f64,
    pub reached: bool,
}

impl OverSwingResult {
    /// The verdict line ([`crate::problem::verdict_line`]).
    pub fn verdict(&self) -> String {
        crate::problem::verdict_line(
            self.reached,
            &format!(
                "max knee outside {}-{} deg over the swing",
                self.band_deg[0], self.band_deg[1]
            ),
            &format!("{:.4}", self.probability_outside),
            self.threshold,
        )
    }
}

/// The levels (deg) a problem's analysis asks for: the ladder of
/// `analysis.first_passage.levels_deg`, and the band's edges when the limit state is
/// defined over the swing; sorted, without repeats.
pub fn levels_needed(problem: &Problem) -> Vec<f64> {
    let mut v = problem.first_passage_levels_deg.clone();
    if let Some(ls) = problem
        .limit_state
        .filter(|l| l.definition == LimitDefinition::OverSwing)
    {
        v.extend(ls.band_deg);
    }
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// The solve of `level` (deg) among `solves` (the solves record the levels as given,
/// so they compare exactly).
fn at_level(solves: &[Exceedance], level: f64) -> Option<&Exceedance> {
    solves.iter().find(|s| s.level_deg == level)
}

/// The maximum-knee distribution at `levels` (deg) from the solves.
pub fn max_knee(levels: &[f64], solves: &[Exceedance]) -> MaxKneeDistribution {
    let pick: Vec<Exceedance> = levels
        .iter()
        .filter_map(|&l| at_level(solves, l))
        .cloned()
        .collect();
    MaxKneeDistribution {
        levels_deg: pick.iter().map(|s| s.level_deg).collect(),
        p_exceed: pick.iter().map(|s| s.probability).collect(),
        cdf: pick.iter().map(|s| 1.0 - s.probability).collect(),
        solves: pick,
    }
}

/// The over-the-swing limit state from the solves at the band's edges.
pub fn over_swing(ls: &LimitState, solves: &[Exceedance]) -> Option<OverSwingResult> {
    let at = |l: f64| at_level(solves, l).map(|s| s.probability);
    let (lo, hi) = (at(ls.band_deg[0])?, at(ls.band_deg[1])?);
    let p_below = (1.0 - lo).max(0.0);
    let p = hi + p_below;
    Some(OverSwingResult {
        definition: "over_swing",
        band_deg: ls.band_deg,
        threshold: ls.threshold,
        p_above: hi,
        p_below,
        probability_outside: p,
        reached: p > ls.threshold,
    })
}
