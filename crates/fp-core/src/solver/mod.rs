//! The time loop: initial density, steps, renormalization, diagnostics, save times.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::error::{FpError, Result};
use crate::grid::{alloc_density, Grid};
use crate::layout::Blocking;
use crate::model::Model;
use crate::observables::Observables;
use crate::operator::telegraph::{telegraph_update, InitialRate};
use crate::scheme::{
    finish_strang, split_step_with, AnglePassInfo, Joins, SchemeParams, Splitting, VelocityFactors,
    VelocityPassInfo,
};

mod initial;
mod moving;
mod snapshot;

pub use initial::{gaussian_cell_averages, gaussian_density, initial_gaussian};
use moving::MovingFrame;
pub use snapshot::{SolverScalars, SolverState};

/// Mass in the outermost velocity cells above which the domain is reported too small.
pub const WALL_MASS_WARNING: f64 = 1e-3;

/// What one step did (docs/method.md, "The schemes": mass per stage before renormalization,
/// minimum density, largest Courant number, sub-cycle counts).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepInfo {
    pub step: usize,
    pub t: f64,
    pub mass_in: f64,
    pub mass_after_advection: f64,
    pub mass_after_chang_cooper: f64,
    pub mass_before_renorm: f64,
    pub min_p: f64,
    pub max_courant: f64,
    pub max_advection_substeps: usize,
    pub cross_substeps: usize,
    pub wall_mass: f64,
    /// Mass of the negative values, `sum max(-p, 0) dV`, of the same field whose smallest
    /// value is `min_p` (the velocity pass's output; the telegraph update's for coloured
    /// noise): zero exactly when `min_p >= 0`.
    pub negative_mass: f64,
    /// Mass that left through angle-window edges during this step.
    pub exit_mass: f64,
    /// What the mass should be after this step: 1 minus everything that has left through
    /// window edges so far (renormalization restores this value, never 1).
    pub mass_expected: f64,
    /// Largest drift-advection sub-step count (`high_order`).
    pub drift_substeps: usize,
    /// The first cell holding a non-finite value after the velocity pass, if any.
    #[serde(skip)]
    pub non_finite: Option<[usize; 4]>,
    /// Cells where the positive cross splitting did not apply (`high_order`).
    pub cross_positivity_violations: usize,
    /// Mass that crossed a moving frame's non-physical box edges during this step (the
    /// frame's leak; restored by the renormalization; zero on a fixed grid).
    pub frame_leak: f64,
}

/// Aggregates of [`StepInfo`] over a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Diagnostics {
    pub steps: usize,
    /// `max |M_before_renorm - 1|` over steps.
    pub max_abs_error_before_renorm: f64,
    /// Largest mass change of an advection pass (round-off: the stage conserves).
    pub advection_max_abs_change: f64,
    /// Largest mass change of the Chang–Cooper stages (round-off).
    pub chang_cooper_max_abs_change: f64,
    /// Largest mass change of the cross-diffusion stage (its wall leak).
    pub cross_max_abs_change: f64,
    /// Smallest density value seen after any step (negative: cross-stage undershoot).
    pub min_density: f64,
    pub max_courant: f64,
    pub max_advection_substeps: usize,
    pub max_cross_substeps: usize,
    /// Largest mass in the outermost velocity cells.
    pub max_wall_mass: f64,
    /// First step at which the wall mass exceeded [`WALL_MASS_WARNING`].
    pub wall_warning_step: Option<usize>,
    /// Largest negative mass of a step (telegraph solves).
    pub max_negative_mass: f64,
    /// Total mass that left through angle-window edges (the exit probability).
    pub exit_mass: f64,
    pub max_drift_substeps: usize,
    /// Largest per-step count of cells where the positive cross splitting did not apply.
    pub max_cross_positivity_violations: usize,
    /// Moving frame: number of frame updates (remaps) and the total mass that fell
    /// outside the box (through its non-physical edges or in a remap) and was restored
    /// by the renormalization. Zero on a fixed grid.
    pub frame_updates: usize,
    pub frame_leak_mass: f64,
}

impl Default for Diagnostics {
    fn default() -> Self {
        Diagnostics {
            steps: 0,
            max_abs_error_before_renorm: 0.0,
            advection_max_abs_change: 0.0,
            chang_cooper_max_abs_change: 0.0,
            cross_max_abs_change: 0.0,
            min_density: f64::INFINITY,
            max_courant: 0.0,
            max_advection_substeps: 0,
            max_cross_substeps: 0,
            max_wall_mass: 0.0,
            wall_warning_step: None,
            max_negative_mass: 0.0,
            exit_mass: 0.0,
            max_drift_substeps: 0,
            max_cross_positivity_violations: 0,
            frame_updates: 0,
            frame_leak_mass: 0.0,
        }
    }
}

impl Diagnostics {
    fn record(&mut self, s: &StepInfo) {
        self.steps += 1;
        let upd = |m: &mut f64, v: f64| *m = m.max(v);
        upd(
            &mut self.max_abs_error_before_renorm,
            (s.mass_before_renorm + s.frame_leak - s.mass_expected).abs(),
        );
        upd(
            &mut self.advection_max_abs_change,
            (s.mass_after_advection + s.exit_mass + s.frame_leak - s.mass_in).abs(),
        );
        self.frame_leak_mass += s.frame_leak;
        self.exit_mass += s.exit_mass;
        self.max_drift_substeps = self.max_drift_substeps.max(s.drift_substeps);
        self.max_cross_positivity_violations = self
            .max_cross_positivity_violations
            .max(s.cross_positivity_violations);
        upd(
            &mut self.chang_cooper_max_abs_change,
            (s.mass_after_chang_cooper - s.mass_after_advection).abs(),
        );
        upd(
            &mut self.cross_max_abs_change,
            (s.mass_before_renorm - s.mass_after_chang_cooper).abs(),
        );
        self.min_density = self.min_density.min(s.min_p);
        upd(&mut self.max_courant, s.max_courant);
        self.max_advection_substeps = self.max_advection_substeps.max(s.max_advection_substeps);
        self.max_cross_substeps = self.max_cross_substeps.max(s.cross_substeps);
        upd(&mut self.max_wall_mass, s.wall_mass);
        upd(&mut self.max_negative_mass, s.negative_mass);
        if s.wall_mass > WALL_MASS_WARNING && self.wall_warning_step.is_none() {
            self.wall_warning_step = Some(s.step);
        }
    }
}

/// The splitting solver for one problem: owns the density and advances it.
pub struct Solver {
    grid: Grid,
    blk: Blocking,
    model: Arc<dyn Model>,
    params: SchemeParams,
    dt: f64,
    p: Vec<f64>,
    /// The density in blocked order ([`crate::layout`]), times `scale`.
    /// Pending renormalization factor, applied on the next read of `p`.
    scale: f64,
    /// Mass still inside the domain (1 minus all window exits so far).
    survival: f64,
    /// Cumulative exits through the window edges (`theta_h` lower, upper, `theta_k`
    /// lower, upper).
    exit: [f64; 4],
    t: f64,
    steps: usize,
    diag: Diagnostics,
    telegraph: Option<TelegraphState>,
    /// Which window edges (`theta_h` lower, upper, `theta_k` lower, upper) are exits;
    /// the others are a moving frame's box edges, whose outflow is leak.
    exit_edges: [bool; 4],
    moving: Option<MovingFrame>,
    /// Whether the model's coefficients were checked finite on the current grid
    /// ([`crate::model::first_non_finite_plane`]).
    model_checked: bool,
    /// Whether the paper scheme keeps its Chang–Cooper factorizations between steps
    /// (`None`: decided at the first step, see [`Solver::keep_factorizations`]).
    keep_factors: Option<bool>,
    factors: Option<VelocityFactors>,
    /// The last Strang step left its trailing angle half step undone
    /// ([`Solver::step_joined`]); the density is read only after [`Solver::settle`].
    owed: Option<OwedHalfStep>,
}

/// What a Strang step that left its trailing angle half step to the next keeps (in the
/// joined steps of [`Solver::run`] and of the solve driver; docs/method.md, "Joined half
/// steps"), so that the owed half step can be finished exactly as the whole step would
/// have been: the records of its angle and velocity passes, and the exits, surviving
/// mass and diagnostics from before it. Part of a checkpoint's [`SolverScalars`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OwedHalfStep {
    pub angle: AnglePassInfo,
    pub velocity: VelocityPassInfo,
    pub exit_before: [f64; 4],
    pub survival_before: f64,
    pub diag_before: Diagnostics,
}

/// State of a telegraph (coloured-noise) solve: the rate and the previous density.
struct TelegraphState {
    tau_c: f64,
    initial_rate: InitialRate,
    v: Vec<f64>,
    p_old: Vec<f64>,
}

impl Solver {
    /// A solver starting from density `p0` (C order, `grid.cells()` values) at `t = 0`.
    ///
    /// # Panics
    /// If `p0` has the wrong length or `dt <= 0`.
    #[track_caller]
    pub fn new(
        grid: Grid,
        model: Arc<dyn Model>,
        params: SchemeParams,
        dt: f64,
        p0: Vec<f64>,
    ) -> Self {
        assert_eq!(p0.len(), grid.cells(), "initial density length");
        assert!(dt > 0.0 && dt.is_finite(), "dt must be > 0");
        let blk = Blocking::new(grid.n);
        let mut p = alloc_density(p0.len());
        blk.to_blocked(&p0, &mut p);
        drop(p0);
        Solver {
            grid,
            blk,
            model,
            params,
            dt,
            p,
            scale: 1.0,
            survival: 1.0,
            exit: [0.0; 4],
            t: 0.0,
            steps: 0,
            diag: Diagnostics::default(),
            telegraph: None,
            exit_edges: [true; 4],
            moving: None,
            model_checked: false,
            keep_factors: None,
            factors: None,
            owed: None,
        }
    }

    /// The solver of `problem` at `t = 0`: its Gaussian initial density on the fixed
    /// grid, or on the moving frame's first box, and the telegraph state for coloured
    /// noise.
    pub fn for_problem(problem: &crate::problem::Problem) -> Self {
        let grid = problem.grid.clone();
        let s = match problem.frame {
            None => Solver::new(
                grid.clone(),
                problem.model.clone(),
                problem.scheme,
                problem.dt,
                initial_gaussian(
                    &grid,
                    problem.initial_mean,
                    problem.initial_std,
                    problem.scheme.scheme,
                ),
            ),
            Some(fp) => Solver::moving(
                grid,
                problem.model.clone(),
                problem.scheme,
                problem.dt,
                problem.initial_mean,
                problem.initial_std,
                fp,
            ),
        };
        match problem.telegraph {
            Some((tau, rate)) => s.with_telegraph(tau, rate),
            None => s,
        }
    }

    /// Turn this solver into a telegraph-equation solver with correlation time `tau_c`
    /// (s) ([`crate::operator::telegraph`]).
    ///
    /// # Panics
    /// If `tau_c <= 0` or steps were already taken.
    #[track_caller]
    pub fn with_telegraph(mut self, tau_c: f64, initial_rate: InitialRate) -> Self {
        assert!(tau_c > 0.0 && tau_c.is_finite(), "tau_c must be > 0");
        assert_eq!(self.steps, 0, "with_telegraph before the first step");
        let n = self.p.len();
        self.telegraph = Some(TelegraphState {
            tau_c,
            initial_rate,
            v: alloc_density(n),
            p_old: alloc_density(n),
        });
        self
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn model(&self) -> &dyn Model {
        &*self.model
    }
    pub fn time(&self) -> f64 {
        self.t
    }
    pub fn steps(&self) -> usize {
        self.steps
    }
    pub fn dt(&self) -> f64 {
        self.dt
    }
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }

    /// Probability mass that has left through the angle-window edges so far:
    /// `[theta_h lower, theta_h upper, theta_k lower, theta_k upper]` (all zero on the
    /// periodic circle).
    pub fn exit_probability(&self) -> [f64; 4] {
        self.exit
    }

    /// Probability that the state is still inside the domain, `1 - sum(exits)`.
    pub fn survival(&self) -> f64 {
        self.survival
    }

    /// The density in C order `(theta_h, theta_k, omega_h, omega_k)`, a copy of the
    /// solver's blocked buffer. It integrates to [`survival`](Self::survival) (1 unless
    /// mass left through angle-window edges).
    pub fn density(&mut self) -> Vec<f64> {
        debug_assert!(
            self.owed.is_none(),
            "the density of a solver owing a half step"
        );
        self.apply_scale();
        let mut out = alloc_density(self.p.len());
        self.blk.to_c_order(&self.p, &mut out);
        out
    }

    fn apply_scale(&mut self) {
        if self.scale != 1.0 {
            let s = self.scale;
            self.p.par_iter_mut().for_each(|v| *v *= s);
            self.scale = 1.0;
        }
    }

    /// Marginals and moments of the current density (moments conditional on being in the
    /// domain; cell-average moments corrected as the scheme's cell values require).
    pub fn observables(&self) -> Observables {
        debug_assert!(
            self.owed.is_none(),
            "the observables of a solver owing a half step"
        );
        let mut o = Observables::compute(&self.grid, &self.blk, &self.p, self.scale);
        if self.params.scheme.cell_averages() {
            o.sheppard_correction(&self.grid);
        }
        o
    }

    /// Advance one step `dt`.
    ///
    /// # Errors
    /// [`FpError::NonFiniteDensity`] if the density stops being finite.
    pub fn step(&mut self) -> Result<StepInfo> {
        self.step_joined(false)
    }

    /// [`step`](Self::step), leaving the trailing angle half step of a Strang step to
    /// the next step when `defer` (docs/method.md, "Joined half steps"): the next step's
    /// leading angle pass then takes `dt`, so a run that reads the density only at its
    /// saves takes one angle pass per step instead of two. Until [`settle`](Self::settle)
    /// (or a step without `defer`) the density is that of a step without its last half
    /// angle pass, so the callers here (the run loops) settle before anything reads it.
    /// `defer` is ignored where steps are not joined: Lie (one angle pass a step) and
    /// telegraph steps (which keep the whole step's density for the rate update).
    pub(crate) fn step_joined(&mut self, defer: bool) -> Result<StepInfo> {
        if self.frame_update_due() {
            // The frame is chosen from the moments of a whole step's density.
            self.settle()?;
        }
        self.update_frame_if_due();
        if !self.model_checked {
            if let Some(plane) = crate::model::first_non_finite_plane(&*self.model, &self.grid) {
                // Reported as the step about to be taken.
                return Err(FpError::NonFiniteDensity {
                    step: self.steps + 1,
                    t: self.t,
                    detail: self.non_finite_model_detail(plane),
                });
            }
            self.model_checked = true;
        }
        let info = if self.telegraph.is_some() {
            self.telegraph_step()
        } else {
            self.splitting_step(defer && self.params.splitting == Splitting::Strang)
        };
        self.close_step(&info)?;
        Ok(info)
    }

    /// The angle plane on which the model's coefficients are not finite, for the error.
    fn non_finite_model_detail(&self, [ih, ik]: [usize; 2]) -> String {
        use crate::grid::Axis;
        let g = &self.grid;
        format!(
            "the model's drift or diffusion is not finite on the velocity plane of cell \
             ({ih}, {ik}), (theta_h, theta_k) = ({:.4}, {:.4})",
            g.centre(Axis::ThetaH, ih),
            g.centre(Axis::ThetaK, ik)
        )
    }

    /// Where a step's density stopped being finite: the stage that found it and the first
    /// such cell (in block order), with its state.
    fn non_finite_detail(&self, info: &StepInfo) -> String {
        // In a Strang step the second angle half sees what the velocity pass produced, so
        // the velocity pass's own record comes first.
        let stage = if info.non_finite.is_some() {
            "detected after the velocity (drift-diffusion and cross) stages"
        } else if !info.mass_after_advection.is_finite() {
            "angle advection"
        } else if self.telegraph.is_some() {
            "telegraph update"
        } else {
            "renormalization"
        };
        let mut d = format!(
            "{stage} (mass before renormalization = {})",
            info.mass_before_renorm
        );
        if let Some(c) = info.non_finite {
            use crate::grid::Axis;
            let g = &self.grid;
            let x = [
                g.centre(Axis::ThetaH, c[0]),
                g.centre(Axis::ThetaK, c[1]),
                g.centre(Axis::OmegaH, c[2]),
                g.centre(Axis::OmegaK, c[3]),
            ];
            d.push_str(&format!(
                "; first non-finite value at cell {c:?}, state (theta_h, theta_k, omega_h, omega_k) = \
                 ({:.4}, {:.4}, {:.4}, {:.4})",
                x[0], x[1], x[2], x[3]
            ));
        }
        d
    }

    /// One telegraph step ([`crate::operator::telegraph`]): the pending renormalization is
    /// applied while saving `p_n`, and the splitting step's own renormalization inside the
    /// rate update, so neither costs a pass of its own.
    fn telegraph_step(&mut self) -> StepInfo {
        let first = self.steps == 0;
        {
            let tel = self.telegraph.as_mut().unwrap();
            let s = self.scale;
            tel.p_old
                .par_iter_mut()
                .zip(self.p.par_iter())
                .for_each(|(o, &x)| *o = x * s);
        }
        let mut info = self.splitting_step(false);
        let tel = self.telegraph.as_mut().unwrap();
        let init_rate = first && tel.initial_rate == InitialRate::Consistent;
        let a = (-self.dt / tel.tau_c).exp();
        let f = info.mass_expected / info.mass_before_renorm;
        let (mass, neg, mn) =
            telegraph_update(&tel.p_old, &mut self.p, &mut tel.v, a, f, init_rate);
        let dv = self.grid.dv();
        info.mass_before_renorm = mass * dv;
        info.negative_mass = neg * dv;
        info.min_p = mn;
        info
    }

    /// Keep (`true`) or recompute (`false`) the paper scheme's Chang–Cooper
    /// factorizations between steps; the results are bitwise the same either way.
    ///
    /// On a fixed grid the drift–diffusion stages solve the same tridiagonal systems at
    /// every step, so the solver can compute their face weights once (the model's face
    /// coefficients, an `expm1` and a division per face and axis) and then only solve (a
    /// division and eight additions and multiplications per cell and axis), at about 32
    /// bytes per cell (4x the density). By default it does so when that fits in a quarter
    /// of the memory available at the first step; a moving frame (whose grid changes every
    /// step) and `high_order` never do.
    pub fn keep_factorizations(&mut self, keep: bool) {
        self.keep_factors = Some(keep);
        if !keep {
            self.factors = None;
        }
    }

    /// Whether this step uses kept factorizations (deciding the default at the first).
    fn uses_factors(&mut self) -> bool {
        if !self.params.scheme.keeps_factorizations() || self.moving.is_some() {
            return false;
        }
        *self
            .keep_factors
            .get_or_insert_with(|| VelocityFactors::fit(&self.grid))
    }

    /// One step of the directional splitting; leaves `p` unnormalized (its mass is
    /// `mass_before_renorm`), and with `defer` a Strang step's trailing angle half step
    /// owed ([`step_joined`](Self::step_joined)).
    fn splitting_step(&mut self, defer: bool) -> StepInfo {
        let dt = self.dt;
        let factors = if self.uses_factors() {
            Some(self.factors.get_or_insert_with(VelocityFactors::new))
        } else {
            None
        };
        let joins = Joins {
            owed: self.owed.is_some(),
            defer,
        };
        let (exit_before, survival_before, diag_before) = (self.exit, self.survival, self.diag);
        let (a, v) = split_step_with(
            &self.grid,
            &self.blk,
            &*self.model,
            &mut self.p,
            dt,
            self.scale,
            &self.params,
            factors,
            joins,
        );
        self.owed = defer.then_some(OwedHalfStep {
            angle: a,
            velocity: v,
            exit_before,
            survival_before,
            diag_before,
        });
        self.steps += 1;
        self.t = self.steps as f64 * dt;
        self.step_record(&a, &v)
    }

    /// The record of the step just taken from its passes' records, with their outflow
    /// counted into the exits ([`count_exits`](Self::count_exits)).
    fn step_record(&mut self, a: &AnglePassInfo, v: &VelocityPassInfo) -> StepInfo {
        let (exit_mass, frame_leak) = self.count_exits(a.exit);
        StepInfo {
            step: self.steps,
            t: self.t,
            mass_in: a.mass_in,
            mass_after_advection: a.mass_out,
            mass_after_chang_cooper: v.mass_after_drift_diffusion,
            mass_before_renorm: v.mass_out,
            min_p: v.min_p,
            max_courant: a.max_courant,
            max_advection_substeps: a.max_substeps,
            cross_substeps: v.cross_substeps,
            wall_mass: v.wall_mass,
            negative_mass: v.negative_mass,
            exit_mass,
            mass_expected: self.survival,
            drift_substeps: v.drift_substeps,
            non_finite: v.non_finite,
            cross_positivity_violations: v.cross_positivity_violations,
            frame_leak,
        }
    }

    /// Add an angle pass's outflow `[theta_h lower, upper, theta_k lower, upper]` to the
    /// exits (through window edges) and take it from the surviving mass; returns that
    /// exit mass and the frame's leak (the outflow through a moving frame's box edges).
    fn count_exits(&mut self, mut exits: [f64; 4]) -> (f64, f64) {
        let mut frame_leak = 0.0;
        for (e, &is_exit) in exits.iter_mut().zip(&self.exit_edges) {
            if !is_exit {
                frame_leak += *e;
                *e = 0.0;
            }
        }
        let exit_mass: f64 = exits.iter().sum();
        for (x, y) in self.exit.iter_mut().zip(exits) {
            *x += y;
        }
        self.survival -= exit_mass;
        (exit_mass, frame_leak)
    }

    /// Take the trailing angle half step that the last step left owed
    /// ([`step_joined`](Self::step_joined)), so that the density is that of whole steps
    /// again; nothing when none is owed. The step is finished as a whole step finishes
    /// (its two angle passes' outflows summed per edge, the record and diagnostics of the
    /// whole step), so a step followed at once by `settle` is bitwise the whole step.
    ///
    /// # Errors
    /// [`FpError::NonFiniteDensity`] if the density stops being finite.
    pub(crate) fn settle(&mut self) -> Result<()> {
        let Some(mut o) = self.owed.take() else {
            return Ok(());
        };
        let (a, v) = (&mut o.angle, &mut o.velocity);
        finish_strang(
            &self.grid,
            &self.blk,
            &mut self.p,
            self.dt,
            &self.params,
            a,
            v,
        );
        (self.exit, self.survival, self.diag) = (o.exit_before, o.survival_before, o.diag_before);
        let info = self.step_record(&o.angle, &o.velocity);
        self.close_step(&info)
    }

    /// The end of a step with record `info`: the density must be finite with a positive
    /// mass; its renormalization to the surviving mass is left to the next read, and the
    /// step enters the diagnostics.
    fn close_step(&mut self, info: &StepInfo) -> Result<()> {
        if !(info.mass_before_renorm.is_finite() && info.mass_before_renorm > 0.0) {
            return Err(FpError::NonFiniteDensity {
                step: self.steps,
                t: self.t,
                detail: self.non_finite_detail(info),
            });
        }
        self.scale = info.mass_expected / info.mass_before_renorm;
        self.diag.record(info);
        Ok(())
    }

    /// Run `schedule.n_steps` steps, calling `on_save` at step 0 and at every step the
    /// schedule saves, and `on_step` after every step; either may stop the run by returning
    /// `ControlFlow::Break`, which gives [`FpError::Interrupted`].
    ///
    /// With `pool`, every step runs its parallel work on that rayon pool while the loop
    /// itself (and so `on_step`, `on_save`) stays on the calling thread, e.g. Python's
    /// main thread, where Ctrl-C can be noticed.
    pub fn run(
        &mut self,
        schedule: crate::problem::SaveSchedule,
        pool: Option<&rayon::ThreadPool>,
        on_save: &mut dyn FnMut(&mut Solver) -> Result<()>,
        on_step: &mut dyn FnMut(&StepInfo) -> ControlFlow<()>,
    ) -> Result<f64> {
        let start = Instant::now();
        if self.steps == 0 {
            on_save(self)?;
        }
        // A restored solver ([`Solver::restore`]) goes on from its own step. Steps
        // between saves are joined (`step_joined`); the solver is settled when the run
        // stops early.
        for k in self.steps + 1..=schedule.n_steps {
            let defer = k < schedule.n_steps && !schedule.saves(k);
            let info = match pool {
                Some(p) => p.install(|| self.step_joined(defer))?,
                None => self.step_joined(defer)?,
            };
            if on_step(&info).is_break() {
                match pool {
                    Some(p) => p.install(|| self.settle())?,
                    None => self.settle()?,
                }
                return Err(FpError::Interrupted {
                    t: self.t,
                    steps: self.steps,
                });
            }
            if schedule.saves(k) {
                on_save(self)?;
            }
        }
        Ok(start.elapsed().as_secs_f64())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::{gaussian_cell_averages, Solver};
    use crate::grid::{Axis, Grid};
    use crate::model::linear::LinearModel;
    use crate::scheme::{Scheme, SchemeParams, Splitting};

    /// A Strang solve of the linear oscillator with both angles windowed (mass leaves
    /// through all four edges within a few steps).
    fn windowed(scheme: Scheme) -> Solver {
        let g = Grid::two_dof([12, 12, 10, 10], [-5.0, 5.0], [-5.0, 5.0])
            .unwrap()
            .with_angle_window(Axis::ThetaH, [-0.5, 0.6], "grid.theta_h")
            .unwrap()
            .with_angle_window(Axis::ThetaK, [-0.6, 0.4], "grid.theta_k")
            .unwrap();
        let params = SchemeParams {
            scheme,
            splitting: Splitting::Strang,
            ..Default::default()
        };
        let p0 = gaussian_cell_averages(&g, [0.0, -0.1, 0.5, -0.5], [0.2, 0.2, 1.0, 1.0]);
        Solver::new(
            g,
            Arc::new(LinearModel::reference_oscillator()),
            params,
            0.02,
            p0,
        )
    }

    /// A step that leaves its trailing angle half step owed, settled at once, is bitwise
    /// the whole step: density, pending renormalization, exits, surviving mass and
    /// diagnostics, for both schemes. Steps joined over several steps differ from whole
    /// steps (one angle pass of `dt` for two of `dt/2`), but keep the mass equal to the
    /// surviving mass and the exits equal to the mass that left, to rounding.
    #[test]
    fn a_deferred_step_settled_at_once_is_the_whole_step() {
        for scheme in [Scheme::HighOrder, Scheme::Paper] {
            let (mut whole, mut split, mut joined) =
                (windowed(scheme), windowed(scheme), windowed(scheme));
            for k in 0..6 {
                let w = whole.step().unwrap();
                split.step_joined(true).unwrap();
                assert!(split.owed.is_some());
                split.settle().unwrap();
                joined.step_joined(k < 5).unwrap();
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&whole.p), bits(&split.p), "{scheme:?} step {k}");
                assert_eq!(whole.scale.to_bits(), split.scale.to_bits());
                assert_eq!(bits(&whole.exit), bits(&split.exit));
                assert_eq!(whole.survival.to_bits(), split.survival.to_bits());
                assert_eq!(whole.diag, split.diag, "{scheme:?} step {k}");
                assert!(w.exit_mass > 0.0 || k == 0, "{scheme:?} step {k}: no exits");
            }
            assert!(joined.owed.is_none());
            let left: f64 = joined.exit.iter().sum();
            assert!((joined.survival + left - 1.0).abs() < 1e-15);
            let mass = joined.observables().mass;
            assert!(
                (mass - joined.survival).abs() < 1e-14,
                "{mass} {}",
                joined.survival
            );
            // Measured on this coarse grid (Courant numbers near 1 at the windows):
            // 1.14e-3 (`high_order`) and 3.0e-4 (paper) of surviving mass, against
            // 1.0e-2 between the two schemes' whole steps.
            let gap = (joined.survival - whole.survival).abs();
            let bound = if scheme == Scheme::HighOrder {
                2e-3
            } else {
                6e-4
            };
            assert!(
                gap > 0.0 && gap < bound,
                "{scheme:?}: survival joined {} against whole {}",
                joined.survival,
                whole.survival
            );
        }
    }
}
