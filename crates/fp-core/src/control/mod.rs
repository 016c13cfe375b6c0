//! Risk-optimal valve control: the valve setting, as feedback `u(t, x)` or as a schedule
//! `u(t)` over the swing, that minimizes the probability of the limit state (plus an
//! optional effort penalty) (docs/method.md, "Risk-optimal valve control").
//!
//! * [`semi_lagrangian`]: the monotone semi-Lagrangian step of the swing SDE;
//! * [`dp`]: the dynamic-programming (Hamilton–Jacobi–Bellman) step, policy evaluation
//!   and the exact forward step;
//! * this module: the valve problem of a config (its admissible settings, models, grid,
//!   objective), the feedback optimum, the best constant valve, the schedule by
//!   forward–backward sweeps, and the policies the closed-loop Monte Carlo runs.
//!
//! **Cost.** `J = P(limit state) + effort * E[(1/T) int_0^T u^2 dt]` (and, for a
//! schedule, `+ rate * sum_k (u_k - u_{k-1})^2` over its phases).
//!
//! **Schedule** (open loop, `u` constant on each of `phases` intervals): coordinate
//! descent by forward–backward sweeps. A backward pass under the current schedule gives
//! `V` at every phase boundary; then, phase by phase in time order, the density `p` at the
//! phase start (forward, the exact adjoint of the backward step) and `V` at its end price
//! every admissible setting of that phase exactly, `J(u) = <p, V_u> + J_before`, and the
//! best replaces it. `J` never increases; the sweeps stop when no phase changes (a
//! coordinate-wise minimum, started from the best constant valve).

pub mod dp;
pub mod semi_lagrangian;

use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

pub use crate::config::ControlConfig;

use crate::error::{FpError, Result};
use crate::grid::{Axis, Grid};
use crate::mc::ValvePolicy;
use crate::model::{Model, VelDiffusion};
use crate::problem::{LimitDefinition, Problem};
use dp::{Dp, Objective, Timing};
use semi_lagrangian::{ControlledSystem, SemiLagrangian};

/// Feedback on the state or an open-loop schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlKind {
    Feedback,
    Schedule,
}

/// The validated `[control]` settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlSpec {
    pub kind: ControlKind,
    pub values: Vec<f64>,
    pub effort: f64,
    pub rate: f64,
    pub phases: usize,
}

impl ControlSpec {
    /// From the config's `[control]` (defaults when absent).
    pub fn from_config(c: Option<&ControlConfig>) -> Result<ControlSpec> {
        let d = ControlConfig::default();
        let c = c.unwrap_or(&d);
        let kind = match c.kind.as_deref() {
            None | Some("feedback") => ControlKind::Feedback,
            Some("schedule") => ControlKind::Schedule,
            Some(o) => {
                return Err(FpError::config(
                    "control.kind",
                    format!("\"{o}\""),
                    "\"feedback\" (u(t, x) on the grid) or \"schedule\" (u(t) over the swing)",
                ))
            }
        };
        let values = match (&c.values, c.interval) {
            (Some(_), Some(_)) => {
                return Err(FpError::config(
                    "control.interval",
                    "set",
                    "either `control.values` or `control.interval`, not both",
                ))
            }
            (Some(v), None) => v.clone(),
            (None, Some([a, b])) => {
                let n = c.points.unwrap_or(11);
                if !(2..=255).contains(&n) {
                    return Err(FpError::config(
                        "control.points",
                        n,
                        "2 to 255 settings across the interval",
                    ));
                }
                if !(a.is_finite() && b.is_finite() && a < b) {
                    return Err(FpError::config(
                        "control.interval",
                        format!("[{a}, {b}]"),
                        "[a, b] with 0 <= a < b <= 1",
                    ));
                }
                (0..n)
                    .map(|k| a + (b - a) * k as f64 / (n - 1) as f64)
                    .collect()
            }
            (None, None) => vec![0.0, 0.25, 0.5, 0.75, 1.0],
        };
        if let (Some(n), None) = (c.points, c.interval) {
            return Err(FpError::config(
                "control.points",
                n,
                "`control.points` goes with `control.interval`",
            ));
        }
        if values.is_empty()
            || values.len() > 255
            || values.iter().any(|v| !(0.0..=1.0).contains(v))
        {
            return Err(FpError::config(
                "control.values",
                format!("{values:?}"),
                "1 to 255 valve settings in [0, 1]",
            ));
        }
        let non_neg = |key: &str, v: Option<f64>| -> Result<f64> {
            let v = v.unwrap_or(0.0);
            if v.is_finite() && v >= 0.0 {
                Ok(v)
            } else {
                Err(FpError::config(key, v, "a weight >= 0"))
            }
        };
        let effort = non_neg("control.effort", c.effort)?;
        let rate = non_neg("control.rate", c.rate)?;
        if kind == ControlKind::Feedback && rate > 0.0 {
            return Err(FpError::config(
                "control.rate",
                rate,
                "0 for kind = \"feedback\" (a penalty on the valve's rate of change needs \
                 kind = \"schedule\")",
            ));
        }
        let phases = c.phases.unwrap_or(8);
        if phases == 0 || (kind == ControlKind::Feedback && c.phases.is_some()) {
            return Err(FpError::config(
                "control.phases",
                phases,
                "a number of phases >= 1, for kind = \"schedule\"",
            ));
        }
        Ok(ControlSpec {
            kind,
            values,
            effort,
            rate,
            phases,
        })
    }
}

/// The problem's model rebuilt at each valve setting (`model.knee.valve = u`).
pub fn valve_models(
    problem: &Problem,
    base_dir: &Path,
    values: &[f64],
) -> Result<Vec<Arc<dyn Model>>> {
    use crate::config::ModelKind;
    let m = &problem.config.model;
    let has_valve = match m.kind {
        ModelKind::TwoLink | ModelKind::Mlp => true,
        ModelKind::Linear => m.knee.is_some(),
        _ => false,
    };
    if !has_valve {
        return Err(FpError::config(
            "model.kind",
            format!("\"{}\"", m.kind.name()),
            "a model with a knee valve for control: \"two_link\", \"mlp\", or \"linear\" \
             with `[model.knee]` damping",
        ));
    }
    values
        .iter()
        .map(|&u| {
            let mut c = problem.config.clone();
            c.model.knee.get_or_insert_with(Default::default).valve = Some(u);
            Ok(c.build(base_dir)?.model)
        })
        .collect()
}

/// The valve as a [`ControlledSystem`]: one model per setting, effort per unit time.
pub struct ValveSystem {
    pub values: Vec<f64>,
    pub models: Vec<Arc<dyn Model>>,
    /// `effort / T`: the running cost is `effort_rate * u^2`.
    pub effort_rate: f64,
}

impl ControlledSystem for ValveSystem {
    fn values(&self) -> &[f64] {
        &self.values
    }
    fn accel(&self, iu: usize, x: [f64; 4]) -> [f64; 2] {
        self.models[iu].accel(x)
    }
    fn diffusion(&self, iu: usize, x: [f64; 4]) -> VelDiffusion {
        self.models[iu].diffusion(x)
    }
    fn running_cost(&self, iu: usize, _x: [f64; 4]) -> f64 {
        self.effort_rate * self.values[iu] * self.values[iu]
    }
}

/// The grid the control is solved on: the lab domain with `cells` per axis (default the
/// config's), the knee axis with both band edges on cell faces, ending at `hi` for the
/// over-the-swing objective.
pub fn control_grid(problem: &Problem, cells: Option<[usize; 4]>, lo: f64, hi: f64) -> Grid {
    let over = problem
        .limit_state
        .map(|l| l.definition == LimitDefinition::OverSwing)
        .unwrap_or(true);
    let mut g = crate::risk::risk_problem(problem, cells).grid;
    let m = ((hi - lo) / g.d[1]).round().max(1.0);
    let d = (hi - lo) / m;
    let top = if over {
        hi
    } else {
        g.hi(Axis::ThetaK).max(hi + d)
    };
    // Cells below lo: as many as the window had (at least two).
    let below = (((lo - g.lo[1]) / d).ceil() as usize).max(2);
    let above = ((top - hi) / d - 1e-9).ceil().max(0.0) as usize;
    g.d[1] = d;
    g.n[1] = below + m as usize + above;
    g.lo[1] = lo - below as f64 * d;
    g.periodic[1] = false;
    g
}

/// A recorded feedback policy: the setting index per control interval, mode and cell.
#[derive(Debug, Clone)]
pub struct FeedbackPolicy {
    pub grid: Grid,
    pub values: Vec<f64>,
    /// Length of a control interval (s); interval `s` covers `[s dt, (s + 1) dt)`.
    pub slice_dt: f64,
    pub slices: usize,
    /// 2 over the swing (0: the band's lower edge reached, 1: not yet), 1 at t*.
    pub modes: usize,
    /// The band's lower edge (rad): mode 0 once the knee maximum has reached it.
    pub lo: f64,
    pub index: Vec<u8>,
}

impl FeedbackPolicy {
    /// The cell of `x` on the policy grid (outside the grid: the nearest cell).
    pub fn cell(&self, x: &[f64; 4]) -> usize {
        let g = &self.grid;
        let mut m = [0usize; 4];
        for a in 0..4 {
            if g.n[a] > 1 {
                let v = if a < 2 && g.periodic[a] {
                    crate::grid::wrap_angle(x[a])
                } else {
                    x[a]
                };
                let i = ((v - g.lo[a]) / g.d[a]).floor();
                m[a] = (i.max(0.0) as usize).min(g.n[a] - 1);
            }
        }
        g.index(m)
    }
}

impl ValvePolicy for FeedbackPolicy {
    fn valve_index(&self, t: f64, x: &[f64; 4], knee_max: f64) -> usize {
        let s = ((t / self.slice_dt + 1e-9).floor().max(0.0) as usize).min(self.slices - 1);
        let m = if self.modes == 2 && knee_max < self.lo {
            1
        } else {
            0
        };
        let n = self.grid.cells();
        self.index[(s * self.modes + m) * n + self.cell(x)] as usize
    }
}

/// A schedule: setting index per phase, phase `k` over `[edges[k], edges[k + 1])`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SchedulePolicy {
    pub values: Vec<f64>,
    pub edges_s: Vec<f64>,
    pub index: Vec<usize>,
}

impl ValvePolicy for SchedulePolicy {
    fn valve_index(&self, t: f64, _x: &[f64; 4], _knee_max: f64) -> usize {
        let k = self.edges_s[1..]
            .iter()
            .position(|&e| t < e - 1e-12)
            .unwrap_or(self.index.len() - 1);
        self.index[k]
    }
}

/// One policy's result from the initial Gaussian.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyRisk {
    /// The limit-state probability.
    pub probability: f64,
    /// The cost `J` (the probability plus the penalties).
    pub cost: f64,
}

/// The best constant valve and every constant's risk.
#[derive(Debug, Clone, Serialize)]
pub struct ConstantRisk {
    pub valve: f64,
    pub probability: f64,
    pub cost: f64,
    /// Every admissible setting's probability, in `values` order.
    pub probabilities: Vec<f64>,
}

/// The report of `fpgait control` (`control.json`).
#[derive(Debug, Clone, Serialize)]
pub struct ControlReport {
    pub kind: ControlKind,
    pub definition: LimitDefinition,
    pub band_deg: [f64; 2],
    pub threshold: f64,
    pub values: Vec<f64>,
    pub effort: f64,
    pub rate: f64,
    /// The optimal policy as recorded and simulated (feedback: the minimizer at the start
    /// of each control interval, held for the interval).
    pub optimal: PolicyRisk,
    /// The dynamic program's own value from the initial Gaussian (feedback: the
    /// minimizer at every sub-step; a lower bound within the scheme).
    pub dynamic_programming_cost: f64,
    pub constant: ConstantRisk,
    /// `constant.cost - optimal.cost`.
    pub improvement: f64,
    /// Schedule only: the setting per phase and the phase edges (s).
    pub schedule: Option<SchedulePolicy>,
    pub sweeps: usize,
    pub horizon_s: f64,
    pub control_interval_s: f64,
    pub substeps: usize,
    pub substep_s: f64,
    pub cells: usize,
    pub grid_n: [usize; 4],
    pub cells_per_initial_std: [f64; 4],
    pub wall_s: f64,
}

/// Everything `fpgait control` writes.
pub struct ControlSolution {
    pub report: ControlReport,
    pub grid: Grid,
    /// Feedback: the recorded policy.
    pub feedback: Option<FeedbackPolicy>,
    /// The optimal value at `t = 0` per mode, and the best constant valve's.
    pub value: Vec<Vec<f64>>,
    pub constant_value: Vec<Vec<f64>>,
}

/// How far a control solve has come ([`solve_with_progress`]): its backward steps so
/// far, each counted once per setting it evaluates at every cell (a minimizing step
/// counts all of them, a step under a given control one), and their total where it is
/// known before the solve (a feedback valve; a schedule's sweeps stop when no phase
/// changes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlProgress {
    pub done: u64,
    pub total: Option<u64>,
}

/// Solve the control problem of `problem` (its `[control]`, limit state and initial
/// Gaussian) on the grid of [`control_grid`].
pub fn solve(
    problem: &Problem,
    base_dir: &Path,
    cells: Option<[usize; 4]>,
) -> Result<ControlSolution> {
    solve_with_progress(problem, base_dir, cells, &|_| {})
}

/// [`solve`], telling `on_progress` after every backward step how far it has come.
pub fn solve_with_progress(
    problem: &Problem,
    base_dir: &Path,
    cells: Option<[usize; 4]>,
    on_progress: &(dyn Fn(ControlProgress) + Sync),
) -> Result<ControlSolution> {
    let start = std::time::Instant::now();
    let spec = ControlSpec::from_config(problem.config.control.as_ref())?;
    let ls = problem.limit_state.ok_or_else(|| {
        FpError::config(
            "analysis.limit_state",
            "missing",
            "a `[analysis.limit_state]` table (band_deg, threshold): the control minimizes the probability of leaving its band",
        )
    })?;
    let (lo, hi) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
    let grid = control_grid(problem, cells, lo, hi);
    let over = ls.definition == LimitDefinition::OverSwing;
    // The horizon: the swing (over it), or the noiseless swing's knee peak (at t*).
    let slices = if over {
        problem.n_steps
    } else {
        peak_step(problem).max(1)
    };
    let horizon = slices as f64 * problem.dt;
    let models = valve_models(problem, base_dir, &spec.values)?;
    let sys = ValveSystem {
        values: spec.values.clone(),
        models,
        effort_rate: spec.effort / horizon,
    };
    let sl = SemiLagrangian::new(&sys, &grid, problem.dt, over);
    let k_lo = ((lo - grid.lo[1]) / grid.d[1]).round() as usize;
    let objective = if over {
        Objective::OverSwing { k_lo }
    } else {
        let terminal = (0..grid.cells())
            .map(|c| {
                let k = semi_lagrangian::multi_index(&grid, c)[1];
                if k < k_lo || k >= k_lo + ((hi - lo) / grid.d[1]).round() as usize {
                    1.0
                } else {
                    0.0
                }
            })
            .collect();
        Objective::Terminal {
            terminal,
            exit_value: 1.0,
        }
    };
    let timing = Timing::new(problem.dt, slices, 1);
    // Backward steps in settings evaluated per cell: each constant setting (probability,
    // and cost with an effort penalty), the minimization over all of them, and the
    // recorded policy's evaluation (the same two).
    let (nu, twice) = (spec.values.len() as u64, 1 + u64::from(spec.effort > 0.0));
    let total = match spec.kind {
        ControlKind::Feedback => Some(timing.steps() as u64 * (nu * twice + nu + twice)),
        ControlKind::Schedule => None,
    };
    let done = std::sync::atomic::AtomicU64::new(0);
    let tick = |units: u64| {
        let d = done.fetch_add(units, std::sync::atomic::Ordering::Relaxed) + units;
        on_progress(ControlProgress { done: d, total });
    };
    let dp = Dp {
        sl: &sl,
        objective,
        timing,
        tick: Some(&tick),
    };
    // The initial Gaussian: its mass above the grid has left the band already.
    let top = grid.hi(Axis::ThetaK);
    let q0 = crate::first_passage::initial_tail(problem, top);
    let p0 = crate::solver::gaussian_density(&grid, problem.initial_mean, problem.initial_std);
    let p_modes = dp.initial_modes(&p0);
    let price = |v: &[Vec<f64>]| q0 + (1.0 - q0) * dp.pair(&p_modes, v);
    // Every constant setting (probability and cost).
    let nu = spec.values.len();
    let mut const_prob = Vec::with_capacity(nu);
    let mut const_cost = Vec::with_capacity(nu);
    let mut const_values = Vec::with_capacity(nu);
    for iu in 0..nu {
        let f = move |_: usize, _: usize, _: usize| iu;
        let vp = dp.evaluate(&f, false);
        const_prob.push(price(&vp));
        let vc = if spec.effort > 0.0 {
            dp.evaluate(&f, true)
        } else {
            vp
        };
        const_cost.push(price(&vc));
        const_values.push(vc);
    }
    let best = (0..nu)
        .min_by(|&a, &b| const_cost[a].total_cmp(&const_cost[b]))
        .unwrap();
    let constant = ConstantRisk {
        valve: spec.values[best],
        probability: const_prob[best],
        cost: const_cost[best],
        probabilities: const_prob.clone(),
    };
    let constant_value = const_values.swap_remove(best);
    let (optimal, dp_cost, value, feedback, schedule, sweeps) = match spec.kind {
        ControlKind::Feedback => {
            let opt = dp.optimum();
            let dp_cost = price(&opt.value);
            let policy = FeedbackPolicy {
                grid: grid.clone(),
                values: spec.values.clone(),
                slice_dt: problem.dt,
                slices,
                modes: dp.objective.modes(),
                lo,
                index: opt.policy,
            };
            let (n, modes, per) = (grid.cells(), policy.modes, timing.per_slice);
            let held = |step: usize, m: usize, x: usize| {
                policy.index[((step / per) * modes + m) * n + x] as usize
            };
            let vp = dp.evaluate(&held, false);
            let vc = if spec.effort > 0.0 {
                dp.evaluate(&held, true)
            } else {
                vp.clone()
            };
            let optimal = PolicyRisk {
                probability: price(&vp),
                cost: price(&vc),
            };
            (optimal, dp_cost, opt.value, Some(policy), None, 0)
        }
        ControlKind::Schedule => {
            let (sched, sweeps) = schedule_sweeps(&dp, &spec, &p_modes, q0, best);
            let per = timing.per_slice;
            let edges = phase_edges(slices, spec.phases);
            let phase_of = |step: usize| {
                let s = step / per;
                edges[1..]
                    .iter()
                    .position(|&e| s < e)
                    .unwrap_or(edges.len() - 2)
            };
            let f = |step: usize, _: usize, _: usize| sched[phase_of(step)];
            let vp = dp.evaluate(&f, false);
            let vc = if spec.effort > 0.0 {
                dp.evaluate(&f, true)
            } else {
                vp.clone()
            };
            let rate_pen = spec.rate
                * sched
                    .windows(2)
                    .map(|w| (spec.values[w[1]] - spec.values[w[0]]).powi(2))
                    .sum::<f64>();
            let cost = price(&vc) + rate_pen;
            let optimal = PolicyRisk {
                probability: price(&vp),
                cost,
            };
            let sp = SchedulePolicy {
                values: spec.values.clone(),
                edges_s: edges.iter().map(|&e| e as f64 * problem.dt).collect(),
                index: sched,
            };
            (optimal, cost, vc, None, Some(sp), sweeps)
        }
    };
    let report = ControlReport {
        kind: spec.kind,
        definition: ls.definition,
        band_deg: ls.band_deg,
        threshold: ls.threshold,
        values: spec.values.clone(),
        effort: spec.effort,
        rate: spec.rate,
        improvement: constant.cost - optimal.cost,
        optimal,
        dynamic_programming_cost: dp_cost,
        constant,
        schedule,
        sweeps,
        horizon_s: horizon,
        control_interval_s: problem.dt,
        substeps: timing.per_slice,
        substep_s: timing.h,
        cells: grid.cells(),
        grid_n: grid.n,
        cells_per_initial_std: std::array::from_fn(|a| {
            if grid.n[a] > 1 {
                problem.initial_std[a] / grid.d[a]
            } else {
                0.0
            }
        }),
        wall_s: start.elapsed().as_secs_f64(),
    };
    Ok(ControlSolution {
        report,
        grid,
        feedback,
        value,
        constant_value,
    })
}

/// The step of the noiseless swing's knee maximum (the at-t* horizon).
fn peak_step(problem: &Problem) -> usize {
    let times: Vec<f64> = (0..=problem.n_steps)
        .map(|k| k as f64 * problem.dt)
        .collect();
    let traj = crate::noiseless::noiseless_trajectory(
        &*problem.model,
        problem.initial_mean,
        &times,
        problem.dt / 4.0,
    );
    let a = if problem.grid.n[1] > 1 { 1 } else { 0 };
    (0..traj.len())
        .max_by(|&i, &j| traj[i][a].total_cmp(&traj[j][a]))
        .unwrap_or(0)
}

/// Phase edges in control intervals: `k * slices / phases`, rounded.
pub fn phase_edges(slices: usize, phases: usize) -> Vec<usize> {
    let k = phases.min(slices).max(1);
    (0..=k)
        .map(|i| ((i as f64 * slices as f64 / k as f64).round()) as usize)
        .collect()
}

/// Forward–backward sweeps for the schedule (see the module docs); returns the setting
/// per phase and the number of sweeps.
fn schedule_sweeps(
    dp: &Dp,
    spec: &ControlSpec,
    p_modes: &[Vec<f64>],
    q0: f64,
    start: usize,
) -> (Vec<usize>, usize) {
    let per = dp.timing.per_slice;
    let edges = phase_edges(dp.timing.slices, spec.phases);
    let k = edges.len() - 1;
    let mut sched = vec![start; k];
    let rate_term = |s: &[usize], at: usize, u: usize| -> f64 {
        let mut r = 0.0;
        if at > 0 {
            r += (spec.values[u] - spec.values[s[at - 1]]).powi(2);
        }
        if at + 1 < s.len() {
            r += (spec.values[s[at + 1]] - spec.values[u]).powi(2);
        }
        spec.rate * r
    };
    let with_cost = spec.effort > 0.0;
    let mut sweeps = 0;
    for _ in 0..12 {
        sweeps += 1;
        // V at every phase boundary under the current schedule.
        let mut at = vec![dp.terminal(); k + 1];
        for ph in (0..k).rev() {
            let u = sched[ph];
            let f = move |_: usize, _: usize, _: usize| u;
            at[ph] = dp.evaluate_from(
                at[ph + 1].clone(),
                edges[ph] * per,
                edges[ph + 1] * per,
                &f,
                with_cost,
            );
        }
        let mut p = p_modes.to_vec();
        let mut acc = 0.0;
        let mut changed = false;
        for ph in 0..k {
            let (from, to) = (edges[ph] * per, edges[ph + 1] * per);
            let price = |u: usize| {
                let f = move |_: usize, _: usize, _: usize| u;
                let v = dp.evaluate_from(at[ph + 1].clone(), from, to, &f, with_cost);
                (1.0 - q0) * (acc + dp.pair(&p, &v)) + rate_term(&sched, ph, u)
            };
            let current = price(sched[ph]);
            let (mut best, mut bi) = (current, sched[ph]);
            for u in 0..spec.values.len() {
                if u == sched[ph] {
                    continue;
                }
                let c = price(u);
                if c < best - 1e-12 {
                    best = c;
                    bi = u;
                }
            }
            if bi != sched[ph] {
                sched[ph] = bi;
                changed = true;
            }
            acc += dp.forward(&mut p, from, to, sched[ph], with_cost);
        }
        if !changed {
            break;
        }
    }
    (sched, sweeps)
}
