//! A validated, runnable problem: the grid, the model, the scheme, the initial
//! condition, the time stepping and the save schedule, built from a
//! [`Config`] by [`Config::build`]. Everything downstream (solver,
//! Monte Carlo, spectra, identification) takes a [`Problem`], never the TOML layer.

use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use crate::config::Config;
use crate::error::{FpError, Result};
use crate::grid::Grid;
use crate::model::Model;
use crate::scheme::SchemeParams;

mod build;

/// Everything a solve needs, validated.
#[derive(Clone)]
pub struct Problem {
    pub grid: Grid,
    pub model: Arc<dyn Model>,
    pub scheme: SchemeParams,
    pub initial_mean: [f64; 4],
    pub initial_std: [f64; 4],
    pub dt: f64,
    pub n_steps: usize,
    pub save_every_steps: usize,
    pub full_density: bool,
    pub limit_state: Option<LimitState>,
    /// Knee levels (deg) at which the maximum-knee distribution is computed by barrier
    /// solves (`analysis.first_passage.levels_deg`; empty: none).
    pub first_passage_levels_deg: Vec<f64>,
    /// Coloured noise: `(tau_c, initial rate)` of the telegraph equation.
    pub telegraph: Option<(f64, crate::operator::telegraph::InitialRate)>,
    /// Moving-frame settings (`grid.frame = "moving"`); `grid` is then the lab domain.
    pub frame: Option<crate::frame::FrameParams>,
    /// The config it came from.
    pub config: Config,
}

/// Limit-state settings (`[analysis.limit_state]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LimitState {
    pub band_deg: [f64; 2],
    pub threshold: f64,
    /// Which probability the verdict applies.
    pub definition: LimitDefinition,
}

/// The two limit-state questions (`analysis.limit_state.definition`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitDefinition {
    /// `P(theta_k(t*) outside band)` at the time `t*` of the largest knee median (the
    /// paper's definition; the default).
    AtPeakMedian,
    /// `P(max_t theta_k > hi) + P(max_t theta_k < lo)`: the knee exceeds the band at some
    /// time of the swing, or never reaches it ([`crate::first_passage`]).
    OverSwing,
}

/// The one-line verdict every driver prints:
/// `limit state reached: P(<event>) = <probability> > <threshold>` (or `not reached`,
/// `<=`). `probability` is already formatted (with its standard error when it has one).
pub fn verdict_line(reached: bool, event: &str, probability: &str, threshold: f64) -> String {
    let (word, cmp) = if reached {
        ("limit state reached", ">")
    } else {
        ("limit state not reached", "<=")
    };
    format!("{word}: P({event}) = {probability} {cmp} {threshold}")
}

impl Problem {
    /// Steps of the whole solve: the solve itself and one barrier solve per first-passage
    /// level ([`crate::first_passage::levels_needed`]), for progress bars.
    pub fn total_steps(&self) -> usize {
        self.n_steps * (1 + crate::first_passage::levels_needed(self).len())
    }

    /// When the solver saves a frame: step 0, every `save_every_steps`, and the last step.
    pub fn schedule(&self) -> SaveSchedule {
        SaveSchedule {
            n_steps: self.n_steps,
            every: self.save_every_steps.max(1),
            dt: self.dt,
        }
    }

    /// The grid the solver allocates: `grid` itself, or on a moving frame the lab domain
    /// with the frame's cell counts (its position changes, its size does not).
    pub fn solver_grid(&self) -> Grid {
        match &self.frame {
            None => self.grid.clone(),
            Some(f) => {
                let mut g = self.grid.clone();
                for a in 0..4 {
                    if g.n[a] > 1 {
                        g.d[a] *= g.n[a] as f64 / f.n[a] as f64;
                        g.n[a] = f.n[a];
                    }
                }
                g
            }
        }
    }

    /// Refuse a problem whose solve would not fit in memory: the solver's grid, plus on a
    /// moving frame the lab-grid copy of the full density when it is written.
    pub fn check_memory(&self, threads: usize) -> Result<()> {
        let g = self.solver_grid();
        g.check_memory(threads)?;
        if self.frame.is_some() && self.full_density {
            let need = g.memory_bytes(threads) + 16 * self.grid.cells() as u64;
            if let Some(avail) = crate::grid::available_memory_bytes() {
                if need > avail {
                    return Err(FpError::GridTooLarge {
                        cells: self.grid.cells(),
                        bytes: need,
                        available: avail,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Config {
    /// Validate and build the problem; `base_dir` resolves relative table paths.
    pub fn build(&self, base_dir: &Path) -> Result<Problem> {
        build::build_problem(self, base_dir, None)
    }

    /// As [`build`](Self::build), with the fields of a `table` model given as arrays
    /// (named as in a table file) instead of files; `model.file(s)` must then be absent.
    pub fn build_with_tables(
        &self,
        base_dir: &Path,
        fields: &dyn Fn(&str) -> Result<ndarray::ArrayD<f64>>,
    ) -> Result<Problem> {
        build::build_problem(self, base_dir, Some(fields))
    }
}

/// The saved frames of a run: step 0, every `every` steps, and the last step. The solver,
/// the Monte Carlo and every writer of a time axis use this one schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SaveSchedule {
    pub n_steps: usize,
    pub every: usize,
    pub dt: f64,
}

impl SaveSchedule {
    /// Whether step `k` (1-based; step 0 is always saved) is saved.
    pub fn saves(&self, k: usize) -> bool {
        k % self.every.max(1) == 0 || k == self.n_steps
    }

    /// The saved times (s), step 0 first.
    pub fn times(&self) -> Vec<f64> {
        std::iter::once(0.0)
            .chain(
                (1..=self.n_steps)
                    .filter(|&k| self.saves(k))
                    .map(|k| k as f64 * self.dt),
            )
            .collect()
    }
}
