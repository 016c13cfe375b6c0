//! Monte Carlo: an Euler–Maruyama ensemble of exactly the SDE the Fokker–Planck solver
//! takes (docs/method.md, "Exact answers"), as the independent check of the density and as
//! the source of path functionals (the maximum knee angle over the swing) that a density at
//! fixed times cannot give.
//!
//! **SDE.** `d theta = omega dt`, `d omega = a(x) dt + b(x) dW` with `b b^T = 2 D(x)`
//! (velocity block), the drift and diffusion evaluated by the same [`Model`] code the
//! solver uses. **Scheme.** Euler–Maruyama with the solver's `dt` (or `dt / substeps`,
//! [`monte_carlo_with`]):
//! `theta += omega dt`, `omega += a dt + L sqrt(dt) z`, `L` the Cholesky factor of `2 D`,
//! `z` standard normal by Marsaglia's polar method (weak order 1).
//!
//! **Boundaries, matching the FP domain.** Periodic angles are wrapped to `[-pi, pi)`; a
//! path that leaves an angle window is absorbed there (its exit time recorded), which is
//! what the window's outflow edge does to the density. Velocities are reflected at the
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

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{FpError, Result};
use crate::grid::{wrap_angle, Axis, Grid};
use crate::model::Model;
use crate::problem::Problem;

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
}

/// The ensemble's result.
#[derive(Debug, Clone)]
pub struct McResult {
    pub paths: usize,
    pub seed: u64,
    pub dt: f64,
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

    /// Histogram densities of frame `k` on the FP grid, normalized like the solver's
    /// marginals (they integrate to the fraction of paths still in the domain):
    /// `(p_theta, p_theta_h, p_theta_k, p_omega)`.
    pub fn marginals(&self, grid: &Grid, k: usize) -> [Vec<f64>; 4] {
        self.marginals_impl(grid, k)
    }

    /// 1-DOF: the joint `(theta, omega)` histogram density of frame `k` (C order).
    pub fn joint(&self, grid: &Grid, k: usize) -> Vec<f64> {
        let n = self.paths as f64;
        self.frames[k]
            .counts_joint
            .iter()
            .map(|&c| c as f64 / (n * grid.d[0] * grid.d[2]))
            .collect()
    }

    fn marginals_impl(&self, grid: &Grid, k: usize) -> [Vec<f64>; 4] {
        let f = &self.frames[k];
        let n = self.paths as f64;
        let [nh, nk, _, _] = grid.n;
        let (dth, dtk, dwh, dwk) = (grid.d[0], grid.d[1], grid.d[2], grid.d[3]);
        let p_theta: Vec<f64> = f
            .counts_theta
            .iter()
            .map(|&c| c as f64 / (n * dth * dtk))
            .collect();
        let mut p_h = vec![0.0; nh];
        let mut p_k = vec![0.0; nk];
        for a in 0..nh {
            for b in 0..nk {
                let c = f.counts_theta[a * nk + b] as f64;
                p_h[a] += c / (n * dth);
                p_k[b] += c / (n * dtk);
            }
        }
        let p_omega = f
            .counts_omega
            .iter()
            .map(|&c| c as f64 / (n * dwh * dwk))
            .collect();
        [p_theta, p_h, p_k, p_omega]
    }
}

/// Block partials, reduced in block order.
struct BlockOut {
    counts_theta: Vec<Vec<u64>>,
    counts_omega: Vec<Vec<u64>>,
    counts_joint: Vec<Vec<u64>>,
    alive: Vec<u64>,
    s1: Vec<[f64; 4]>,
    s2: Vec<[[f64; 4]; 4]>,
    func: PathFunctionals,
}

/// Standard normal pair by Marsaglia's polar method (no trigonometry): `(u, v)`
/// uniform on the square `(-1, 1)^2` from 53-bit draws, rejected outside the unit disc,
/// then `(u, v) sqrt(-2 ln s / s)`, `s = u^2 + v^2` (G. Marsaglia, T. A. Bray, SIAM Rev.
/// 6 (1964) 260–264).
#[inline]
fn normal_pair(rng: &mut ChaCha8Rng) -> (f64, f64) {
    const S: f64 = 2.0 / (1u64 << 53) as f64;
    loop {
        let u = (rng.next_u64() >> 11) as f64 * S - 1.0;
        let v = (rng.next_u64() >> 11) as f64 * S - 1.0;
        let s = u * u + v * v;
        if s < 1.0 && s > 0.0 {
            let f = (-2.0 * s.ln() / s).sqrt();
            return (u * f, v * f);
        }
    }
}

/// Reflect `w` into `[lo, hi]`.
#[inline]
fn reflect(mut w: f64, lo: f64, hi: f64) -> f64 {
    for _ in 0..8 {
        if w > hi {
            w = 2.0 * hi - w;
        } else if w < lo {
            w = 2.0 * lo - w;
        } else {
            return w;
        }
    }
    w.clamp(lo, hi)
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
    if paths == 0 {
        return Err(FpError::config("--paths", 0, "at least 1 path"));
    }
    if substeps == 0 {
        return Err(FpError::config(
            "--substeps",
            0,
            "at least 1 Euler-Maruyama step per solver step",
        ));
    }
    let run = || run_blocks(problem, paths, seed, substeps);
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
    }
    Ok(McResult {
        paths,
        seed,
        dt: problem.dt / substeps as f64,
        frames,
        functionals,
        wall_s,
        threads,
    })
}

fn run_blocks(
    problem: &Problem,
    paths: usize,
    seed: u64,
    substeps: usize,
) -> Vec<Result<BlockOut>> {
    let n_blocks = paths.div_ceil(BLOCK);
    (0..n_blocks)
        .into_par_iter()
        .map(|b| {
            let lo = b * BLOCK;
            let hi = (lo + BLOCK).min(paths);
            run_block(problem, lo..hi, seed, substeps)
        })
        .collect()
}

fn run_block(
    problem: &Problem,
    range: std::ops::Range<usize>,
    seed: u64,
    substeps: usize,
) -> Result<BlockOut> {
    let grid = &problem.grid;
    let model: &dyn Model = &*problem.model;
    let schedule = problem.schedule();
    let n_steps = problem.n_steps;
    let n_frames = schedule.times().len();
    let [nh, nk, nwh, nwk] = grid.n;
    let mut out = BlockOut {
        counts_theta: vec![vec![0; nh * nk]; n_frames],
        counts_omega: vec![vec![0; nwh * nwk]; n_frames],
        counts_joint: vec![vec![0; if nk == 1 { nh * nwh } else { 0 }]; n_frames],
        alive: vec![0; n_frames],
        s1: vec![[0.0; 4]; n_frames],
        s2: vec![[[0.0; 4]; 4]; n_frames],
        func: PathFunctionals::default(),
    };
    let two = grid.n[1] > 1;
    let dt = problem.dt / substeps as f64;
    let sq = dt.sqrt();
    let (wlo, whi) = (
        [grid.lo[2], grid.lo[3]],
        [grid.hi(Axis::OmegaH), grid.hi(Axis::OmegaK)],
    );
    let bin = |x: f64, a: usize| -> usize {
        (((x - grid.lo[a]) / grid.d[a]).floor().max(0.0) as usize).min(grid.n[a] - 1)
    };
    let inside_angle = |x: f64, a: usize| -> bool {
        grid.periodic[a]
            || (x >= grid.lo[a] && x < grid.hi(if a == 0 { Axis::ThetaH } else { Axis::ThetaK }))
    };
    for path in range {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(path as u64);
        let mut x = [0.0f64; 4];
        let (z0, z1) = normal_pair(&mut rng);
        let (z2, z3) = normal_pair(&mut rng);
        let z = [z0, z1, z2, z3];
        for a in 0..4 {
            if grid.n[a] > 1 {
                x[a] = problem.initial_mean[a] + problem.initial_std[a] * z[a];
            }
        }
        for a in 0..2 {
            if grid.n[a] > 1 && grid.periodic[a] {
                x[a] = wrap_angle(x[a]);
            }
        }
        for a in 0..2 {
            if grid.n[2 + a] > 1 {
                x[2 + a] = reflect(x[2 + a], wlo[a], whi[a]);
            }
        }
        let mut alive = inside_angle(x[0], 0) && (!two || inside_angle(x[1], 1));
        let mut exit_time = if alive { f64::NAN } else { 0.0 };
        let knee = if two { 1 } else { 0 };
        let (mut kmax, mut tk) = (x[knee], 0.0);
        let (mut hmax, mut th) = (x[0], 0.0);
        let mut frame = 0;
        let record = |out: &mut BlockOut, frame: usize, x: &[f64; 4]| {
            out.counts_theta[frame][bin(x[0], 0) * nk + bin(x[1], 1)] += 1;
            out.counts_omega[frame][bin(x[2], 2) * nwk + bin(x[3], 3)] += 1;
            if nk == 1 {
                out.counts_joint[frame][bin(x[0], 0) * nwh + bin(x[2], 2)] += 1;
            }
            out.alive[frame] += 1;
            for i in 0..4 {
                out.s1[frame][i] += x[i];
                for j in 0..4 {
                    out.s2[frame][i][j] += x[i] * x[j];
                }
            }
        };
        if alive {
            record(&mut out, frame, &x);
        }
        frame += 1;
        for k in 1..=n_steps {
            for sub in 0..substeps {
                let step = (k - 1) * substeps + sub + 1;
                if alive {
                    let a = model.accel(x);
                    let d = model.diffusion(x);
                    if !(a[0].is_finite() && a[1].is_finite()) {
                        return Err(FpError::NonFinitePath {
                            path,
                            t: step as f64 * dt,
                            state: x,
                        });
                    }
                    // Cholesky factor of 2 D (velocity block).
                    let l11 = (2.0 * d.d33).max(0.0).sqrt();
                    let l21 = if l11 > 0.0 { 2.0 * d.d34 / l11 } else { 0.0 };
                    let l22 = (2.0 * d.d44 - l21 * l21).max(0.0).sqrt();
                    let (n1, n2) = normal_pair(&mut rng);
                    let w = [x[2], x[3]];
                    x[0] += w[0] * dt;
                    x[2] += a[0] * dt + sq * l11 * n1;
                    if two {
                        x[1] += w[1] * dt;
                        x[3] += a[1] * dt + sq * (l21 * n1 + l22 * n2);
                    }
                    for a in 0..2 {
                        if grid.n[a] > 1 && grid.periodic[a] {
                            x[a] = wrap_angle(x[a]);
                        }
                        if grid.n[2 + a] > 1 {
                            x[2 + a] = reflect(x[2 + a], wlo[a], whi[a]);
                        }
                    }
                    let t = step as f64 * dt;
                    if !(inside_angle(x[0], 0) && (!two || inside_angle(x[1], 1))) {
                        alive = false;
                        exit_time = t;
                    } else {
                        if x[knee] > kmax {
                            kmax = x[knee];
                            tk = t;
                        }
                        if x[0] > hmax {
                            hmax = x[0];
                            th = t;
                        }
                    }
                }
            }
            if schedule.saves(k) {
                if alive {
                    record(&mut out, frame, &x);
                }
                frame += 1;
            }
        }
        out.func.theta_k_max.push(kmax);
        out.func.t_theta_k_max.push(tk);
        out.func.theta_h_max.push(hmax);
        out.func.t_theta_h_max.push(th);
        out.func.exit_time.push(exit_time);
    }
    Ok(out)
}

/// Distribution of the per-path maximum knee angle and the probability that it leaves
/// the safe band (paper Fig. 8).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MaxKneeResult {
    /// Quantiles of `max_t theta_k` over paths (deg).
    pub p05_deg: f64,
    pub p50_deg: f64,
    pub p95_deg: f64,
    pub mean_deg: f64,
    pub band_deg: [f64; 2],
    /// `P(max_t theta_k outside band)`, with its binomial standard error.
    pub probability_outside: f64,
    pub standard_error: f64,
    pub threshold: f64,
    pub reached: bool,
}

impl MaxKneeResult {
    /// The verdict line over the whole swing ([`crate::problem::verdict_line`]).
    pub fn verdict(&self) -> String {
        crate::problem::verdict_line(
            self.reached,
            &format!(
                "max knee outside {}-{} deg",
                self.band_deg[0], self.band_deg[1]
            ),
            &format!(
                "{:.4} +- {:.4}",
                self.probability_outside, self.standard_error
            ),
            self.threshold,
        )
    }
}

/// `summary.json` of `fpgait mc` (the keys of the solver's summary where they apply).
#[derive(Debug, Clone, Serialize)]
pub struct McSummary {
    pub version: String,
    pub model: String,
    pub method: &'static str,
    pub paths: usize,
    pub seed: u64,
    pub dt: f64,
    pub times: Vec<f64>,
    pub moments: crate::run::Moments,
    pub quantiles: std::collections::BTreeMap<String, crate::run::Band>,
    /// Fraction of paths that have left an angle window by each saved time.
    pub exit_fraction: Vec<f64>,
    pub limit_state: Option<crate::run::LimitStateResult>,
    pub max_knee: Option<MaxKneeResult>,
    pub timing: McTiming,
    pub threads: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct McTiming {
    pub wall_s: f64,
    pub paths_per_s: f64,
    pub path_steps_per_s: f64,
}

/// Quantile of a sample (linear interpolation between order statistics).
pub fn sample_quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q * (sorted.len() - 1) as f64;
    let i = x.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + (x - i as f64) * (sorted[j] - sorted[i])
}

/// The summary of an ensemble: moments, histogram quantiles, the limit state from the
/// knee histogram at `t*` (the time of the largest knee median), and the maximum-knee
/// distribution.
pub fn summarize(problem: &Problem, r: &McResult) -> McSummary {
    use crate::grid::Dofs;
    use crate::observables::quantile;
    let grid = &problem.grid;
    let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
    let marg: Vec<[Vec<f64>; 4]> = (0..r.frames.len()).map(|k| r.marginals(grid, k)).collect();
    let band_of = |axis: usize| -> crate::run::Band {
        let (lo, d) = (grid.lo[axis], grid.d[axis]);
        let q = |qq: f64| {
            marg.iter()
                .map(|m| quantile(&m[1 + axis], lo, d, qq).to_degrees())
                .collect()
        };
        crate::run::Band {
            p05: q(0.05),
            p50: q(0.5),
            p95: q(0.95),
        }
    };
    let mut quantiles = std::collections::BTreeMap::new();
    match grid.dofs {
        Dofs::Two => {
            quantiles.insert("theta_h_deg".to_string(), band_of(0));
            quantiles.insert("theta_k_deg".to_string(), band_of(1));
        }
        Dofs::One => {
            quantiles.insert("theta_deg".to_string(), band_of(0));
        }
    }
    let exit_fraction: Vec<f64> = r
        .frames
        .iter()
        .map(|f| 1.0 - f.alive as f64 / r.paths as f64)
        .collect();
    let (limit_state, max_knee) = match (&problem.limit_state, grid.dofs) {
        (Some(ls), Dofs::Two) => {
            let mk: Vec<(Vec<f64>, f64, f64)> = marg
                .iter()
                .map(|m| (m[2].clone(), grid.lo[1], grid.d[1]))
                .collect();
            // Paths that left a window count as outside the band.
            let res =
                crate::run::limit_state(ls, &times, &mk, &exit_fraction, &quantiles["theta_k_deg"]);
            let mut s = r.functionals.theta_k_max.clone();
            s.sort_by(f64::total_cmp);
            let (a, b) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
            let out = r
                .functionals
                .theta_k_max
                .iter()
                .zip(&r.functionals.exit_time)
                .filter(|(m, e)| **m < a || **m > b || !e.is_nan())
                .count() as f64
                / r.paths as f64;
            let mean = s.iter().sum::<f64>() / s.len() as f64;
            let mk = MaxKneeResult {
                p05_deg: sample_quantile(&s, 0.05).to_degrees(),
                p50_deg: sample_quantile(&s, 0.5).to_degrees(),
                p95_deg: sample_quantile(&s, 0.95).to_degrees(),
                mean_deg: mean.to_degrees(),
                band_deg: ls.band_deg,
                probability_outside: out,
                standard_error: (out * (1.0 - out) / r.paths as f64).sqrt(),
                threshold: ls.threshold,
                reached: out > ls.threshold,
            };
            (Some(res), Some(mk))
        }
        _ => (None, None),
    };
    McSummary {
        version: crate::VERSION.to_string(),
        model: problem.model.name().to_string(),
        method: "euler_maruyama",
        paths: r.paths,
        seed: r.seed,
        dt: r.dt,
        times,
        moments: crate::run::Moments {
            mean: r.frames.iter().map(|f| f.mean).collect(),
            cov: r.frames.iter().map(|f| f.cov).collect(),
        },
        quantiles,
        exit_fraction,
        limit_state,
        max_knee,
        timing: McTiming {
            wall_s: r.wall_s,
            paths_per_s: r.paths_per_s(),
            path_steps_per_s: r.paths_per_s()
                * (problem.n_steps as f64 * problem.dt / r.dt).round(),
        },
        threads: r.threads,
    }
}
