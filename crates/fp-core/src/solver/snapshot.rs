//! The solver's state as data: what a checkpoint stores, so that a solve restored from
//! it continues to bitwise the same result as one that never stopped
//! (docs/method.md, "Checkpoints").
//!
//! Everything that evolves is kept: the density buffer exactly as it is (blocked order,
//! with its pending renormalization factor and, between joined Strang steps, its owed
//! angle half step), the surviving mass, the window exits, the
//! time and step count, the diagnostics so far, the telegraph rate, and a moving frame's
//! path of boxes. What follows from the problem (grid, model, scheme, operators) is
//! rebuilt by [`Solver::for_problem`] and then moved to the state's frame.

use serde::{Deserialize, Serialize};

use super::moving::frame_model;
use super::{Diagnostics, OwedHalfStep, Solver};
use crate::error::{FpError, Result};
use crate::frame::FrameBox;

/// A solver's evolving state ([`Solver::snapshot`], [`Solver::restore`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SolverState {
    /// The density buffer in the solver's blocked order, not yet multiplied by `scale`.
    pub p: Vec<f64>,
    /// The telegraph rate `p_t` (blocked order) of a coloured-noise solve.
    pub rate: Option<Vec<f64>>,
    pub scalars: SolverScalars,
}

/// The small part of a [`SolverState`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverScalars {
    pub scale: f64,
    pub survival: f64,
    pub exit: [f64; 4],
    pub t: f64,
    pub steps: usize,
    pub diagnostics: Diagnostics,
    /// A moving frame's boxes so far, `(time from which each is used, box)`.
    pub frame_path: Option<Vec<(f64, FrameBox)>>,
    /// What the last Strang step owes when it left its trailing angle half step to the
    /// next step (a checkpoint taken between two joined steps; docs/method.md, "Joined
    /// half steps").
    #[serde(default)]
    pub owed_half_step: Option<OwedHalfStep>,
}

impl Solver {
    /// The state to restore this solver from later (a copy of the density buffer).
    pub fn snapshot(&self) -> SolverState {
        SolverState {
            p: self.p.to_vec(),
            rate: self.telegraph.as_ref().map(|t| t.v.to_vec()),
            scalars: SolverScalars {
                scale: self.scale,
                survival: self.survival,
                exit: self.exit,
                t: self.t,
                steps: self.steps,
                diagnostics: self.diag,
                frame_path: self.moving.as_ref().map(|m| m.path.clone()),
                owed_half_step: self.owed,
            },
        }
    }

    /// Put `state` into a solver built for the same problem ([`Solver::for_problem`]).
    /// The telegraph scratch copy of the previous density is not part of the state: each
    /// telegraph step overwrites it before reading it.
    ///
    /// # Errors
    /// [`FpError::InvalidConfig`] when the state does not fit this solver (another grid,
    /// noise kind or frame).
    pub fn restore(&mut self, state: SolverState) -> Result<()> {
        let bad = |what: &str| {
            Err(FpError::config(
                "checkpoint",
                what.to_string(),
                "a checkpoint of this config",
            ))
        };
        if state.p.len() != self.p.len() {
            return bad("density of another grid size");
        }
        if state.rate.is_some() != self.telegraph.is_some() {
            return bad("another noise kind (white / coloured)");
        }
        let sc = state.scalars;
        match (&mut self.moving, sc.frame_path) {
            (None, None) => {}
            (Some(m), Some(path)) if !path.is_empty() => {
                let b = path.last().unwrap().1;
                let grid = b.grid(&m.lab, self.grid.n);
                self.exit_edges = b.exit_edges(&m.lab);
                self.model = frame_model(&m.inner, b.kshear);
                self.grid = grid;
                self.model_checked = false;
                m.path = path;
            }
            _ => return bad("another frame kind (fixed / moving)"),
        }
        self.p.copy_from_slice(&state.p);
        if let (Some(t), Some(v)) = (self.telegraph.as_mut(), state.rate) {
            if v.len() != t.v.len() {
                return bad("telegraph rate of another grid size");
            }
            t.v.copy_from_slice(&v);
        }
        self.scale = sc.scale;
        self.survival = sc.survival;
        self.exit = sc.exit;
        self.t = sc.t;
        self.steps = sc.steps;
        self.diag = sc.diagnostics;
        self.owed = sc.owed_half_step;
        Ok(())
    }
}
