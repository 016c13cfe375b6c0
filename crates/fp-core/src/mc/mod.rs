//! Monte Carlo: an ensemble of exactly the SDE the Fokker–Planck solver takes
//! (docs/method.md, "Monte Carlo"), as the independent check of the density and as the
//! source of path functionals (the maximum knee angle over the swing) that a density at
//! fixed times cannot give.
//!
//! **SDE.** `d theta = omega dt`, `d omega = a(x) dt + b(x) dW` with `b b^T = 2 D(x)`
//! (velocity block), the drift and diffusion evaluated by the same [`Model`] code the
//! solver uses. **Schemes** ([`McScheme`], the one-step maps in `scheme`): Euler–Maruyama
//! (`em`, weak order 1) and Platen's weak order-2 scheme (`weak2`), with the solver's `dt`
//! divided by `substeps`; `L` the Cholesky factor of `2 D`, `z` standard normal by
//! the ziggurat method. [`monte_carlo_auto`] chooses the step: it halves it until the
//! time-step bias of every reported probability, estimated from two step sizes with common
//! random numbers, is below a third of its standard error (`step_control`). With
//! `noise.kind = "colored"` the force is `b(x) eta` with `eta` an Ornstein–Uhlenbeck
//! process of correlation time `tau_c` (the physical coloured-noise SDE whose density the
//! telegraph equation approximates; see `kernel`), so the Monte Carlo and the telegraph
//! solve of one config can be compared.
//!
//! **Boundaries, matching the FP domain.** Periodic angles are wrapped to `[-pi, pi)`; a
//! path that leaves an angle window is absorbed there (its exit time recorded), which is
//! what the window's outflow edge does to the density; with the crossing correction a
//! crossing inside a step counts too (`kernel`). Velocities are reflected at the
//! domain walls (`omega -> 2 hi - omega`), the path-wise counterpart of the zero-flux walls.
//!
//! **Reproducibility.** Path `i` draws its normals from ChaCha8 stream `i` of the seed
//! (a counter-based generator: no state is shared between paths), paths are processed in
//! fixed blocks, histograms are integer counts and moment sums are added block by block
//! in index order: the same seed gives bitwise the same result on any number of threads.
//!
//! References: P. E. Kloeden, E. Platen, *Numerical Solution of Stochastic Differential
//! Equations*, Springer 1992, §9.1 and §14.1; D. J. Bernstein, ChaCha (2008).

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::error::{FpError, Result};
use crate::problem::Problem;

mod histogram;
mod kernel;
mod scheme;
mod step_control;
mod streams;
mod summary;

use std::sync::Arc;

use crate::model::Model;
use histogram::BlockOut;
use kernel::{run_block, Stepping};
pub use step_control::{
    ensemble, monte_carlo_auto, monte_carlo_coupled, ProbabilityCheck, StepControl, StepLevel,
    MAX_SUBSTEPS,
};
pub use summary::{sample_quantile, summarize, MaxKneeResult, McSummary, McTiming};

/// The time-stepping scheme of the ensemble.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum McScheme {
    /// Euler–Maruyama, weak order 1.
    #[serde(rename = "em")]
    EulerMaruyama,
    /// Platen's explicit weak order-2 scheme (stochastic Heun for velocity-independent
    /// diffusion).
    #[serde(rename = "weak2")]
    Weak2,
}

impl McScheme {
    /// The weak order `p` (the step-control rule uses the conservative `p = 1` bound).
    pub fn weak_order(self) -> u32 {
        match self {
            McScheme::EulerMaruyama => 1,
            McScheme::Weak2 => 2,
        }
    }

    /// The `summary.json` `method` name.
    pub fn method(self) -> &'static str {
        match self {
            McScheme::EulerMaruyama => "euler_maruyama",
            McScheme::Weak2 => "platen_weak2",
        }
    }
}

impl std::str::FromStr for McScheme {
    type Err = FpError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "em" | "euler_maruyama" => Ok(McScheme::EulerMaruyama),
            "weak2" => Ok(McScheme::Weak2),
            _ => Err(FpError::config("--scheme", s, "one of em, weak2")),
        }
    }
}

/// How the ensemble is stepped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct McOptions {
    pub scheme: McScheme,
    /// Steps per solver step (the step is `dt / substeps`).
    pub substeps: usize,
    /// The exit-time correction between steps (the cubic Hermite path of each step is
    /// checked against the window edges and enters the path maxima).
    pub crossing: bool,
}

impl McOptions {
    /// The default of `fpgait mc`: weak2 with the crossing correction at `substeps`.
    pub fn weak2(substeps: usize) -> Self {
        McOptions {
            scheme: McScheme::Weak2,
            substeps,
            crossing: true,
        }
    }

    /// Plain Euler–Maruyama at `substeps`, no crossing correction
    /// ([`monte_carlo_with`]).
    pub fn em(substeps: usize) -> Self {
        McOptions {
            scheme: McScheme::EulerMaruyama,
            substeps,
            crossing: false,
        }
    }
}

/// Paths per work unit (fixed, so the reduction order does not depend on threads).
const BLOCK: usize = 2048;

/// Histograms and moments of the ensemble at one saved time.
#[derive(Debug, Clone, Default)]
pub struct McFrame {
    pub t: f64,
    /// Counts per `(theta_h, theta_k)` cell (C order) of the paths still in the domain.
    pub counts_theta: Vec<u64>,
    /// Counts per `(omega_h, omega_k)` cell.
    pub counts_omega: Vec<u64>,
    /// 1-DOF only: counts per `(theta, omega)` cell (the full joint histogram).
    pub counts_joint: Vec<u64>,
    /// Paths still in the domain.
    pub alive: u64,
    /// Mean and covariance over the paths still in the domain.
    pub mean: [f64; 4],
    pub cov: [[f64; 4]; 4],
}

/// Per-path functionals over the whole run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PathFunctionals {
    /// Largest knee angle of each path (rad) and its time (s). 1-DOF: the hip angle.
    pub theta_k_max: Vec<f64>,
    pub t_theta_k_max: Vec<f64>,
    /// Largest hip angle of each path (rad) and its time (s).
    pub theta_h_max: Vec<f64>,
    pub t_theta_h_max: Vec<f64>,
    /// Time the path left an angle window (s), NaN if it never did.
    pub exit_time: Vec<f64>,
    /// Step control only: each path's knee angle at every saved time, path-major (NaN
    /// once the path has left).
    #[serde(skip)]
    pub knee_frames: Vec<f32>,
}

/// The ensemble's result.
#[derive(Debug, Clone)]
pub struct McResult {
    pub paths: usize,
    pub seed: u64,
    /// The Monte Carlo step (the solver's `dt / substeps`).
    pub dt: f64,
    pub options: McOptions,
    pub frames: Vec<McFrame>,
    pub functionals: PathFunctionals,
    pub wall_s: f64,
    pub threads: usize,
}

impl McResult {
    /// Paths per second of wall time.
    pub fn paths_per_s(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.paths as f64 / self.wall_s
        } else {
            0.0
        }
    }
}

/// A valve policy the closed-loop Monte Carlo follows: the index of the setting to use
/// at time `t` in state `x`, given the knee maximum so far (which tells whether the band's
/// lower edge has been reached).
pub trait ValvePolicy: Sync {
    fn valve_index(&self, t: f64, x: &[f64; 4], knee_max: f64) -> usize;
}

/// The closed loop: one model per valve setting and the policy choosing among them at
/// every Euler–Maruyama step (from the state at the step's start).
pub struct ClosedLoop<'a> {
    pub models: &'a [Arc<dyn Model>],
    pub policy: &'a dyn ValvePolicy,
}

/// Run `paths` Euler–Maruyama paths of `problem` from its Gaussian initial condition,
/// saving histograms at the solver's frame times, on `pool` when given.
///
/// # Errors
/// [`FpError::InvalidConfig`] for `paths = 0`; [`FpError::NonFinitePath`] if the model
/// returns a non-finite drift on a path.
pub fn monte_carlo(
    problem: &Problem,
    paths: usize,
    seed: u64,
    pool: Option<&rayon::ThreadPool>,
) -> Result<McResult> {
    monte_carlo_with(problem, paths, seed, 1, pool)
}

/// As [`monte_carlo`] with `substeps` Euler–Maruyama steps of `dt / substeps` per solver
/// step (frames stay at the solver's save times). Euler–Maruyama is weak order 1, and path
/// maxima converge more slowly still, so a limit-state verdict from the paths should be
/// checked at a finer step than the Fokker–Planck solve needs.
///
/// # Errors
/// As [`monte_carlo`]; `substeps = 0` is refused.
pub fn monte_carlo_with(
    problem: &Problem,
    paths: usize,
    seed: u64,
    substeps: usize,
    pool: Option<&rayon::ThreadPool>,
) -> Result<McResult> {
    monte_carlo_opts(problem, None, paths, seed, &McOptions::em(substeps), pool)
}

/// The ensemble with the scheme, step and crossing correction of `opts`, open loop
/// (`closed = None`) or with the valve chosen along each path by a policy.
///
/// # Errors
/// As [`monte_carlo`]; `substeps = 0` is refused.
pub fn monte_carlo_opts(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    opts: &McOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<McResult> {
    if opts.substeps == 0 {
        return Err(FpError::config(
            "--substeps",
            0,
            "at least 1 Monte Carlo step per solver step",
        ));
    }
    let how = Stepping {
        scheme: opts.scheme,
        substeps: opts.substeps,
        coarsen: 1,
        crossing: opts.crossing,
        record_knee: false,
    };
    monte_carlo_impl(problem, closed, paths, seed, how, *opts, pool)
}

/// As [`monte_carlo_with`], with the valve chosen along each path by `closed.policy`
/// (the problem's own model is not used).
pub fn monte_carlo_closed_loop(
    problem: &Problem,
    closed: &ClosedLoop,
    paths: usize,
    seed: u64,
    substeps: usize,
    pool: Option<&rayon::ThreadPool>,
) -> Result<McResult> {
    monte_carlo_opts(
        problem,
        Some(closed),
        paths,
        seed,
        &McOptions::em(substeps),
        pool,
    )
}

/// The ensemble stepped as `how`; `options` is what the result reports (the fine
/// run's options for a coupled coarse run).
fn monte_carlo_impl(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    how: Stepping,
    options: McOptions,
    pool: Option<&rayon::ThreadPool>,
) -> Result<McResult> {
    if paths == 0 {
        return Err(FpError::config("--paths", 0, "at least 1 path"));
    }
    let run = || run_blocks(problem, closed, paths, seed, how);
    let start = Instant::now();
    let (blocks, threads) = match pool {
        Some(p) => (p.install(run), p.current_num_threads()),
        None => (run(), rayon::current_num_threads()),
    };
    let wall_s = start.elapsed().as_secs_f64();
    let blocks: Vec<BlockOut> = blocks.into_iter().collect::<Result<_>>()?;
    let grid = &problem.grid;
    let n_frames = blocks[0].alive.len();
    let times = problem.schedule().times();
    let mut frames = Vec::with_capacity(n_frames);
    for k in 0..n_frames {
        let mut f = McFrame {
            t: times[k],
            counts_theta: vec![0; grid.n[0] * grid.n[1]],
            counts_omega: vec![0; grid.n[2] * grid.n[3]],
            counts_joint: vec![0; blocks[0].counts_joint[k].len()],
            ..Default::default()
        };
        let mut s1 = [0.0; 4];
        let mut s2 = [[0.0; 4]; 4];
        for b in &blocks {
            for (a, c) in f.counts_theta.iter_mut().zip(&b.counts_theta[k]) {
                *a += c;
            }
            for (a, c) in f.counts_omega.iter_mut().zip(&b.counts_omega[k]) {
                *a += c;
            }
            for (a, c) in f.counts_joint.iter_mut().zip(&b.counts_joint[k]) {
                *a += c;
            }
            f.alive += b.alive[k];
            for i in 0..4 {
                s1[i] += b.s1[k][i];
                for j in 0..4 {
                    s2[i][j] += b.s2[k][i][j];
                }
            }
        }
        let n = f.alive.max(1) as f64;
        for i in 0..4 {
            f.mean[i] = s1[i] / n;
        }
        for i in 0..4 {
            for j in 0..4 {
                f.cov[i][j] = s2[i][j] / n - f.mean[i] * f.mean[j];
            }
        }
        frames.push(f);
    }
    let mut functionals = PathFunctionals::default();
    for b in blocks {
        functionals.theta_k_max.extend(b.func.theta_k_max);
        functionals.t_theta_k_max.extend(b.func.t_theta_k_max);
        functionals.theta_h_max.extend(b.func.theta_h_max);
        functionals.t_theta_h_max.extend(b.func.t_theta_h_max);
        functionals.exit_time.extend(b.func.exit_time);
        functionals.knee_frames.extend(b.func.knee_frames);
    }
    Ok(McResult {
        paths,
        seed,
        dt: problem.dt / how.substeps as f64,
        options,
        frames,
        functionals,
        wall_s,
        threads,
    })
}

fn run_blocks(
    problem: &Problem,
    closed: Option<&ClosedLoop>,
    paths: usize,
    seed: u64,
    how: Stepping,
) -> Vec<Result<BlockOut>> {
    let n_blocks = paths.div_ceil(BLOCK);
    (0..n_blocks)
        .into_par_iter()
        .map(|b| {
            let lo = b * BLOCK;
            let hi = (lo + BLOCK).min(paths);
            run_block(problem, closed, lo..hi, seed, how)
        })
        .collect()
}
