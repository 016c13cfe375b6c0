//! Automatic step control of the ensemble: the step is halved until the time-step bias of
//! every reported probability is small against its statistical error.
//!
//! **Estimate.** At a level with `s` steps per solver step the ensemble is run twice from
//! the same random numbers: the *fine* run at `h = dt / (2 s)` and the *coarse* run at
//! `2 h`, whose Brownian increments (or Ornstein–Uhlenbeck innovations) are exactly the
//! sums of the fine run's pairs. For each probability `Q` (a per-path indicator) the
//! difference `Delta = Q_2h - Q_h` has the paired standard error
//! `se_Delta = sqrt((mean(d^2) - Delta^2) / N)`, `d` the per-path indicator differences.
//! For a scheme of weak order `p >= 1` the fine run's bias is `|Delta| / (2^p - 1) <=
//! |Delta|`, so `|Delta|` is reported as the (conservative, order-one) **bias bound**.
//!
//! **Rule.** The level is accepted when, for every probability,
//! `|Delta| + se_Delta <= SE / 3`, `SE = sqrt(Q_h (1 - Q_h) / N)` the fine run's binomial
//! standard error; otherwise `s` doubles, up to [`MAX_SUBSTEPS`] fine steps per solver step
//! (then `converged = false`). The fine run of the accepted level is the result.
//!
//! **Probabilities controlled.** With a limit state (two degrees of freedom): the maximum
//! knee angle outside the band over the swing (exits counted), and the knee outside the
//! band at `t*` (the fine run's time of the largest knee median); with angle windows: the
//! fraction that has left by the end. Without any of them the first level is used.
//!
//! References: the Richardson estimate of the weak error, D. Talay, L. Tubaro, Stoch.
//! Anal. Appl. 8 (1990) 483–509; coupled coarse/fine paths as in M. B. Giles, Oper. Res.
//! 56 (2008) 607–617.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;

use crate::error::Result;
use crate::problem::Problem;

use super::kernel::Stepping;
use super::{monte_carlo_impl, ClosedLoop, McOptions, McResult, McScheme, McSummary};

/// The finest step the control tries: `dt / MAX_SUBSTEPS`.
pub const MAX_SUBSTEPS: usize = 64;

/// One probability at one level.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ProbabilityCheck {
    /// At the fine step `h` and the coarse step `2 h`.
    pub fine: f64,
    pub coarse: f64,
    /// `|Q_2h - Q_h|`, the bias bound of the fine value, and its paired standard error.
    pub bias: f64,
    pub bias_se: f64,
    /// The fine value's binomial standard error.
    pub standard_error: f64,
    /// `bias + bias_se <= standard_error / 3`.
    pub ok: bool,
}

/// One level of the control: the fine step and the checks of its coarse/fine pair.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StepLevel {
    pub substeps: usize,
    pub dt: f64,
    pub checks: BTreeMap<String, ProbabilityCheck>,
    pub accepted: bool,
}

/// The record of the step control (`summary.json` key `step_control`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StepControl {
    pub rule: &'static str,
    pub scheme: McScheme,
    /// The accepted fine steps per solver step, and the step.
    pub substeps: usize,
    pub dt: f64,
    /// `false` when even `dt / MAX_SUBSTEPS` did not meet the rule.
    pub converged: bool,
    pub levels: Vec<StepLevel>,
    /// Of the result (the accepted level): the bias bound and its standard error per
    /// probability.
    pub bias: BTreeMap<String, f64>,
    pub bias_se: BTreeMap<String, f64>,
    /// Wall time of all the runs.
    pub wall_s: f64,
}

impl StepControl {
    /// Record the control in the ensemble's summary: `step_control`, and the bias bound of
    /// the over-swing probability beside its standard error.
    pub fn attach(&self, summary: &mut McSummary) {
        if let Some(mk) = summary.max_knee.as_mut() {
            mk.bias = self.bias.get(MAX_KNEE).copied();
        }
        summary.step_control = Some(self.clone());
    }
}

const RULE: &str = "halve the step until |Q(2h) - Q(h)| + se <= SE(h) / 3 for every probability \
(common random numbers; |Q(2h) - Q(h)| bounds the bias of Q(h) for weak order >= 1)";
const MAX_KNEE: &str = "max_knee_outside";
const AT_T_STAR: &str = "limit_state_at_t_star";
const EXITED: &str = "exited_by_end";

/// Per-path indicators of the controlled probabilities of `r`; `k_star` is the saved
/// time of `t*`.
fn indicators(
    problem: &Problem,
    r: &McResult,
    k_star: Option<usize>,
) -> Vec<(&'static str, Vec<bool>)> {
    let f = &r.functionals;
    let mut out = Vec::new();
    let two = problem.grid.n[1] > 1;
    if let (Some(ls), true) = (&problem.limit_state, two) {
        let (a, b) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
        out.push((
            MAX_KNEE,
            f.theta_k_max
                .iter()
                .zip(&f.exit_time)
                .map(|(m, e)| *m < a || *m > b || !e.is_nan())
                .collect(),
        ));
        if let Some(k) = k_star {
            let nf = r.frames.len();
            out.push((
                AT_T_STAR,
                (0..r.paths)
                    .map(|i| {
                        let v = f.knee_frames[i * nf + k] as f64;
                        v.is_nan() || v < a || v > b
                    })
                    .collect(),
            ));
        }
    }
    let windows = (0..2).any(|a| problem.grid.n[a] > 1 && !problem.grid.periodic[a]);
    if windows {
        out.push((EXITED, f.exit_time.iter().map(|e| !e.is_nan()).collect()));
    }
    out
}

/// The coupled pair of the step control: the ensemble at `dt / opts.substeps` (fine) and
/// at twice that step (coarse) from the same random numbers, the coarse run's increments
/// the sums of the fine run's pairs. `opts.substeps` must be even. The fine run is
/// bitwise [`super::monte_carlo_opts`] with `opts`.
///
/// # Errors
/// As [`super::monte_carlo_opts`]; an odd or zero `substeps` is refused.
pub fn monte_carlo_coupled(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    opts: &McOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<(McResult, McResult)> {
    if opts.substeps == 0 || opts.substeps % 2 == 1 {
        return Err(crate::error::FpError::config(
            "substeps",
            opts.substeps,
            "an even number of fine steps per solver step (the coarse run takes half)",
        ));
    }
    pair(
        problem,
        closed,
        paths,
        seed,
        opts,
        opts.substeps / 2,
        false,
        pool,
    )
}

/// The fine run at `2 s` and the coarse run at `s` steps per solver step.
#[allow(clippy::too_many_arguments)]
fn pair(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    opts: &McOptions,
    s: usize,
    record_knee: bool,
    pool: Option<&rayon::ThreadPool>,
) -> Result<(McResult, McResult)> {
    let run = |substeps: usize, coarsen: usize| {
        let how = Stepping {
            scheme: opts.scheme,
            substeps,
            coarsen,
            crossing: opts.crossing,
            record_knee,
        };
        let o = McOptions { substeps, ..*opts };
        monte_carlo_impl(problem, closed, paths, seed, how, o, pool)
    };
    Ok((run(2 * s, 1)?, run(s, 2)?))
}

/// As [`super::monte_carlo_opts`] with the step chosen by the rule of this module
/// (`opts.substeps` is ignored): the result is the fine run of the accepted level,
/// with its [`StepControl`].
///
/// # Errors
/// As [`super::monte_carlo_opts`].
pub fn monte_carlo_auto(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    opts: &McOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<(McResult, StepControl)> {
    let start = Instant::now();
    let mut levels = Vec::new();
    let mut s = 1;
    loop {
        let (fine, coarse) = pair(problem, closed, paths, seed, opts, s, true, pool)?;
        let summary = super::summarize(problem, &fine);
        let k_star = summary
            .limit_state
            .as_ref()
            .and_then(|ls| fine.frames.iter().position(|f| f.t == ls.t_star));
        let (fi, ci) = (
            indicators(problem, &fine, k_star),
            indicators(problem, &coarse, k_star),
        );
        let n = paths as f64;
        let mut checks = BTreeMap::new();
        for ((name, a), (_, b)) in fi.iter().zip(&ci) {
            let qf = a.iter().filter(|v| **v).count() as f64 / n;
            let qc = b.iter().filter(|v| **v).count() as f64 / n;
            let flips = a.iter().zip(b).filter(|(x, y)| x != y).count() as f64 / n;
            let delta = qc - qf;
            let bias_se = ((flips - delta * delta).max(0.0) / n).sqrt();
            let se = (qf * (1.0 - qf) / n).sqrt();
            let bias = delta.abs();
            checks.insert(
                name.to_string(),
                ProbabilityCheck {
                    fine: qf,
                    coarse: qc,
                    bias,
                    bias_se,
                    standard_error: se,
                    ok: bias + bias_se <= se / 3.0,
                },
            );
        }
        let accepted = checks.values().all(|c| c.ok);
        levels.push(StepLevel {
            substeps: 2 * s,
            dt: fine.dt,
            checks: checks.clone(),
            accepted,
        });
        if accepted || 4 * s > MAX_SUBSTEPS {
            let mut result = fine;
            result.functionals.knee_frames = Vec::new();
            let sc = StepControl {
                rule: RULE,
                scheme: opts.scheme,
                substeps: 2 * s,
                dt: result.dt,
                converged: accepted,
                bias: checks.iter().map(|(k, c)| (k.clone(), c.bias)).collect(),
                bias_se: checks.iter().map(|(k, c)| (k.clone(), c.bias_se)).collect(),
                levels,
                wall_s: start.elapsed().as_secs_f64(),
            };
            return Ok((result, sc));
        }
        s *= 2;
    }
}

/// The ensemble as `fpgait mc` and the Python `monte_carlo` run it: at the fixed step of
/// `substeps` when given, else with the step control of this module (`opts.substeps`
/// is then ignored); the summary carries the control's levels and bias bounds.
///
/// # Errors
/// As [`super::monte_carlo_opts`].
pub fn ensemble(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    opts: &McOptions,
    substeps: Option<usize>,
    pool: Option<&rayon::ThreadPool>,
) -> Result<(McResult, McSummary, Option<StepControl>)> {
    let (r, control) = match substeps {
        Some(k) => {
            let o = McOptions {
                substeps: k,
                ..*opts
            };
            (
                super::monte_carlo_opts(problem, closed, paths, seed, &o, pool)?,
                None,
            )
        }
        None => {
            let (r, c) = monte_carlo_auto(problem, closed, paths, seed, opts, pool)?;
            (r, Some(c))
        }
    };
    let mut summary = super::summarize(problem, &r);
    if let Some(c) = &control {
        c.attach(&mut summary);
    }
    Ok((r, summary, control))
}
