//! The backward Kolmogorov equation for the knee's first passage: the risk of every
//! initial state in one solve (docs/method.md, "Backward Kolmogorov risk").
//!
//! For a level `L` of the knee angle, `u(x, t) = P(theta_k reaches L before T | x at t)`
//! solves the backward equation `-du/dt = L^* u` with `u = 1` at the barrier, `u(T) = 0`,
//! where `L^*` is the adjoint of the Fokker–Planck generator. The risk of leaving the
//! safe band over the swing is `u_hi + (1 - u_lo)`: exceeding `hi`, or never reaching `lo`.
//!
//! **Discretization: the discrete adjoint.** The forward scheme is linear, split in three
//! stages per sub-step `h` (the barrier is the upper edge of the knee window cut at `L`,
//! [`crate::first_passage::barrier_problem`]):
//!
//! ```text
//! q = H p_n  (Lax–Wendroff along theta_h),   P_hit += h f^T q,
//! p_{n+1} = (I + h L_v) K q  (Lax–Wendroff along theta_k, then the velocity generator),
//! ```
//!
//! with `L_v` the Chang–Cooper and cross-term part of the generator of
//! [`mod@crate::spectral::assemble`] and `f` the outflow rate through the barrier face
//! (`omega_k / d theta_k` on the last knee row where `omega_k > 0`; window edges use the
//! upwind outflow flux). Its exact adjoint is
//!
//! ```text
//! u_N = 0,   u_n = H^T (K^T (I + h L_v)^T u_{n+1} + h f),
//! ```
//!
//! so `<u_0, p_0> = P_hit` for every initial density, to round-off. Stability: angle
//! Courant numbers `|omega| h / d theta <= 0.9` and `h <= 1 / max_c |L_v,cc|`. Order two in
//! the angles away from the window edges, Chang–Cooper's in the velocities (two where the
//! cell Péclet number is small), one in time (Lie splitting). Lax–Wendroff is not
//! positive: `u` can overshoot `[0, 1]` by a little where it is steep on the grid (the
//! report gives its range). Reference: Gardiner, *Stochastic Methods* (4th ed., 2009),
//! §5.4; P. D. Lax and B. Wendroff, Comm. Pure Appl. Math. 13 (1960) 217–237; for the
//! discrete adjoint, M. B. Giles and N. A. Pierce, Flow Turbul. Combust. 65 (2000)
//! 393–415.

use rayon::prelude::*;
use serde::Serialize;

use crate::error::Result;
use crate::first_passage::barrier_problem;
use crate::grid::{Axis, Grid};
use crate::problem::Problem;
use crate::spectral::{assemble_velocity, Generator, Transposed};

/// The linear barrier scheme of one level: the angle steps, the velocity generator on
/// the cut grid, the barrier outflow rates and the sub-step.
pub struct BarrierScheme {
    pub grid: Grid,
    /// One Lax–Wendroff step along `theta_h` (`None` on a one-cell axis) and along
    /// `theta_k`, as matrices.
    pub angle_h: Option<Generator>,
    pub angle_k: Generator,
    /// The velocity part `L_v` of the generator (Chang–Cooper and the cross term).
    pub velocity: Generator,
    /// Outflow rate through the barrier face per cell (1/s), C order.
    pub outflow: Vec<f64>,
    /// Sub-step `h` and their number `N` (`N h = t_end`).
    pub h: f64,
    pub steps: usize,
}

/// Largest Courant number of the Lax–Wendroff angle steps.
const ANGLE_COURANT: f64 = 0.9;

/// One Lax–Wendroff step of `p_t + u p_theta = 0` along angle axis `a` (`u` the matching
/// velocity at the cell centre) as the matrix `I - (h / d)(F_{j+1/2} - F_{j-1/2})`, with
/// `F = u (p_j + p_{j+1}) / 2 - u c (p_{j+1} - p_j) / 2`, `c = u h / d`, at interior (and
/// periodic) faces, and the upwind outflow flux with no inflow at window edges.
fn lax_wendroff(g: &Grid, a: usize, h: f64) -> Generator {
    let [nh, nk, nwh, nwk] = g.n;
    let na = g.n[a];
    let lam = h / g.d[a];
    let mut t: Vec<(usize, usize, f64)> = Vec::with_capacity(g.cells() * 5);
    for c in 0..g.cells() {
        t.push((c, c, 1.0));
    }
    let cell = |ih: usize, ik: usize, i: usize, j: usize, x: usize| {
        if a == 0 {
            g.index([x, ik, i, j])
        } else {
            g.index([ih, x, i, j])
        }
    };
    let (n_other, faces) = (if a == 0 { nk } else { nh }, na + 1);
    for o in 0..n_other {
        let (ih, ik) = if a == 0 { (0, o) } else { (o, 0) };
        for i in 0..nwh {
            for j in 0..nwk {
                let u = if a == 0 {
                    g.centre(Axis::OmegaH, i)
                } else {
                    g.centre(Axis::OmegaK, j)
                };
                let c = u * lam;
                for f in 0..faces {
                    // Face f between cells f - 1 (left) and f (right).
                    let (left, right, al, ar) = if g.periodic[a] {
                        if f == na {
                            continue; // the same face as f = 0
                        }
                        let l = (f + na - 1) % na;
                        (Some(l), Some(f), 0.5 * u * (1.0 + c), 0.5 * u * (1.0 - c))
                    } else if f == 0 {
                        (None, Some(0), 0.0, u.min(0.0))
                    } else if f == na {
                        (Some(na - 1), None, u.max(0.0), 0.0)
                    } else {
                        (
                            Some(f - 1),
                            Some(f),
                            0.5 * u * (1.0 + c),
                            0.5 * u * (1.0 - c),
                        )
                    };
                    // F = al p_left + ar p_right leaves `left`, enters `right`.
                    for (src, w) in [(left, al), (right, ar)] {
                        let Some(sx) = src else { continue };
                        if w == 0.0 {
                            continue;
                        }
                        let sc = cell(ih, ik, i, j, sx);
                        if let Some(l) = left {
                            t.push((cell(ih, ik, i, j, l), sc, -lam * w));
                        }
                        if let Some(r) = right {
                            t.push((cell(ih, ik, i, j, r), sc, lam * w));
                        }
                    }
                }
            }
        }
    }
    Generator::from_triplets(g.cells(), t)
}

impl BarrierScheme {
    /// The scheme of `problem` with a barrier at knee angle `level` (rad), on the
    /// problem's grid with its knee axis cut at `level`.
    pub fn new(problem: &Problem, level: f64) -> Result<Self> {
        let mut bp = barrier_problem(problem, level)?;
        bp.frame = None;
        let g = bp.grid.clone();
        let velocity = assemble_velocity(&bp);
        let max_diag = (0..velocity.n)
            .into_par_iter()
            .map(|c| {
                (velocity.col_ptr[c]..velocity.col_ptr[c + 1])
                    .filter(|&k| velocity.row_idx[k] == c)
                    .map(|k| -velocity.val[k])
                    .sum::<f64>()
            })
            .reduce(|| 0.0, f64::max);
        let speed = |a: usize| {
            let ax = if a == 0 { Axis::OmegaH } else { Axis::OmegaK };
            let lo = g.lo[ax as usize];
            lo.abs()
                .max((lo + g.n[ax as usize] as f64 * g.d[ax as usize]).abs())
        };
        let mut rate = max_diag;
        for a in 0..2 {
            if g.n[a] > 1 {
                rate = rate.max(speed(a) / (ANGLE_COURANT * g.d[a]));
            }
        }
        let t_end = problem.n_steps as f64 * problem.dt;
        let steps = ((t_end * rate).ceil() as usize).max(problem.n_steps).max(1);
        let h = t_end / steps as f64;
        let [nh, nk, nwh, nwk] = g.n;
        let mut outflow = vec![0.0; g.cells()];
        for ih in 0..nh {
            for i in 0..nwh {
                for j in 0..nwk {
                    let w = g.centre(Axis::OmegaK, j);
                    if w > 0.0 {
                        outflow[g.index([ih, nk - 1, i, j])] = w / g.d[1];
                    }
                }
            }
        }
        Ok(BarrierScheme {
            angle_h: (nh > 1).then(|| lax_wendroff(&g, 0, h)),
            angle_k: lax_wendroff(&g, 1, h),
            grid: g,
            velocity,
            outflow,
            h,
            steps,
        })
    }

    /// The backward solution `u_0`: the probability, from each cell at `t = 0`, that the
    /// knee reaches the barrier by `t_end` (C order). Per step, the transposes of the
    /// forward stages in reverse order: `u <- H^T (K^T (I + h L_v)^T u + h f)`. The
    /// products use the stages stored by their diagonals where they have few
    /// ([`Transposed`], bitwise the compressed-column products for the finite `u`),
    /// built once here.
    pub fn backward(&self) -> Vec<f64> {
        let n = self.grid.cells();
        let velocity = Transposed::of(&self.velocity);
        let angle_k = Transposed::of(&self.angle_k);
        let angle_h = self.angle_h.as_ref().map(Transposed::of);
        let mut u = vec![0.0; n];
        let mut w = vec![0.0; n];
        for _ in 0..self.steps {
            velocity.apply(&u, &mut w);
            w.par_iter_mut()
                .zip(&u)
                .for_each(|(a, b)| *a = b + self.h * *a);
            angle_k.apply(&w, &mut u);
            u.par_iter_mut()
                .zip(&self.outflow)
                .for_each(|(a, f)| *a += self.h * f);
            if let Some(ah) = &angle_h {
                std::mem::swap(&mut u, &mut w);
                ah.apply(&w, &mut u);
            }
        }
        u
    }

    /// The forward scheme from the density `p0` (cell values, `sum p0 dV` its mass),
    /// `p <- (I + h L_v) K H p`, tallying the barrier flux of each `theta_k` step:
    /// `P_hit = sum_n h f^T (H p_n) dV`, the quantity `<u_0, p_0 dV>` equals.
    pub fn forward(&self, p0: &[f64]) -> f64 {
        let dv = self.grid.dv();
        let mut p = p0.to_vec();
        let mut q = vec![0.0; p.len()];
        let mut hit = 0.0;
        for _ in 0..self.steps {
            if let Some(ah) = &self.angle_h {
                ah.matvec(&p, &mut q);
                std::mem::swap(&mut p, &mut q);
            }
            hit += self.h * dv * dot(&self.outflow, &p);
            self.angle_k.matvec(&p, &mut q);
            self.velocity.matvec(&q, &mut p);
            for (a, b) in p.iter_mut().zip(&q) {
                *a = b + self.h * *a;
            }
        }
        hit
    }
}

/// `sum a_i b_i` in a fixed order.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The risk map of a problem with a limit state: `u_hi`, `u_lo` and the risk over the
/// swing on the problem's grid cut at the band's upper edge.
#[derive(Debug, Clone, Serialize)]
pub struct RiskReport {
    pub band_deg: [f64; 2],
    pub threshold: f64,
    /// `<risk, p_0>`: the over-the-swing probability of the config's initial Gaussian by
    /// this scheme on this grid.
    pub probability_outside: f64,
    pub p_above: f64,
    pub p_below: f64,
    pub steps: [usize; 2],
    pub substep_s: [f64; 2],
    pub cells: usize,
    /// Cells per initial standard deviation along each axis (below about 2, the map is
    /// too coarse for the probability of one toe-off state and ranks states only).
    pub cells_per_initial_std: [f64; 4],
    /// Range of the risk over the grid (Lax–Wendroff can overshoot `[0, 1]` slightly).
    pub risk_range: [f64; 2],
    pub wall_s: f64,
}

/// `u_hi`, `1 - u_lo` and their sum, all on the grid of the `hi` barrier (the `lo`
/// solution, on a shorter knee axis, is 1 beyond `lo`).
pub struct RiskMap {
    pub grid: Grid,
    pub u_above: Vec<f64>,
    pub u_below: Vec<f64>,
    pub risk: Vec<f64>,
    pub report: RiskReport,
}

/// The problem on the grid the risk is solved on: the lab domain with `cells` per axis,
/// by default the config's `grid.n` (on a moving frame, the frame's cell counts over
/// the lab domain).
pub fn risk_problem(problem: &Problem, cells: Option<[usize; 4]>) -> Problem {
    let mut p = problem.clone();
    p.grid = problem.solver_grid();
    if let Some(n) = cells {
        for a in 0..4 {
            if p.grid.n[a] > 1 {
                p.grid.d[a] *= p.grid.n[a] as f64 / n[a] as f64;
                p.grid.n[a] = n[a];
            }
        }
    }
    p.frame = None;
    p
}

/// Solve both backward problems of `problem`'s limit state on its grid (see
/// [`risk_problem`] for a moving frame's).
pub fn risk_map(problem: &Problem) -> Result<RiskMap> {
    let ls = problem.limit_state.ok_or_else(|| {
        crate::FpError::config(
            "analysis.limit_state",
            "missing",
            "a `[analysis.limit_state]` table (band_deg, threshold): the risk is that of leaving its band",
        )
    })?;
    let start = std::time::Instant::now();
    let (lo, hi) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
    // Both band edges on faces of one knee axis: the cell width nearest the problem's
    // that divides the band, the axis ending at `hi`.
    let mut base = problem.clone();
    {
        let g = &mut base.grid;
        let m = ((hi - lo) / g.d[1]).round().max(1.0);
        let d = (hi - lo) / m;
        let n = ((hi - g.lo[1]) / d - 1e-9).ceil() as usize;
        g.d[1] = d;
        g.n[1] = n;
        g.lo[1] = hi - n as f64 * d;
        g.periodic[1] = false;
    }
    let sh = BarrierScheme::new(&base, hi)?;
    let sl = BarrierScheme::new(&base, lo)?;
    let u_hi = sh.backward();
    let u_lo = sl.backward();
    let g = sh.grid.clone();
    let gl = &sl.grid;
    // Map the lo solution onto the hi grid: same cells up to the lo barrier (the lower
    // edges may differ by whole cells), 1 - u_lo = 0 beyond it (the band is reached).
    let [nh, nk, nwh, nwk] = g.n;
    let shift = ((gl.lo[1] - g.lo[1]) / g.d[1]).round() as isize;
    let mut below = vec![0.0; g.cells()];
    for ih in 0..nh {
        for ik in 0..nk {
            let jk = ik as isize - shift;
            if jk < 0 || jk >= gl.n[1] as isize {
                continue;
            }
            for i in 0..nwh {
                for j in 0..nwk {
                    below[g.index([ih, ik, i, j])] = 1.0 - u_lo[gl.index([ih, jk as usize, i, j])];
                }
            }
        }
    }
    let risk: Vec<f64> = u_hi.iter().zip(&below).map(|(a, b)| a + b).collect();
    let p0 = crate::solver::gaussian_density(&g, problem.initial_mean, problem.initial_std);
    let dv = g.dv();
    // The initial Gaussian's mass beyond `hi` has exceeded it already (and reached `lo`).
    let q0 = crate::first_passage::initial_tail(problem, hi);
    let p_above = q0 + (1.0 - q0) * dv * dot(&u_hi, &p0);
    let p_below = (1.0 - q0) * dv * dot(&below, &p0);
    Ok(RiskMap {
        report: RiskReport {
            band_deg: ls.band_deg,
            threshold: ls.threshold,
            probability_outside: p_above + p_below,
            p_above,
            p_below,
            steps: [sh.steps, sl.steps],
            substep_s: [sh.h, sl.h],
            cells: g.cells(),
            cells_per_initial_std: std::array::from_fn(|a| {
                if g.n[a] > 1 {
                    problem.initial_std[a] / g.d[a]
                } else {
                    0.0
                }
            }),
            risk_range: risk
                .iter()
                .fold([f64::MAX, f64::MIN], |r, &v| [r[0].min(v), r[1].max(v)]),
            wall_s: start.elapsed().as_secs_f64(),
        },
        grid: g,
        u_above: u_hi,
        u_below: below,
        risk,
    })
}
