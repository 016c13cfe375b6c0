//! The solver on a moving frame ([`crate::frame`]): its construction, the box update
//! and remap before a step, and the lab-frame view of its observables and density.

use std::sync::Arc;

use crate::frame::{choose_box, initial_box, FrameBox, FrameParams, ShearedModel};
use crate::grid::Grid;
use crate::model::Model;
use crate::observables::Observables;
use crate::scheme::{CrossScheme, SchemeParams};

use super::{initial_gaussian, Solver};

/// The model as a frame with shear `s` sees it.
pub(super) fn frame_model(inner: &Arc<dyn Model>, s: f64) -> Arc<dyn Model> {
    if s == 0.0 {
        inner.clone()
    } else {
        Arc::new(ShearedModel {
            inner: inner.clone(),
            s,
        })
    }
}

/// State of a moving-frame solve ([`crate::frame`]).
pub(super) struct MovingFrame {
    /// The lab domain: windows, output axes.
    pub(super) lab: Grid,
    params: FrameParams,
    /// The model in lab coordinates (the solver's `model` is its sheared view).
    pub(super) inner: Arc<dyn Model>,
    /// Frames used so far, `(time from which it is used, box)`; the last is the current
    /// one (never empty).
    pub(super) path: Vec<(f64, FrameBox)>,
    /// Remap buffers (C order), kept so updates do not allocate.
    buf: Vec<f64>,
    spare: Vec<f64>,
}

impl Solver {
    /// A solver on a moving frame over the lab domain `lab`, starting from the Gaussian
    /// with diagonal covariance `(mean, std)` at `t = 0` ([`crate::frame`]).
    pub fn moving(
        lab: Grid,
        model: Arc<dyn Model>,
        params: SchemeParams,
        dt: f64,
        mean: [f64; 4],
        std: [f64; 4],
        frame: FrameParams,
    ) -> Self {
        let b = initial_box(&lab, &*model, mean, std, dt, &frame);
        let grid = b.grid(&lab, frame.n);
        let p0 = initial_gaussian(&grid, mean, std, params.scheme);
        let view = frame_model(&model, b.kshear);
        // The cell aspect ratio follows the density, not the noise: the cross term needs
        // the lattice stencil to stay positive.
        let params = SchemeParams {
            cross: CrossScheme::Lattice,
            ..params
        };
        let mut s = Solver::new(grid, view, params, dt, p0);
        s.exit_edges = b.exit_edges(&lab);
        s.moving = Some(MovingFrame {
            lab,
            params: frame,
            inner: model,
            path: vec![(0.0, b)],
            buf: Vec::new(),
            spare: Vec::new(),
        });
        s
    }

    /// The moving frame's boxes so far, `(time from which each is used, box)`; `None` on
    /// a fixed grid.
    pub fn frame_path(&self) -> Option<&[(f64, FrameBox)]> {
        self.moving.as_ref().map(|m| &m.path[..])
    }

    /// Whether the next step starts with a frame update: on a moving frame, every
    /// `update_every` steps.
    pub(super) fn frame_update_due(&self) -> bool {
        self.moving
            .as_ref()
            .is_some_and(|m| self.steps > 0 && self.steps % m.params.update_every == 0)
    }

    /// On a moving frame, every `update_every` steps: [`update_frame`](Self::update_frame).
    pub(super) fn update_frame_if_due(&mut self) {
        if self.frame_update_due() {
            self.update_frame();
        }
    }

    /// Move to the box chosen from the current moments (no-op when it is unchanged).
    fn update_frame(&mut self) {
        let obs = self.observables();
        let (kshear, lab_grid) = {
            let m = self.moving.as_ref().unwrap();
            (self.grid.kshear, m.lab.clone())
        };
        let (mean, cov) = crate::frame::to_lab(obs.mean, obs.cov, kshear);
        let (b, view) = {
            let m = self.moving.as_ref().unwrap();
            let horizon = m.params.update_every as f64 * self.dt;
            let current = m.path.last().map(|(_, b)| *b);
            let b = choose_box(
                &lab_grid,
                &*m.inner,
                mean,
                cov,
                horizon,
                &m.params,
                current.as_ref(),
            );
            if Some(b) == current {
                return;
            }
            (b, frame_model(&m.inner, b.kshear))
        };
        let new_grid = b.grid(&lab_grid, self.grid.n);
        self.apply_scale();
        let m = self.moving.as_mut().unwrap();
        let (mut c, mut spare) = (std::mem::take(&mut m.buf), std::mem::take(&mut m.spare));
        c.resize(self.p.len(), 0.0);
        self.blk.to_c_order(&self.p, &mut c);
        // A telegraph density may be negative: remap it without the positivity limiter.
        let positive = self.telegraph.is_none();
        let lost = crate::frame::remap_density_in_place(
            &self.grid, &new_grid, &mut c, &mut spare, positive,
        );
        self.blk.to_blocked(&c, &mut self.p);
        if let Some(tel) = self.telegraph.as_mut() {
            self.blk.to_c_order(&tel.v, &mut c);
            crate::frame::remap_density_in_place(&self.grid, &new_grid, &mut c, &mut spare, false);
            self.blk.to_blocked(&c, &mut tel.v);
        }
        let m = self.moving.as_mut().unwrap();
        m.buf = c;
        m.spare = spare;
        // Restore the mass that fell outside the new box (the leak) at the next read.
        let kept = self.survival - lost;
        if lost != 0.0 && kept > 0.0 {
            self.scale = self.survival / kept;
        }
        self.diag.frame_leak_mass += lost;
        self.diag.frame_updates += 1;
        self.grid = new_grid;
        self.model = view;
        self.model_checked = false;
        self.exit_edges = b.exit_edges(&lab_grid);
        let t = self.t;
        self.moving.as_mut().unwrap().path.push((t, b));
    }

    /// [`observables`](Self::observables) as the lab sees them on a moving frame: moments
    /// in lab coordinates and marginals remapped onto the lab axes
    /// ([`crate::frame::observables_to_lab`]); `None` on a fixed grid, where they are
    /// `frame_obs` itself.
    pub fn lab_observables(&self, frame_obs: &Observables) -> Option<Observables> {
        self.moving
            .as_ref()
            .map(|m| crate::frame::observables_to_lab(&self.grid, &m.lab, frame_obs))
    }

    /// The density on the lab grid (C order): [`density`](Self::density) on a fixed
    /// grid, remapped from the moving frame otherwise.
    pub fn lab_density(&mut self) -> Vec<f64> {
        let d = self.density();
        match &self.moving {
            None => d,
            Some(m) => crate::frame::remap_density(&self.grid, &m.lab, &d, true).0,
        }
    }
}
