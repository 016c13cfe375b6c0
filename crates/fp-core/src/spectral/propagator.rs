//! The `propagator` route: one step of the *linear* splitting scheme as a matrix-free
//! operator `P ~ exp(dt L)` (first-order upwind advection, i.e. `limiter = "upwind"`;
//! Chang–Cooper implicit Euler; explicit central cross term; Lie splitting; no
//! renormalization), applied by the solver's own passes on the tiled density.

use faer::dyn_stack::{MemStack, StackReq};
use faer::matrix_free::LinOp;
use faer::{MatMut, MatRef, Par};

use crate::layout::Blocking;
use crate::operator::limiter::Limiter;
use crate::problem::Problem;
use crate::scheme::{split_step_with, Joins, Scheme, SchemeParams, Splitting, VelocityFactors};

/// `x -> P x` for one linear splitting step of length `dt`.
pub struct Propagator<'a> {
    pub problem: &'a Problem,
    pub dt: f64,
    blk: Blocking,
    params: SchemeParams,
    /// The Chang–Cooper factorizations, kept between applications when they fit in a
    /// quarter of the available memory (as the solver does; bitwise the same `P x`).
    factors: Option<std::sync::Mutex<VelocityFactors>>,
}

impl std::fmt::Debug for Propagator<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Propagator(dt = {})", self.dt)
    }
}

impl<'a> Propagator<'a> {
    pub fn new(problem: &'a Problem, dt: f64) -> Self {
        Propagator {
            problem,
            dt,
            blk: Blocking::new(problem.grid.n),
            params: SchemeParams {
                scheme: Scheme::Paper,
                splitting: Splitting::Lie,
                cfl_max: problem.scheme.cfl_max,
                limiter: Limiter::Upwind,
                ..Default::default()
            },
            factors: VelocityFactors::fit(&problem.grid)
                .then(|| std::sync::Mutex::new(VelocityFactors::new())),
        }
    }

    /// `y = P x` (C order), using `buf` (one density) as the tiled workspace.
    pub fn step(&self, x: &[f64], y: &mut [f64], buf: &mut Vec<f64>) {
        let g = &self.problem.grid;
        buf.resize(g.cells(), 0.0);
        self.blk.to_blocked(x, buf);
        let mut factors = self
            .factors
            .as_ref()
            .map(|f| f.lock().expect("factorizations"));
        split_step_with(
            g,
            &self.blk,
            &*self.problem.model,
            buf,
            self.dt,
            1.0,
            &self.params,
            factors.as_deref_mut(),
            Joins::default(),
        );
        self.blk.to_c_order(buf, y);
    }

    /// The stationary measure as the dominant eigenvector of `P`, by power iteration
    /// (normalized to `sum p dV = 1` each step) from `p0`, until the L1 change of a step
    /// falls below `tol` or `max_iter` steps. Returns `(p, iterations, last change)`.
    pub fn stationary(&self, p0: Vec<f64>, tol: f64, max_iter: usize) -> (Vec<f64>, usize, f64) {
        let dv = self.problem.grid.dv();
        let mut p = p0;
        let mut q = vec![0.0; p.len()];
        let mut buf = Vec::new();
        let mut change = f64::INFINITY;
        for it in 1..=max_iter {
            self.step(&p, &mut q, &mut buf);
            let m: f64 = q.iter().sum::<f64>() * dv;
            let f = 1.0 / m;
            change = 0.0;
            for (a, b) in p.iter_mut().zip(&q) {
                let v = b * f;
                change += (v - *a).abs();
                *a = v;
            }
            change *= dv;
            if change < tol {
                return (p, it, change);
            }
        }
        (p, max_iter, change)
    }
}

impl LinOp<f64> for Propagator<'_> {
    fn apply_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }
    fn nrows(&self) -> usize {
        self.problem.grid.cells()
    }
    fn ncols(&self) -> usize {
        self.problem.grid.cells()
    }
    /// As [`PropagatorPower`] with one step.
    fn apply(&self, out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, par: Par, s: &mut MemStack) {
        PropagatorPower { prop: self, m: 1 }.apply(out, rhs, par, s)
    }
    fn conj_apply(&self, out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, par: Par, s: &mut MemStack) {
        self.apply(out, rhs, par, s)
    }
}

/// `x -> P^m x`: `m` steps of a [`Propagator`] per application.
pub struct PropagatorPower<'a> {
    pub prop: &'a Propagator<'a>,
    pub m: usize,
}

impl std::fmt::Debug for PropagatorPower<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}^{}", self.prop, self.m)
    }
}

impl PropagatorPower<'_> {
    /// `y = P^m x` (C order), with `tmp` and `buf` as workspace: the steps alternate
    /// between `y` and `tmp`, so at most one copy is made.
    pub fn step(&self, x: &[f64], y: &mut [f64], tmp: &mut Vec<f64>, buf: &mut Vec<f64>) {
        self.prop.step(x, y, buf);
        if self.m == 1 {
            return;
        }
        tmp.resize(y.len(), 0.0);
        for k in 1..self.m {
            if k % 2 == 1 {
                self.prop.step(y, tmp, buf);
            } else {
                self.prop.step(tmp, y, buf);
            }
        }
        if self.m % 2 == 0 {
            y.copy_from_slice(tmp);
        }
    }
}

impl LinOp<f64> for PropagatorPower<'_> {
    fn apply_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }
    fn nrows(&self) -> usize {
        self.prop.nrows()
    }
    fn ncols(&self) -> usize {
        self.prop.ncols()
    }
    fn apply(&self, mut out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, _par: Par, _s: &mut MemStack) {
        let n = self.nrows();
        let (mut x, mut y, mut tmp, mut buf) = (vec![0.0; n], vec![0.0; n], Vec::new(), Vec::new());
        for c in 0..rhs.ncols() {
            for i in 0..n {
                x[i] = rhs[(i, c)];
            }
            self.step(&x, &mut y, &mut tmp, &mut buf);
            for i in 0..n {
                out[(i, c)] = y[i];
            }
        }
    }
    fn conj_apply(&self, out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, par: Par, s: &mut MemStack) {
        self.apply(out, rhs, par, s)
    }
}
