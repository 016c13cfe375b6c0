//! The solve driver shared by the CLI and the Python bindings: initial density, time
//! loop, frames at the save times, noiseless trajectory, limit state, summary.

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::grid::{Axis, Dofs, Grid};
use crate::noiseless::noiseless_trajectory;
use crate::observables::{mass_outside, quantile, Observables};
use crate::problem::{LimitState, Problem};
use crate::solver::{Diagnostics, Solver, StepInfo};

/// One saved time.
pub struct Frame<'a> {
    pub index: usize,
    pub t: f64,
    pub obs: &'a Observables,
    /// The full normalized density (C order, on the lab grid), present when the problem
    /// asks for it.
    pub density: Option<&'a [f64]>,
}

/// The moving frame's path over the saved times (`summary.json` `frame`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FrameReport {
    pub kind: &'static str,
    pub params: crate::frame::FrameParams,
    /// Box lower and upper edges per axis in frame coordinates and the knee-velocity
    /// shear at each saved time.
    pub lo: Vec<[f64; 4]>,
    pub hi: Vec<[f64; 4]>,
    pub kshear: Vec<f64>,
    /// Cells per standard deviation along each axis at `t = 0`.
    pub cells_per_std_initial: [f64; 4],
    pub updates: usize,
    /// Mass that fell outside the box and was restored by the renormalization.
    pub leak_mass: f64,
}

/// `p05, p50, p95` over time, in degrees.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Band {
    pub p05: Vec<f64>,
    pub p50: Vec<f64>,
    pub p95: Vec<f64>,
}

/// An angle marginal at each saved time, with the lower edge and cell width of the grid
/// it is on.
pub(crate) type MarginalSeries = [(Vec<f64>, f64, f64)];

impl Band {
    /// The quantiles of a marginal series, in degrees ([`quantile`]).
    pub(crate) fn of(m: &MarginalSeries) -> Band {
        let q = |qq: f64| {
            m.iter()
                .map(|(mm, lo, d)| quantile(mm, *lo, *d, qq).to_degrees())
                .collect()
        };
        Band {
            p05: q(0.05),
            p50: q(0.5),
            p95: q(0.95),
        }
    }
}

/// The `quantiles` of a summary: `theta_h_deg` and `theta_k_deg` (1 DOF: `theta_deg`
/// from `marg_h`).
pub(crate) fn angle_quantiles(
    dofs: Dofs,
    marg_h: &MarginalSeries,
    marg_k: &MarginalSeries,
) -> std::collections::BTreeMap<String, Band> {
    let mut q = std::collections::BTreeMap::new();
    match dofs {
        Dofs::Two => {
            q.insert("theta_h_deg".to_string(), Band::of(marg_h));
            q.insert("theta_k_deg".to_string(), Band::of(marg_k));
        }
        Dofs::One => {
            q.insert("theta_deg".to_string(), Band::of(marg_h));
        }
    }
    q
}

/// Limit-state result (docs/outputs.md).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LimitStateResult {
    /// `"at_peak_median"`: the probability at one instant, `t*`.
    pub definition: &'static str,
    /// Time of the maximum of the knee median (s).
    pub t_star: f64,
    pub band_deg: [f64; 2],
    pub threshold: f64,
    /// `P(theta_k(t*) outside band)` from the FP knee marginal, plus the probability that
    /// has left a `theta_k` window (outside any band inside the window).
    pub probability_outside: f64,
    /// Largest `P(theta_k(t) outside band)` over the saved times.
    pub max_probability: f64,
    /// `probability_outside > threshold`.
    pub reached: bool,
    /// The limit state over the whole swing (`analysis.limit_state.definition =
    /// "over_swing"`), from barrier solves ([`crate::first_passage`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub over_swing: Option<crate::first_passage::OverSwingResult>,
}

impl LimitStateResult {
    /// The verdict line ([`crate::problem::verdict_line`]).
    pub fn verdict(&self) -> String {
        crate::problem::verdict_line(
            self.reached,
            &format!(
                "knee outside {}-{} deg at t* = {:.3} s",
                self.band_deg[0], self.band_deg[1], self.t_star
            ),
            &format!("{:.3}", self.probability_outside),
            self.threshold,
        )
    }
}

/// Coloured-noise report: correlation time, the largest front speed the telegraph
/// equation allows along each velocity axis, `sqrt(max D / tau_c)`, and the measured
/// spreading speed of the `1e-4 .. 1 - 1e-4` quantile range of the velocity marginals
/// (largest over consecutive frames), in rad/s per s.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TelegraphReport {
    pub tau_c: f64,
    pub initial_rate: crate::operator::telegraph::InitialRate,
    pub front_speed_bound: [f64; 2],
    pub front_speed_measured: [f64; 2],
    pub max_negative_mass: f64,
}

/// Everything a solve returns besides the per-frame data already handed to the sink.
#[derive(Debug, Clone, Serialize)]
pub struct SolveSummary {
    pub version: String,
    pub model: String,
    /// The model's tabulation and its measured error (`model.tabulate`), when tabulated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_tabulation: Option<crate::model::tabulated::TabulationReport>,
    pub dofs: Dofs,
    pub times: Vec<f64>,
    pub moments: Moments,
    pub quantiles: std::collections::BTreeMap<String, Band>,
    pub noiseless: Noiseless,
    pub mass: MassReport,
    /// Exit probabilities through angle-window edges.
    pub exit: ExitReport,
    /// The discretization (`paper` or `high_order`) and splitting used.
    pub scheme: crate::scheme::Scheme,
    pub min_density: f64,
    pub diagnostics: Diagnostics,
    pub timing: Timing,
    pub threads: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limit_state: Option<LimitStateResult>,
    /// The maximum-knee distribution at `analysis.first_passage.levels_deg`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_passage: Option<crate::first_passage::MaxKneeDistribution>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telegraph: Option<TelegraphReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame: Option<FrameReport>,
    pub warnings: Vec<String>,
}

impl SolveSummary {
    /// The verdict line of the limit-state definition the config chose (the
    /// over-the-swing one when it was computed), if there is a limit state.
    pub fn verdict(&self) -> Option<String> {
        self.limit_state.as_ref().map(|l| {
            l.over_swing
                .as_ref()
                .map_or_else(|| l.verdict(), |o| o.verdict())
        })
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Moments {
    pub mean: Vec<[f64; 4]>,
    pub cov: Vec<[[f64; 4]; 4]>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Noiseless {
    pub t: Vec<f64>,
    pub state: Vec<[f64; 4]>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct MassReport {
    pub max_abs_error_before_renorm: f64,
    pub advection_max_abs_change: f64,
    pub chang_cooper_max_abs_change: f64,
    pub cross_max_abs_change: f64,
}

/// Probability that has left through angle-window edges by each saved time (zero on the
/// periodic circle), and what is still inside.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ExitReport {
    /// Which angle axes are windows, e.g. `["theta_k"]`.
    pub windows: Vec<String>,
    pub theta_h_lower: Vec<f64>,
    pub theta_h_upper: Vec<f64>,
    pub theta_k_lower: Vec<f64>,
    pub theta_k_upper: Vec<f64>,
    /// `1 - sum of exits`.
    pub survival: Vec<f64>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Timing {
    pub wall_s: f64,
    pub steps: usize,
    pub cells: usize,
    pub cell_updates_per_s: f64,
}

/// Solve `problem`, handing each saved frame to `on_frame` (to stream it to disk) and
/// each step's record to `on_step` (progress; `Break` interrupts the run).
pub fn solve(
    problem: &Problem,
    on_frame: &mut dyn FnMut(&Frame) -> Result<()>,
    on_step: &mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
) -> Result<SolveSummary> {
    solve_in(problem, None, on_frame, on_step)
}

/// As [`solve`], with the parallel work on `pool` (the loop and the callbacks stay on
/// the calling thread; see [`Solver::run`]).
pub fn solve_in(
    problem: &Problem,
    pool: Option<&rayon::ThreadPool>,
    on_frame: &mut dyn FnMut(&Frame) -> Result<()>,
    on_step: &mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
) -> Result<SolveSummary> {
    solve_checkpointed(problem, pool, on_frame, on_step, None)
}

/// Where a checkpointed solve stands: the phase, the solver's state in it, and what
/// the finished part produced. Restoring it continues to bitwise the same result as a
/// run that never stopped (docs/method.md, "Checkpoints").
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub solver: crate::solver::SolverState,
    pub progress: Progress,
}

/// The part of a [`Checkpoint`] besides the solver's state.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Progress {
    /// `0`: the forward solve; `1 + i`: the barrier solve of the `i`-th level of
    /// [`crate::first_passage::levels_needed`].
    pub phase: usize,
    /// Steps done over all phases (the progress count [`solve`] reports), and their total.
    pub step: usize,
    pub total_steps: usize,
    /// Frames handed to `on_frame` so far.
    pub frames: usize,
    /// Wall time spent in the current phase before this checkpoint.
    pub phase_wall_s: f64,
    record: Record,
    forward: Option<ForwardEnd>,
    levels: Vec<crate::first_passage::Exceedance>,
}

/// The forward solve's saved-frame series, what the summary is built from.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Record {
    times: Vec<f64>,
    moments: Moments,
    /// Angle marginals on the grid they were computed on (the frame's own, moving or
    /// not), with that grid's lower edge and cell width.
    marg_h: Vec<(Vec<f64>, f64, f64)>,
    marg_k: Vec<(Vec<f64>, f64, f64)>,
    boxes: Vec<crate::frame::FrameBox>,
    marg_w: Vec<Vec<f64>>,
    exit: ExitReport,
}

/// What the finished forward solve leaves for the summary.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct ForwardEnd {
    diag: Diagnostics,
    cells: usize,
    wall_s: f64,
}

/// How [`solve_checkpointed`] writes checkpoints.
pub struct Checkpointing<'a> {
    /// The checkpoint to continue from.
    pub resume: Option<Checkpoint>,
    /// Asked after every step (with the progress count): write a checkpoint now?
    pub due: &'a mut dyn FnMut(&StepInfo) -> bool,
    /// Store a checkpoint; it must replace the previous one atomically.
    pub save: &'a mut dyn FnMut(&Checkpoint) -> Result<()>,
}

/// As [`solve_in`], writing checkpoints as `ckpt` asks and continuing from
/// `ckpt.resume`. When `on_step` stops the run, a checkpoint of the last finished step is
/// written before [`crate::FpError::Interrupted`] is returned, so the run can go on from
/// there.
pub fn solve_checkpointed(
    problem: &Problem,
    pool: Option<&rayon::ThreadPool>,
    on_frame: &mut dyn FnMut(&Frame) -> Result<()>,
    on_step: &mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
    mut ckpt: Option<Checkpointing>,
) -> Result<SolveSummary> {
    let threads = pool
        .map(|p| p.current_num_threads())
        .unwrap_or_else(rayon::current_num_threads);
    let levels = crate::first_passage::levels_needed(problem);
    let resume = ckpt.as_mut().and_then(|c| c.resume.take());
    let mut d = Driver {
        pool,
        full: problem.full_density,
        on_frame,
        on_step,
        ckpt,
        progress: Progress {
            total_steps: problem.total_steps(),
            ..Progress::default()
        },
    };
    let mut state = None;
    match resume {
        Some(c) => {
            if c.progress.total_steps != d.progress.total_steps {
                return Err(crate::error::FpError::config(
                    "checkpoint",
                    format!("{} steps in all", c.progress.total_steps),
                    format!(
                        "a checkpoint of this config ({} steps in all)",
                        d.progress.total_steps
                    ),
                ));
            }
            d.progress = c.progress;
            state = Some(c.solver);
        }
        None => d.progress.record.exit.windows = exit_windows(&problem.grid),
    }
    if d.progress.phase == 0 {
        let mut solver = install(pool, || Solver::for_problem(problem));
        if let Some(s) = state.take() {
            solver.restore(s)?;
        }
        let wall = d.steps(&mut solver, problem.schedule(), 0)?;
        d.progress.forward = Some(ForwardEnd {
            diag: *solver.diagnostics(),
            cells: solver.grid().cells(),
            wall_s: wall,
        });
        d.next_phase();
    }
    while d.progress.phase <= levels.len() {
        let i = d.progress.phase - 1;
        let level = levels[i].to_radians();
        let bp = crate::first_passage::barrier_problem(problem, level)?;
        let mut solver = install(pool, || Solver::for_problem(&bp));
        if let Some(s) = state.take() {
            solver.restore(s)?;
        }
        let wall = d.steps(&mut solver, bp.schedule(), problem.n_steps * (1 + i))?;
        let mut e = crate::first_passage::exceedance_of(problem, level, &solver, wall);
        e.level_deg = levels[i];
        d.progress.levels.push(e);
        d.next_phase();
    }
    let Progress {
        record,
        forward,
        levels: solves,
        ..
    } = d.progress;
    let forward = forward.expect("the forward solve ran");
    summarize(problem, pool, threads, record, forward, &solves)
}

/// `f` on `pool` when there is one.
fn install<T: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> T + Send) -> T {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// Which angle axes are windows, by name.
fn exit_windows(grid: &Grid) -> Vec<String> {
    let mut w = Vec::new();
    for (a, name) in [(0, "theta_h"), (1, "theta_k")] {
        if grid.n[a] > 1 && !grid.periodic[a] {
            w.push(match (grid.dofs, a) {
                (Dofs::One, _) => "theta".to_string(),
                _ => name.to_string(),
            });
        }
    }
    w
}

/// The time loop of the phases of one solve, with the frames, progress and checkpoints.
struct Driver<'a, 'b> {
    pool: Option<&'a rayon::ThreadPool>,
    full: bool,
    on_frame: &'a mut dyn FnMut(&Frame) -> Result<()>,
    on_step: &'a mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
    ckpt: Option<Checkpointing<'b>>,
    progress: Progress,
}

impl Driver<'_, '_> {
    fn next_phase(&mut self) {
        self.progress.phase += 1;
        self.progress.phase_wall_s = 0.0;
    }

    /// Step `solver` to the end of `schedule` (from wherever it is), the progress count
    /// starting at `offset`; the forward phase (0) records its frames. Returns the
    /// phase's wall time (with the time before a resume).
    fn steps(
        &mut self,
        solver: &mut Solver,
        schedule: crate::problem::SaveSchedule,
        offset: usize,
    ) -> Result<f64> {
        let start = std::time::Instant::now();
        let forward = self.progress.phase == 0;
        if forward && solver.steps() == 0 {
            self.save_frame(solver)?;
        }
        for k in solver.steps() + 1..=schedule.n_steps {
            // Steps up to the next saved frame are joined (docs/method.md, "Joined half
            // steps"); a checkpoint keeps the owed half step, so a resumed run goes on
            // bitwise as this one does.
            let defer = k < schedule.n_steps && !(forward && schedule.saves(k));
            let info = install(self.pool, || solver.step_joined(defer))?;
            let shown = StepInfo {
                step: info.step + offset,
                ..info
            };
            let stop = (self.on_step)(&shown).is_break();
            if forward && schedule.saves(k) {
                self.save_frame(solver)?;
            }
            self.progress.step = shown.step;
            if let Some(c) = self.ckpt.as_mut() {
                if stop || (c.due)(&shown) {
                    let mut progress = self.progress.clone();
                    progress.phase_wall_s += start.elapsed().as_secs_f64();
                    (c.save)(&Checkpoint {
                        solver: solver.snapshot(),
                        progress,
                    })?;
                }
            }
            if stop {
                return Err(crate::error::FpError::Interrupted {
                    t: solver.time(),
                    steps: shown.step,
                });
            }
        }
        Ok(self.progress.phase_wall_s + start.elapsed().as_secs_f64())
    }

    /// Measure the forward solve's density, hand the frame to `on_frame` and record it.
    fn save_frame(&mut self, s: &mut Solver) -> Result<()> {
        let full = self.full;
        let (own, lab, density) = install(self.pool, || {
            let own = s.observables();
            let lab = s.lab_observables(&own);
            let density = if full { Some(s.lab_density()) } else { None };
            (own, lab, density)
        });
        let obs = lab.as_ref().unwrap_or(&own);
        let t = s.time();
        let r = &mut self.progress.record;
        (self.on_frame)(&Frame {
            index: r.times.len(),
            t,
            obs,
            density: density.as_deref(),
        })?;
        self.progress.frames += 1;
        if let Some(b) = s.frame_path().and_then(|p| p.last().map(|(_, b)| *b)) {
            r.boxes.push(b);
        }
        r.times.push(t);
        r.moments.mean.push(obs.mean);
        r.moments.cov.push(obs.cov);
        let g = s.grid();
        r.marg_w.push(obs.p_omega.clone());
        r.marg_h.push((own.p_theta_h, g.lo[0], g.d[0]));
        r.marg_k.push((own.p_theta_k, g.lo[1], g.d[1]));
        let e = s.exit_probability();
        r.exit.theta_h_lower.push(e[0]);
        r.exit.theta_h_upper.push(e[1]);
        r.exit.theta_k_lower.push(e[2]);
        r.exit.theta_k_upper.push(e[3]);
        r.exit.survival.push(s.survival());
        Ok(())
    }
}

/// The summary of a finished solve from its forward record and barrier solves.
fn summarize(
    problem: &Problem,
    pool: Option<&rayon::ThreadPool>,
    threads: usize,
    record: Record,
    forward: ForwardEnd,
    solves: &[crate::first_passage::Exceedance],
) -> Result<SolveSummary> {
    let grid = problem.grid.clone();
    let Record {
        times,
        moments,
        marg_h,
        marg_k,
        boxes,
        marg_w,
        exit,
    } = record;
    let ForwardEnd {
        diag,
        cells,
        wall_s: wall,
    } = forward;
    let over_swing = problem
        .limit_state
        .filter(|ls| ls.definition == crate::problem::LimitDefinition::OverSwing)
        .and_then(|ls| crate::first_passage::over_swing(&ls, solves));
    let first_passage = (!problem.first_passage_levels_deg.is_empty())
        .then(|| crate::first_passage::max_knee(&problem.first_passage_levels_deg, solves));
    let noiseless_state = noiseless_trajectory(
        &*problem.model,
        problem.initial_mean,
        &times,
        problem.dt / 4.0,
    );
    let quantiles = angle_quantiles(grid.dofs, &marg_h, &marg_k);
    let mut limit_state = problem.limit_state.map(|ls| {
        let exit_k: Vec<f64> = exit
            .theta_k_lower
            .iter()
            .zip(&exit.theta_k_upper)
            .map(|(a, b)| a + b)
            .collect();
        limit_state(&ls, &times, &marg_k, &exit_k, &quantiles["theta_k_deg"])
    });
    if let Some(l) = limit_state.as_mut() {
        l.over_swing = over_swing;
    }
    let telegraph = problem.telegraph.map(|(tau, rate)| {
        let (mut d33, mut d44) = (0.0f64, 0.0f64);
        for ih in 0..grid.n[0] {
            for ik in 0..grid.n[1] {
                let x = [
                    grid.centre(Axis::ThetaH, ih),
                    grid.centre(Axis::ThetaK, ik),
                    0.0,
                    0.0,
                ];
                let d = problem.model.diffusion(x);
                d33 = d33.max(d.d33);
                d44 = d44.max(d.d44);
            }
        }
        TelegraphReport {
            tau_c: tau,
            initial_rate: rate,
            front_speed_bound: [(d33 / tau).sqrt(), (d44 / tau).sqrt()],
            front_speed_measured: front_speeds(&grid, &times, &marg_w),
            max_negative_mass: diag.max_negative_mass,
        }
    });
    let mut warnings = Vec::new();
    if diag.max_negative_mass > 0.0 && problem.telegraph.is_some() {
        warnings.push(format!(
            "the telegraph solution has negative values (largest negative mass {:.3e}); they are kept, not clipped",
            diag.max_negative_mass
        ));
    }
    if let Some(step) = diag.wall_warning_step {
        warnings.push(format!(
            "mass {:.2e} reached the outermost velocity cells (first at step {step}): the velocity \
             domain is too small; widen `grid.omega_h` / `grid.omega_k`",
            diag.max_wall_mass
        ));
    }
    // The lab grid's Peclet numbers and cell aspect ratio: they describe the fixed grid
    // only (a moving frame's cells follow the density).
    let pf = match (problem.frame, pool) {
        (Some(_), _) => None,
        (None, Some(p)) => Some(p.install(|| crate::preflight::preflight(problem, threads))),
        (None, None) => Some(crate::preflight::preflight(problem, threads)),
    };
    let pf = pf.as_ref();
    if let Some(pf) = pf.filter(|pf| {
        pf.peclet_fraction_above_2 > 0.25 && problem.scheme.scheme == crate::scheme::Scheme::Paper
    }) {
        warnings.push(format!(
            "on {:.0} % of the velocity faces the local Peclet number |w| > 2: there the Chang-Cooper \
             stage is close to upwind and its numerical diffusion exceeds the physical one, so the \
             density spreads too fast; refine the velocity grid",
            100.0 * pf.peclet_fraction_above_2
        ));
    }
    if diag.min_density < 0.0 && problem.telegraph.is_none() {
        warnings.push(format!(
            "the explicit cross-diffusion stage produced negative density values (min {:.3e}, \
             largest negative mass {:.3e}); they are kept, not clipped",
            diag.min_density, diag.max_negative_mass
        ));
    }
    if diag.max_cross_positivity_violations > 0 && problem.frame.is_some() {
        warnings.push(format!(
            "on up to {} cells per step the velocity diffusion varied too much over a velocity \
             plane for one lattice stencil of the moving frame, so part of the cross term used \
             the non-positive central difference",
            diag.max_cross_positivity_violations,
        ));
    } else if let (true, Some(pf)) = (diag.max_cross_positivity_violations > 0, pf) {
        warnings.push(format!(
            "on up to {} cells per step the noise correlation |D34| exceeded D33 dwk/dwh or \
             D44 dwh/dwk, so part of the cross term used the non-positive central difference; \
             choose velocity cells with dwk/dwh in [{:.3}, {:.3}] (now {:.3}; an empty range \
             means the correlation varies too much over the angles for any one ratio)",
            diag.max_cross_positivity_violations,
            pf.positive_aspect_range[0],
            pf.positive_aspect_range[1],
            pf.aspect
        ));
    }
    let exit_total = exit.survival.last().map_or(0.0, |s| 1.0 - s);
    if exit_total > 1e-3 {
        warnings.push(format!(
            "probability {exit_total:.3e} left through the angle-window edges ({}); it is reported              under `exit`, not renormalized away; widen the window if that is not intended",
            exit.windows.join(", ")
        ));
    }
    if diag.frame_leak_mass > 1e-4 {
        warnings.push(format!(
            "mass {:.2e} fell outside the moving frame's box and was restored by the \
             renormalization; raise `grid.frame_span` or `grid.frame_max_cell`",
            diag.frame_leak_mass
        ));
    }
    let frame = problem.frame.map(|fp| FrameReport {
        kind: "moving",
        params: fp,
        lo: boxes.iter().map(|b| b.lo).collect(),
        hi: boxes.iter().map(|b| b.hi).collect(),
        kshear: boxes.iter().map(|b| b.kshear).collect(),
        cells_per_std_initial: crate::frame::cells_per_std(problem),
        updates: diag.frame_updates,
        leak_mass: diag.frame_leak_mass,
    });
    Ok(SolveSummary {
        first_passage,
        frame,
        version: crate::VERSION.to_string(),
        model: problem.model.name().to_string(),
        model_tabulation: problem.model.tabulation(),
        dofs: grid.dofs,
        noiseless: Noiseless {
            t: times.clone(),
            state: noiseless_state,
        },
        times,
        moments,
        quantiles,
        mass: MassReport {
            max_abs_error_before_renorm: diag.max_abs_error_before_renorm,
            advection_max_abs_change: diag.advection_max_abs_change,
            chang_cooper_max_abs_change: diag.chang_cooper_max_abs_change,
            cross_max_abs_change: diag.cross_max_abs_change,
        },
        exit,
        scheme: problem.scheme.scheme,
        min_density: diag.min_density,
        diagnostics: diag,
        timing: Timing {
            wall_s: wall,
            steps: diag.steps,
            cells,
            cell_updates_per_s: if wall > 0.0 {
                diag.steps as f64 * cells as f64 / wall
            } else {
                0.0
            },
        },
        threads,
        limit_state,
        telegraph,
        warnings,
    })
}

/// Largest speed (over consecutive frames) at which the half-width between the `1e-4`
/// and `1 - 1e-4` quantiles of each 1D velocity marginal grows.
fn front_speeds(grid: &Grid, times: &[f64], p_omega: &[Vec<f64>]) -> [f64; 2] {
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    // Half-width between the 1e-4 and 1 - 1e-4 quantiles: a front position that the
    // scheme's exponentially small tails (mass ~1e-6 beyond the front) do not move.
    let half_width = |m: &[f64], lo: f64, d: f64| -> f64 {
        0.5 * (quantile(m, lo, d, 1.0 - 1e-4) - quantile(m, lo, d, 1e-4))
    };
    let mut out = [0.0f64; 2];
    for axis in 0..2 {
        let (n, d) = if axis == 0 {
            (nwh, grid.d[2])
        } else {
            (nwk, grid.d[3])
        };
        if n < 2 {
            continue;
        }
        let marginals: Vec<Vec<f64>> = p_omega
            .iter()
            .map(|pw| {
                (0..n)
                    .map(|i| {
                        if axis == 0 {
                            (0..nwk).map(|j| pw[i * nwk + j]).sum()
                        } else {
                            (0..nwh).map(|j| pw[j * nwk + i]).sum()
                        }
                    })
                    .collect()
            })
            .collect();
        let lo = grid.lo[2 + axis];
        let widths: Vec<f64> = marginals.iter().map(|m| half_width(m, lo, d)).collect();
        for k in 1..widths.len() {
            let dt = times[k] - times[k - 1];
            if dt > 0.0 {
                out[axis] = out[axis].max((widths[k] - widths[k - 1]) / dt);
            }
        }
    }
    out
}

/// `marg_k[t] = (knee marginal, its lower edge, its cell width)`.
pub(crate) fn limit_state(
    ls: &LimitState,
    times: &[f64],
    marg_k: &MarginalSeries,
    exit_k: &[f64],
    band: &Band,
) -> LimitStateResult {
    let (a, b) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
    let probs: Vec<f64> = marg_k
        .iter()
        .zip(exit_k)
        .map(|((m, lo, d), e)| mass_outside(m, *lo, *d, a, b) + e)
        .collect();
    let mut i_star = 0;
    for (i, &v) in band.p50.iter().enumerate() {
        if v > band.p50[i_star] {
            i_star = i;
        }
    }
    let p = probs[i_star];
    LimitStateResult {
        definition: "at_peak_median",
        t_star: times[i_star],
        band_deg: ls.band_deg,
        threshold: ls.threshold,
        probability_outside: p,
        max_probability: probs.iter().cloned().fold(0.0, f64::max),
        reached: p > ls.threshold,
        over_swing: None,
    }
}
