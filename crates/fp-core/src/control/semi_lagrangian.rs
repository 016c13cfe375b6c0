//! The monotone semi-Lagrangian step of the controlled swing SDE: the one-step
//! expectation the dynamic program minimizes (docs/method.md, "Risk-optimal valve
//! control").
//!
//! **Equation.** For each admissible control `u`, the backward operator of
//! `d theta = omega dt`, `d omega = a(x, u) dt + sigma(x, u) dW` (`sigma sigma^T = 2 D`),
//! `-V_t = omega . grad_theta V + a . grad_omega V + D : grad_omega^2 V + c(x, u)`.
//!
//! **Discretization (Camilli–Falcone).** Over a step `dt` the state moves along the
//! drift and by `+-sqrt(p dt)` times each of the `p` columns `sigma_k` of the Cholesky
//! factor of `2 D` (`p = 2` with both velocity axes, 1 with one):
//!
//! ```text
//! y_k^+- = (theta + (omega + a dt / 2 +- sqrt(p dt) sigma_k / 2) dt,
//!           omega + a_mid dt +- sqrt(p dt) sigma_k),
//! (S_u V)(x) = (1 / 2p) sum_k [V(y_k^+) + V(y_k^-)],     V_n = min_u [S_u V_{n+1} + dt c_u],
//! ```
//!
//! with `V` between cell centres by multilinear interpolation and `a_mid = a + (dt / 2)
//! (f . grad) a` the drift at the midpoint of the deterministic step (`f` the whole
//! drift, the gradient by central differences on the grid). The step's mean matches the
//! SDE's to `O(dt^3)` and its covariance, `theta`–`omega` included, to `O(dt^2)`. Boundaries: a periodic angle wraps; an
//! angle window's faces carry the value of leaving through them (the knee window's upper
//! face, the barrier, and every other exit), interpolated between the last centre and
//! the face, so a foot point beyond a face takes the face's value; a velocity foot point
//! beyond the last centre takes that centre's value (the reflecting wall).
//!
//! **Properties.** Every weight is non-negative and they sum to one, so `S_u` is monotone
//! and a value that is a probability stays in `[0, 1]` exactly, with no step-size
//! condition; minimizing over `u` cell by cell keeps both. The forward step
//! `p_{n+1} = S_u^T p_n` (the same weights, scattered) is its exact adjoint.
//!
//! **Order.** One in `dt`, plus the interpolation error `O(dx^2 / dt)` (numerical
//! diffusion of at most `dx^2 / (8 dt)` per axis, against `|speed| dx / 2` for an upwind
//! Markov chain): convergent to the viscosity solution of the Hamilton–Jacobi–Bellman
//! equation as `dt -> 0` with `dx^2 / dt -> 0` (monotone, stable, consistent). Reference:
//! F. Camilli, M. Falcone, RAIRO Modél. Math. Anal. Numér. 29 (1995) 97–122; M. Falcone,
//! R. Ferretti, *Semi-Lagrangian Approximation Schemes for Linear and Hamilton–Jacobi
//! Equations* (SIAM 2014), ch. 8; G. Barles, P. E. Souganidis, Asymptotic Anal. 4
//! (1991) 271–283.

use rayon::prelude::*;

use crate::grid::{Axis, Grid};
use crate::model::VelDiffusion;

/// A system with a finite set of admissible controls, as the step sees it.
pub trait ControlledSystem: Sync {
    /// The admissible control values.
    fn values(&self) -> &[f64];
    /// Velocity drift `a(x, u)` for control `values()[iu]` (rad/s²).
    fn accel(&self, iu: usize, x: [f64; 4]) -> [f64; 2];
    /// Velocity diffusion block `D(x, u)` (rad²/s³).
    fn diffusion(&self, iu: usize, x: [f64; 4]) -> VelDiffusion;
    /// Running cost per unit time at `x` under control `iu`.
    fn running_cost(&self, iu: usize, x: [f64; 4]) -> f64;
}

/// Where an interpolation node sits: a cell, or a face of leaving.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Node {
    Cell(usize),
    /// The knee window's upper face when it is the barrier.
    Barrier,
    /// Any other face of an angle window.
    Exit,
    /// The band's lower edge in the "not yet reached" mode: the value there is the
    /// other mode's.
    Switch,
}

/// Per control and cell: the drift, the Cholesky factor `(l11, l21, l22)` of `2 D` and
/// the running cost.
#[derive(Debug, Clone, Copy, Default)]
struct Coef {
    a: [f64; 2],
    /// The drift at the midpoint of the deterministic step (second order).
    a_mid: [f64; 2],
    l: [f64; 3],
    cost: f64,
}

/// The step of a [`ControlledSystem`] on a grid with step `dt`.
pub struct SemiLagrangian {
    pub grid: Grid,
    pub values: Vec<f64>,
    pub dt: f64,
    /// Whether the knee window's upper face is the barrier.
    pub knee_barrier: bool,
    coef: Vec<Vec<Coef>>,
    /// The state at each cell's centre ([`state`]), formed once: a step asks for it per
    /// cell and control, and the multi-index costs three integer divisions.
    centres: Vec<[f64; 4]>,
}

/// At most 2 nodes per axis, 4 axes: 16 per foot point.
pub type Nodes = Vec<(Node, f64)>;

impl SemiLagrangian {
    pub fn new(sys: &dyn ControlledSystem, grid: &Grid, dt: f64, knee_barrier: bool) -> Self {
        let g = grid;
        let centres: Vec<[f64; 4]> = (0..g.cells())
            .into_par_iter()
            .map(|c| state(g, c))
            .collect();
        let coef = (0..sys.values().len())
            .map(|iu| {
                let mut co: Vec<Coef> = (0..g.cells())
                    .into_par_iter()
                    .map(|c| {
                        let x = centres[c];
                        let d = sys.diffusion(iu, x);
                        let l11 = (2.0 * d.d33).max(0.0).sqrt();
                        let l21 = if l11 > 0.0 { 2.0 * d.d34 / l11 } else { 0.0 };
                        let l22 = (2.0 * d.d44 - l21 * l21).max(0.0).sqrt();
                        let a = sys.accel(iu, x);
                        Coef {
                            a,
                            a_mid: a,
                            l: [l11, l21, l22],
                            cost: sys.running_cost(iu, x),
                        }
                    })
                    .collect();
                // The drift at the step's midpoint, a + (dt / 2) (f . grad) a, with the
                // gradient by central differences on the grid (one-sided at the edges).
                let mid: Vec<[f64; 2]> = (0..g.cells())
                    .into_par_iter()
                    .map(|c| {
                        let m = multi_index(g, c);
                        let x = centres[c];
                        let f = [x[2], x[3], co[c].a[0], co[c].a[1]];
                        let mut out = co[c].a;
                        for ax in 0..4 {
                            let n = g.n[ax];
                            if n < 2 || f[ax] == 0.0 {
                                continue;
                            }
                            let at = |i: usize| {
                                let mut mm = m;
                                mm[ax] = i;
                                co[g.index(mm)].a
                            };
                            let periodic = ax < 2 && g.periodic[ax];
                            let (lo, hi, span) = if periodic {
                                ((m[ax] + n - 1) % n, (m[ax] + 1) % n, 2.0)
                            } else if m[ax] == 0 {
                                (0, 1, 1.0)
                            } else if m[ax] == n - 1 {
                                (n - 2, n - 1, 1.0)
                            } else {
                                (m[ax] - 1, m[ax] + 1, 2.0)
                            };
                            let (al, ah) = (at(lo), at(hi));
                            for k in 0..2 {
                                out[k] += 0.5 * dt * f[ax] * (ah[k] - al[k]) / (span * g.d[ax]);
                            }
                        }
                        out
                    })
                    .collect();
                for (c, m) in co.iter_mut().zip(mid) {
                    c.a_mid = m;
                }
                co
            })
            .collect();
        SemiLagrangian {
            grid: grid.clone(),
            values: sys.values().to_vec(),
            dt,
            knee_barrier,
            coef,
            centres,
        }
    }

    /// The running cost of control `iu` at cell `x` (per unit time).
    #[inline]
    pub fn cost(&self, iu: usize, x: usize) -> f64 {
        self.coef[iu][x].cost
    }

    /// The foot points of cell `c` under control `iu` (the first `count` of the array),
    /// each with weight `1 / count`.
    pub fn feet(&self, iu: usize, c: usize) -> ([[f64; 4]; 4], usize) {
        let g = &self.grid;
        let x = self.centres[c];
        let k = &self.coef[iu][c];
        let dt = self.dt;
        let (two_h, two_k) = (g.n[2] > 1, g.n[3] > 1);
        let mut base = x;
        for a in 0..2 {
            if g.n[a] > 1 {
                base[a] = x[a] + (x[2 + a] + 0.5 * k.a[a] * dt) * dt;
            }
            if g.n[2 + a] > 1 {
                base[2 + a] = x[2 + a] + k.a_mid[a] * dt;
            }
        }
        let (cols, nc): ([[f64; 2]; 2], usize) = match (two_h, two_k) {
            (true, true) => ([[k.l[0], k.l[1]], [0.0, k.l[2]]], 2),
            (true, false) => ([[k.l[0], 0.0], [0.0; 2]], 1),
            (false, true) => (
                [[0.0, (k.l[1] * k.l[1] + k.l[2] * k.l[2]).sqrt()], [0.0; 2]],
                1,
            ),
            (false, false) => ([[0.0; 2]; 2], 0),
        };
        let mut out = [base; 4];
        if nc == 0 {
            return (out, 1);
        }
        let s = (nc as f64 * dt).sqrt();
        let mut m = 0;
        for col in cols.iter().take(nc) {
            for sign in [1.0, -1.0] {
                // The noise moves the angles too, by dt / 2 times its velocity shift
                // (the covariance of theta and omega over the step is D dt^2).
                let y = &mut out[m];
                for a in 0..2 {
                    y[2 + a] += sign * s * col[a];
                    if g.n[a] > 1 {
                        y[a] += 0.5 * dt * sign * s * col[a];
                    }
                }
                m += 1;
            }
        }
        (out, m)
    }

    /// The interpolation nodes and weights of the point `y` (appended to `out`). With
    /// `switch = Some(k)` (the "band not yet reached" mode) the knee window ends at the
    /// lower face of knee cell `k`, and that face is a [`Node::Switch`].
    ///
    /// A window face is a node only for a point moving out through it (its velocity along
    /// the axis pointing out) or beyond it; otherwise the value is held constant from the
    /// last centre to the face (nothing leaves by a face it moves away from).
    pub fn nodes(
        &self,
        y: [f64; 4],
        acc: [f64; 2],
        w0: f64,
        switch: Option<usize>,
        out: &mut Nodes,
    ) {
        self.visit(y, acc, w0, switch, &mut |n, w| out.push((n, w)));
    }

    /// As [`nodes`](Self::nodes), handing each node and weight to `f`.
    #[inline]
    pub fn visit(
        &self,
        y: [f64; 4],
        acc: [f64; 2],
        w0: f64,
        switch: Option<usize>,
        f: &mut impl FnMut(Node, f64),
    ) {
        let mut e = Entries::default();
        self.entries(y, self.coords(y), acc, switch, &mut e);
        e.visit(w0, f);
    }

    /// The position of `y` in cell units from the first centre, `(y - lo) / d - 0.5`,
    /// per axis. (The expectation forms those of its four foot points together, so that
    /// the divisions overlap instead of each holding up the branches on its axis.)
    #[inline(always)]
    fn coords(&self, y: [f64; 4]) -> [f64; 4] {
        let g = &self.grid;
        std::array::from_fn(|a| (y[a] - g.lo[a]) / g.d[a] - 0.5)
    }

    /// The per-axis interpolation entries (see [`nodes`](Self::nodes)) of the point `y`,
    /// whose [`coords`](Self::coords) are `at`, written into `e`. (In place: an `Entries`
    /// returned by value was copied out of the stack in wide loads that cannot take their
    /// data from the narrow stores just made, a stall of about a fifth of the
    /// expectation.)
    #[inline]
    fn entries(
        &self,
        y: [f64; 4],
        at: [f64; 4],
        acc: [f64; 2],
        switch: Option<usize>,
        e: &mut Entries,
    ) {
        let mut interior = true;
        for a in 0..4 {
            interior &= self.axis_entries(a, y, at, acc, switch, e);
        }
        e.interior = interior;
    }

    /// The entries of axis `a` alone (see [`entries`](Self::entries)), written into
    /// `e.ent[a]` and `e.cnt[a]`; whether they are two cells (`e.interior` is left as it
    /// is). Only the knee axis depends on `switch`.
    #[inline(always)]
    fn axis_entries(
        &self,
        a: usize,
        y: [f64; 4],
        at: [f64; 4],
        acc: [f64; 2],
        switch: Option<usize>,
        e: &mut Entries,
    ) -> bool {
        let g = &self.grid;
        let Entries { ent, cnt, .. } = e;
        ent[a] = [(CELL, 0, 1.0); 2];
        cnt[a] = 1;
        if g.n[a] < 2 {
            return false;
        }
        // The axis's stride in the C-order cell index.
        let st = match a {
            0 => g.n[1] * g.n[2] * g.n[3],
            1 => g.n[2] * g.n[3],
            2 => g.n[3],
            _ => 1,
        };
        let n = if a == 1 {
            switch.unwrap_or(g.n[1])
        } else {
            g.n[a]
        };
        let s = at[a];
        // Linear weights between centres floor(s) and floor(s) + 1 (wrapped or
        // clamped indices).
        let mut pair = |s: f64, wrap: bool| {
            let i0 = s.floor();
            let f = s - i0;
            let i0 = i0 as isize;
            let (j0, j1) = if wrap {
                (
                    i0.rem_euclid(n as isize) as usize,
                    (i0 + 1).rem_euclid(n as isize) as usize,
                )
            } else {
                let last = n as isize - 1;
                (i0.clamp(0, last) as usize, (i0 + 1).clamp(0, last) as usize)
            };
            ent[a] = [(CELL, j0 * st, 1.0 - f), (CELL, j1 * st, f)];
            cnt[a] = 2;
        };
        if a >= 2 {
            pair(s.clamp(0.0, (n - 1) as f64), false);
        } else if g.periodic[a] {
            pair(s, true);
        } else {
            let top: u8 = if a == 1 && switch.is_some() {
                SWITCH
            } else if a == 1 && self.knee_barrier {
                BARRIER
            } else {
                EXIT
            };
            let nf = n as f64;
            let w = y[2 + a];
            if s >= nf - 0.5 {
                ent[a][0] = (top, 0, 1.0);
            } else if s <= -0.5 {
                ent[a][0] = (EXIT, 0, 1.0);
            } else if s > nf - 1.0 {
                // Between the last centre and the face: the face's value if the
                // motion carries the point through it (rise w^2 / 2|acc| under the
                // braking acceleration), else the last centre's.
                let gap = (nf - 0.5 - s) * g.d[a];
                ent[a][0] = if w > 0.0 && (acc[a] >= 0.0 || w * w >= 2.0 * -acc[a] * gap) {
                    (top, 0, 1.0)
                } else {
                    (CELL, (n - 1) * st, 1.0)
                };
            } else if s < 0.0 {
                let gap = (s + 0.5) * g.d[a];
                ent[a][0] = if w < 0.0 && (acc[a] <= 0.0 || w * w >= 2.0 * acc[a] * gap) {
                    (EXIT, 0, 1.0)
                } else {
                    (CELL, 0, 1.0)
                };
            } else {
                pair(s, false);
            }
        }
        // Two entries come only from `pair`, and are cells.
        cnt[a] == 2
    }

    /// The nodes of one step from cell `c` under control `iu` (weights sum to 1). With
    /// `switch = Some(k)` (see [`nodes`](Self::nodes)), each [`Node::Switch`] weight is
    /// resolved at once into the other mode's nodes of the same foot point, its knee
    /// angle raised to the switching face; those go to `other`.
    pub fn step_nodes(
        &self,
        iu: usize,
        c: usize,
        switch: Option<usize>,
        out: &mut Nodes,
        other: &mut Nodes,
    ) {
        out.clear();
        other.clear();
        let (feet, nf) = self.feet(iu, c);
        let w0 = 1.0 / nf as f64;
        let acc = self.coef[iu][c].a_mid;
        for &y in feet.iter().take(nf) {
            let start = out.len();
            self.nodes(y, acc, w0, switch, out);
            if let Some(k) = switch {
                let face = self.grid.lo[1] + k as f64 * self.grid.d[1];
                let ws: f64 = out[start..]
                    .iter()
                    .filter(|n| n.0 == Node::Switch)
                    .map(|n| n.1)
                    .sum();
                if ws > 0.0 {
                    out.retain(|n| n.0 != Node::Switch);
                    let mut z = y;
                    z[1] = z[1].max(face);
                    self.nodes(z, acc, ws, None, other);
                }
            }
        }
    }

    /// `(S_u V)(c)` with the barrier worth `vb` and every other exit `ve`; with a switch
    /// (see [`step_nodes`](Self::step_nodes)), the nodes beyond it read `v_other` (the
    /// "band reached" mode: barrier and exits 1).
    pub fn expect(
        &self,
        iu: usize,
        c: usize,
        v: &[f64],
        (vb, ve): (f64, f64),
        switch: Option<(usize, &[f64])>,
    ) -> f64 {
        let (feet, nf) = self.feet(iu, c);
        let w0 = 1.0 / nf as f64;
        let acc = self.coef[iu][c].a_mid;
        let mut s = 0.0;
        let mut e = Entries::default();
        let at: [[f64; 4]; 4] = std::array::from_fn(|k| self.coords(feet[k]));
        for (&y, &at) in feet.iter().zip(&at).take(nf) {
            self.entries(y, at, acc, switch.map(|x| x.0), &mut e);
            s = self.add_point(s, &e, y, acc, w0, v, (vb, ve), switch);
        }
        s
    }

    /// The two modes of the band over the swing at once: `[expect(iu, c, v[0], ends[0],
    /// None), expect(iu, c, v[1], ends[1], Some((k_lo, v[0])))]`, bitwise. The modes
    /// share the foot points and the entries of every axis but the knee's, which are
    /// formed once.
    pub fn expect_modes(
        &self,
        iu: usize,
        c: usize,
        v: [&[f64]; 2],
        ends: [(f64, f64); 2],
        k_lo: usize,
    ) -> [f64; 2] {
        let (feet, nf) = self.feet(iu, c);
        let w0 = 1.0 / nf as f64;
        let acc = self.coef[iu][c].a_mid;
        let mut s = [0.0; 2];
        let mut e = Entries::default();
        let at: [[f64; 4]; 4] = std::array::from_fn(|k| self.coords(feet[k]));
        for (&y, &at) in feet.iter().zip(&at).take(nf) {
            let mut rest = true;
            for a in [0, 2, 3] {
                rest &= self.axis_entries(a, y, at, acc, None, &mut e);
            }
            e.interior = rest & self.axis_entries(1, y, at, acc, None, &mut e);
            s[0] = self.add_point(s[0], &e, y, acc, w0, v[0], ends[0], None);
            // Between two centres below the band's last one, the knee's entries are
            // the same in both windows (`axis_entries` takes `pair` there in both).
            if !(at[1] >= 0.0 && at[1] < k_lo as f64 - 1.0) {
                e.interior = rest & self.axis_entries(1, y, at, acc, Some(k_lo), &mut e);
            }
            s[1] = self.add_point(s[1], &e, y, acc, w0, v[1], ends[1], Some((k_lo, v[0])));
        }
        s
    }

    /// `s` plus the weighted values of one foot point `y` whose entries are `e` (see
    /// [`expect`](Self::expect)).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add_point(
        &self,
        mut s: f64,
        e: &Entries,
        y: [f64; 4],
        acc: [f64; 2],
        w0: f64,
        v: &[f64],
        (vb, ve): (f64, f64),
        switch: Option<(usize, &[f64])>,
    ) -> f64 {
        if e.interior {
            // The same products and sums as the visit below, without the nodes.
            return e.interior_sum(s, w0, v);
        }
        let mut ws = 0.0;
        e.visit(w0, &mut |n, w| match n {
            Node::Cell(i) => s += w * v[i],
            Node::Barrier => s += w * vb,
            Node::Exit => s += w * ve,
            Node::Switch => ws += w,
        });
        if ws > 0.0 {
            let (k, va) = switch.expect("switch nodes only with a switch");
            let mut z = y;
            z[1] = z[1].max(self.grid.lo[1] + k as f64 * self.grid.d[1]);
            self.visit(z, acc, ws, None, &mut |n, w| match n {
                Node::Cell(i) => s += w * va[i],
                _ => s += w,
            });
        }
        s
    }
}

// The ranks of an axis entry: a cell, or a face of leaving; a combination of entries is
// the node of its highest rank (a barrier or switch crossing decides over an exit).
const CELL: u8 = 0;
const EXIT: u8 = 1;
const BARRIER: u8 = 2;
const SWITCH: u8 = 3;

/// The interpolation entries of one point: per axis up to two `(rank, offset, weight)`,
/// `offset` the node's index along the axis times the axis's stride (the four offsets
/// of a combination add up to its cell), `cnt[a]` of them on axis `a`.
#[derive(Default)]
struct Entries {
    ent: [[(u8, usize, f64); 2]; 4],
    cnt: [usize; 4],
    /// Two entries on every axis, all cells (see [`interior_sum`](Self::interior_sum)).
    interior: bool,
}

impl Entries {
    /// The nodes and their weights, `w0` times the product of the axes' weights (taken
    /// in axis order), in the nest's order, zero weights left out.
    #[inline(always)]
    fn visit(&self, w0: f64, f: &mut impl FnMut(Node, f64)) {
        let (ent, cnt) = (&self.ent, &self.cnt);
        let node_of = |rank: u8, off: usize| match rank {
            CELL => Node::Cell(off),
            EXIT => Node::Exit,
            BARRIER => Node::Barrier,
            _ => Node::Switch,
        };
        for &(r0, o0, w0a) in &ent[0][..cnt[0]] {
            let wa = w0 * w0a;
            for &(r1, o1, w1) in &ent[1][..cnt[1]] {
                let wb = wa * w1;
                let (rb, ob) = (r0.max(r1), o0 + o1);
                for &(r2, o2, w2) in &ent[2][..cnt[2]] {
                    let wc = wb * w2;
                    let (rc, oc) = (rb.max(r2), ob + o2);
                    for &(r3, o3, w3) in &ent[3][..cnt[3]] {
                        let w = wc * w3;
                        if w != 0.0 {
                            f(node_of(rc.max(r3), oc + o3), w);
                        }
                    }
                }
            }
        }
    }

    /// `s` plus the sum of `w v[node]` over an interior point's 16
    /// nodes: the [`visit`](Self::visit) with `s += w * v[i]` at each node, the same
    /// products and the same additions in the same order, so the same bits; without
    /// the ranks, the node values and the call per node.
    #[inline(always)]
    fn interior_sum(&self, mut s: f64, w0: f64, v: &[f64]) -> f64 {
        let [e0, e1, e2, e3] = &self.ent;
        for &(_, o0, w0a) in e0 {
            let wa = w0 * w0a;
            for &(_, o1, w1) in e1 {
                let (wb, ob) = (wa * w1, o0 + o1);
                for &(_, o2, w2) in e2 {
                    let (wc, oc) = (wb * w2, ob + o2);
                    for &(_, o3, w3) in e3 {
                        let w = wc * w3;
                        if w != 0.0 {
                            s += w * v[oc + o3];
                        }
                    }
                }
            }
        }
        s
    }
}

/// The state at the centre of cell `c`.
pub fn state(g: &Grid, c: usize) -> [f64; 4] {
    let m = multi_index(g, c);
    [
        g.centre(Axis::ThetaH, m[0]),
        g.centre(Axis::ThetaK, m[1]),
        g.centre(Axis::OmegaH, m[2]),
        g.centre(Axis::OmegaK, m[3]),
    ]
}

/// The multi-index of cell `c`.
pub fn multi_index(g: &Grid, c: usize) -> [usize; 4] {
    let [_, nk, nwh, nwk] = g.n;
    [
        c / (nwk * nwh * nk),
        (c / (nwk * nwh)) % nk,
        (c / nwk) % nwh,
        c % nwk,
    ]
}
