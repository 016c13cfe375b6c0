//! Dynamic programming with the semi-Lagrangian step: the Hamilton–Jacobi–Bellman step, policy
//! evaluation, and the exact forward (adjoint) step (docs/method.md, "Risk-optimal valve
//! control").
//!
//! **Equation.** `-V_t = min_u (L_u^* V + c(x, u))` on `[0, T]` with the objective's
//! terminal and boundary values; `V(0, x)` is the least expected cost from `x`.
//!
//! **Scheme.** Backward in time with the semi-Lagrangian step
//! `V_n(x) = min_u [(S_u V_{n+1})(x) + h c_u(x)]` ([`super::semi_lagrangian`]): monotone,
//! with no step-size condition. The minimizer is taken cell by cell, ties to the lowest
//! control index, so the result is the same on any thread count.
//!
//! **Over the swing** the event "the knee exceeds `hi`, or never reaches `lo`" needs one
//! bit of memory, whether `lo` has been reached: two value functions, `V_a` (reached:
//! the barrier at `hi` is worth 1, the horizon 0) and `V_b` (not yet: the horizon is
//! worth 1). Leaving the domain through any other face is worth 1 in both (the state
//! has left what the model covers; the Monte Carlo counts such paths the same way).
//! `V_b` lives on the knee cells below `lo` (a face of the grid); on the cells above it
//! takes `V_a`'s values after every step, which is the switch of mode when a step
//! carries the knee across `lo`.

use rayon::prelude::*;

use super::semi_lagrangian::{multi_index, Node, Nodes, SemiLagrangian};

/// What the value function prices.
#[derive(Debug, Clone)]
pub enum Objective {
    /// Leaving the band over the horizon: the knee crosses the barrier (the upper face of
    /// the knee window, `hi`), or it never reaches knee cell `k_lo` (the band's lower
    /// edge is that cell's lower face). Two modes: 0 = `lo` reached, 1 = not yet.
    OverSwing { k_lo: usize },
    /// A terminal cost per cell at the horizon and the value of leaving the domain
    /// (one mode).
    Terminal { terminal: Vec<f64>, exit_value: f64 },
}

impl Objective {
    pub fn modes(&self) -> usize {
        match self {
            Objective::OverSwing { .. } => 2,
            Objective::Terminal { .. } => 1,
        }
    }
}

/// The time grid of a dynamic program: `slices` control intervals of `per_slice`
/// steps `h` (the step of the semi-Lagrangian scheme).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub h: f64,
    pub per_slice: usize,
    pub slices: usize,
}

impl Timing {
    pub fn new(slice_dt: f64, slices: usize, per_slice: usize) -> Timing {
        let per_slice = per_slice.max(1);
        Timing {
            h: slice_dt / per_slice as f64,
            per_slice,
            slices,
        }
    }
    pub fn steps(&self) -> usize {
        self.per_slice * self.slices
    }
}

/// A dynamic program: the step, the objective and the time grid (`timing.h` must be
/// the step's `dt`).
pub struct Dp<'a> {
    pub sl: &'a SemiLagrangian,
    pub objective: Objective,
    pub timing: Timing,
    /// Told after every backward step how many settings it evaluated per cell (all of
    /// them when minimizing, one for a given control): a progress count.
    pub tick: Option<&'a (dyn Fn(u64) + Sync)>,
}

/// The control of one backward step: minimize, or a given control per (mode, cell).
pub enum Pick<'a> {
    Min,
    Fixed(&'a (dyn Fn(usize, usize) -> usize + Sync)),
}

/// Per mode, the least of `q(iu)[m]` over the controls `0..nu` and its control, ties to
/// the lowest index (so the choice is the same on any thread count).
fn least<const M: usize>(nu: usize, mut q: impl FnMut(usize) -> [f64; M]) -> ([f64; M], [u8; M]) {
    let (mut best, mut arg) = ([f64::INFINITY; M], [0u8; M]);
    for iu in 0..nu {
        let q = q(iu);
        for m in 0..M {
            if q[m] < best[m] {
                best[m] = q[m];
                arg[m] = iu as u8;
            }
        }
    }
    (best, arg)
}

/// The result of the minimizing backward pass.
pub struct Optimum {
    /// `V(0)` per mode.
    pub value: Vec<Vec<f64>>,
    /// The minimizer at the first sub-step of every control interval:
    /// `[slice][mode][cell]`, flattened.
    pub policy: Vec<u8>,
}

impl<'a> Dp<'a> {
    /// `(barrier value, exit value)` of mode `m`.
    fn absorbed(&self, m: usize) -> (f64, f64) {
        match (&self.objective, m) {
            // Leaving the domain counts as leaving the band (as the Monte Carlo counts it).
            (Objective::OverSwing { .. }, _) => (1.0, 1.0),
            (Objective::Terminal { exit_value, .. }, _) => (0.0, *exit_value),
        }
    }

    /// The values at the horizon, per mode.
    pub fn terminal(&self) -> Vec<Vec<f64>> {
        let g = &self.sl.grid;
        match &self.objective {
            Objective::OverSwing { k_lo } => {
                let a = vec![0.0; g.cells()];
                let b = (0..g.cells())
                    .map(|c| {
                        if multi_index(g, c)[1] < *k_lo {
                            1.0
                        } else {
                            0.0
                        }
                    })
                    .collect();
                vec![a, b]
            }
            Objective::Terminal { terminal, .. } => vec![terminal.clone()],
        }
    }

    /// The cells at and above knee cell `k_lo` (where mode 1 is mode 0), as contiguous
    /// runs of the C-order index: one per hip angle cell.
    fn above_lo(&self) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
        let g = &self.sl.grid;
        let k_lo = match self.objective {
            Objective::OverSwing { k_lo } => k_lo,
            Objective::Terminal { .. } => g.n[1],
        };
        let plane = g.n[2] * g.n[3];
        (0..g.n[0]).map(move |ih| {
            let base = ih * g.n[1] * plane;
            base + k_lo.min(g.n[1]) * plane..base + g.n[1] * plane
        })
    }

    /// Mode switch: mode 1 takes mode 0's values (or, forward, hands its mass to mode 0)
    /// on the knee cells at and above `k_lo`.
    fn switch<T: Copy + std::ops::AddAssign + Default>(&self, v: &mut [Vec<T>], forward: bool) {
        if v.len() < 2 {
            return;
        }
        let (a, b) = v.split_at_mut(1);
        let (a, b) = (&mut a[0], &mut b[0]);
        for r in self.above_lo() {
            for c in r {
                if forward {
                    a[c] += b[c];
                    b[c] = T::default();
                } else {
                    b[c] = a[c];
                }
            }
        }
    }

    /// One backward step `v -> out`; the chosen control per cell goes to `arg`.
    ///
    /// Over the swing, mode 1 is not formed on the cells at and above `k_lo` (the mode
    /// switch overwrites them with mode 0), and below it both modes of a cell are formed
    /// together wherever they take the same control ([`SemiLagrangian::expect_modes`]).
    /// The values are those of one `expect` per mode, cell and control, bitwise.
    pub fn step_back(
        &self,
        v: &[Vec<f64>],
        out: &mut [Vec<f64>],
        arg: &mut [Vec<u8>],
        pick: &Pick,
        with_cost: bool,
    ) {
        let sl = self.sl;
        let h = self.timing.h;
        let nu = sl.values.len();
        let cost = |iu: usize, x: usize| if with_cost { h * sl.cost(iu, x) } else { 0.0 };
        match self.objective {
            Objective::OverSwing { k_lo } => {
                let g = &sl.grid;
                let plane = g.n[2] * g.n[3];
                let ends = [self.absorbed(0), self.absorbed(1)];
                let vv = [&v[0][..], &v[1][..]];
                let (o0, o1) = out.split_at_mut(1);
                let (a0, a1) = arg.split_at_mut(1);
                o0[0]
                    .par_iter_mut()
                    .zip(o1[0].par_iter_mut())
                    .zip(a0[0].par_iter_mut().zip(a1[0].par_iter_mut()))
                    .enumerate()
                    .for_each(|(x, ((o0, o1), (a0, a1)))| {
                        let one = |iu: usize, m: usize| {
                            let sw = (m == 1).then_some((k_lo, vv[0]));
                            sl.expect(iu, x, vv[m], ends[m], sw) + cost(iu, x)
                        };
                        let both = |iu: usize| {
                            let [q0, q1] = sl.expect_modes(iu, x, vv, ends, k_lo);
                            let c = cost(iu, x);
                            [q0 + c, q1 + c]
                        };
                        // Knee cell at or above k_lo: mode 1 is mode 0 there.
                        let above = (x / plane) % g.n[1] >= k_lo;
                        match pick {
                            Pick::Fixed(f) => {
                                let iu0 = f(0, x);
                                *a0 = iu0 as u8;
                                if above {
                                    *o0 = one(iu0, 0);
                                    return;
                                }
                                let iu1 = f(1, x);
                                *a1 = iu1 as u8;
                                if iu0 == iu1 {
                                    [*o0, *o1] = both(iu0);
                                } else {
                                    (*o0, *o1) = (one(iu0, 0), one(iu1, 1));
                                }
                            }
                            Pick::Min if above => {
                                ([*o0], [*a0]) = least(nu, |iu| [one(iu, 0)]);
                            }
                            Pick::Min => ([*o0, *o1], [*a0, *a1]) = least(nu, both),
                        }
                    });
                self.switch(out, false);
                self.switch(arg, false);
            }
            Objective::Terminal { .. } => {
                let ends = self.absorbed(0);
                out[0]
                    .par_iter_mut()
                    .zip(arg[0].par_iter_mut())
                    .enumerate()
                    .for_each(|(x, (o, a))| {
                        let val = |iu: usize| sl.expect(iu, x, &v[0], ends, None) + cost(iu, x);
                        match pick {
                            Pick::Fixed(f) => {
                                let iu = f(0, x);
                                *a = iu as u8;
                                *o = val(iu);
                            }
                            Pick::Min => ([*o], [*a]) = least(nu, |iu| [val(iu)]),
                        }
                    });
            }
        }
        if let Some(t) = self.tick {
            t(match pick {
                Pick::Min => nu as u64,
                Pick::Fixed(_) => 1,
            });
        }
    }

    /// The minimizing backward pass from the horizon to `t = 0`.
    pub fn optimum(&self) -> Optimum {
        let n = self.sl.grid.cells();
        let modes = self.objective.modes();
        let mut v = self.terminal();
        let mut w = vec![vec![0.0; n]; modes];
        let mut arg = vec![vec![0u8; n]; modes];
        let mut policy = vec![0u8; self.timing.slices * modes * n];
        for step in (0..self.timing.steps()).rev() {
            self.step_back(&v, &mut w, &mut arg, &Pick::Min, true);
            std::mem::swap(&mut v, &mut w);
            if step % self.timing.per_slice == 0 {
                let s = step / self.timing.per_slice;
                for (m, a) in arg.iter().enumerate() {
                    policy[(s * modes + m) * n..(s * modes + m + 1) * n].copy_from_slice(a);
                }
            }
        }
        Optimum { value: v, policy }
    }

    /// The value at `t = 0` of the policy `f(step, mode, cell) -> control index` (with
    /// the running cost or without: the probability alone).
    pub fn evaluate(
        &self,
        f: &(dyn Fn(usize, usize, usize) -> usize + Sync),
        with_cost: bool,
    ) -> Vec<Vec<f64>> {
        self.evaluate_from(self.terminal(), 0, self.timing.steps(), f, with_cost)
    }

    /// Backward from `v` at step `to` down to step `from`.
    pub fn evaluate_from(
        &self,
        mut v: Vec<Vec<f64>>,
        from: usize,
        to: usize,
        f: &(dyn Fn(usize, usize, usize) -> usize + Sync),
        with_cost: bool,
    ) -> Vec<Vec<f64>> {
        let n = self.sl.grid.cells();
        let modes = v.len();
        let mut w = vec![vec![0.0; n]; modes];
        let mut arg = vec![vec![0u8; n]; modes];
        for step in (from..to).rev() {
            let g = |m: usize, x: usize| f(step, m, x);
            self.step_back(&v, &mut w, &mut arg, &Pick::Fixed(&g), with_cost);
            std::mem::swap(&mut v, &mut w);
        }
        v
    }

    /// The density `p0` (cell values) split into the modes it starts in.
    pub fn initial_modes(&self, p0: &[f64]) -> Vec<Vec<f64>> {
        match self.objective {
            Objective::OverSwing { .. } => {
                let mut v = vec![vec![0.0; p0.len()], p0.to_vec()];
                self.switch(&mut v, true);
                v
            }
            Objective::Terminal { .. } => vec![p0.to_vec()],
        }
    }

    /// Forward from `p` (per mode, cell values) over steps `from..to` with control `iu`
    /// everywhere (`p <- S_u^T p`, a serial scatter in a fixed order); returns the cost
    /// accrued (exits at their values and the running cost, times `dV`).
    pub fn forward(
        &self,
        p: &mut [Vec<f64>],
        from: usize,
        to: usize,
        iu: usize,
        with_cost: bool,
    ) -> f64 {
        let sl = self.sl;
        let h = self.timing.h;
        let dv = sl.grid.dv();
        let n = sl.grid.cells();
        let modes = p.len();
        let mut next = vec![vec![0.0; n]; modes];
        let (mut buf, mut other) = (Nodes::with_capacity(64), Nodes::with_capacity(64));
        let mut acc = 0.0;
        for _ in from..to {
            next.iter_mut()
                .for_each(|v| v.iter_mut().for_each(|x| *x = 0.0));
            for m in 0..modes {
                let (vb, ve) = self.absorbed(m);
                let sw = match self.objective {
                    Objective::OverSwing { k_lo } if m == 1 => Some(k_lo),
                    _ => None,
                };
                for x in 0..n {
                    let px = p[m][x];
                    if px == 0.0 {
                        continue;
                    }
                    if with_cost {
                        acc += h * dv * sl.cost(iu, x) * px;
                    }
                    sl.step_nodes(iu, x, sw, &mut buf, &mut other);
                    for (nodes, target, vb, ve) in [(&buf, m, vb, ve), (&other, 0, 1.0, 1.0)] {
                        for &(node, w) in nodes.iter() {
                            match node {
                                Node::Cell(i) => next[target][i] += w * px,
                                Node::Barrier => acc += dv * w * px * vb,
                                Node::Exit => acc += dv * w * px * ve,
                                Node::Switch => unreachable!("switch nodes are resolved"),
                            }
                        }
                    }
                }
            }
            for (a, b) in p.iter_mut().zip(next.iter_mut()) {
                std::mem::swap(a, b);
            }
            self.switch(p, true);
        }
        acc
    }

    /// `sum_m <p_m, v_m> dV`.
    pub fn pair(&self, p: &[Vec<f64>], v: &[Vec<f64>]) -> f64 {
        let dv = self.sl.grid.dv();
        p.iter()
            .zip(v)
            .map(|(a, b)| crate::risk::dot(a, b))
            .sum::<f64>()
            * dv
    }
}
