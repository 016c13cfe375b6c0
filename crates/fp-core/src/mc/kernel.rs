//! The stepping kernel: the paths of one block, with the boundary treatment of the FP
//! domain (periodic angles wrapped, windows absorbing with the exit time kept, velocity
//! walls reflecting), counted into the block's histograms at the saved times. The one-step
//! maps live in [`super::scheme`]; this file owns the path loop, the boundaries and the
//! per-path functionals.
//!
//! **Exit-time correction** (`crossing`): between two steps the angle is a `C^1` path
//! (the noise enters the velocity), so a window edge or the knee maximum can be crossed
//! inside a step that ends back inside. With the correction on, each step's angle path
//! is taken as the cubic Hermite interpolant of its end values and end velocities — the
//! conditional mean path of the integrated Brownian motion given both ends, exact for a
//! constant acceleration — and its interior extrema are checked against the window edges
//! (an exit at the interpolant's first crossing) and enter the path maxima
//! (docs/method.md, "Monte Carlo").

use crate::error::{FpError, Result};
use crate::grid::{wrap_angle, Axis};
use crate::model::Model;
use crate::problem::Problem;

use super::histogram::BlockOut;
use super::scheme::{Noise, Step};
use super::streams::{normal_pair, path_rng};
use super::McScheme;

/// How a block is stepped.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stepping {
    pub(super) scheme: McScheme,
    /// Steps per solver step.
    pub(super) substeps: usize,
    /// Random draws of the fine step consumed per step: `1` normally, `c > 1` for the
    /// coupled coarse run of step control (its Brownian increments are the sums of `c`
    /// fine ones, so the two runs share their random numbers).
    pub(super) coarsen: usize,
    pub(super) crossing: bool,
    /// Keep each path's knee angle at every saved time (NaN once it has left).
    pub(super) record_knee: bool,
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

/// The cubic Hermite interpolant on one step, `p(s)` for `s` in `[0, 1]`, from the end
/// values `t0, t1` and the end slopes `m0 = h omega_0`, `m1 = h omega_1`.
///
/// `p(s) = (1 - s) t0 + s t1 + s (1 - s) [(1 - s)(m0 - d) - s (m1 - d)]`, `d = t1 - t0`, so
/// `p` stays within `slack = max(|m0 - d|, |m1 - d|) / 4` of the chord: steps whose ends
/// are farther than that from a level are decided without the cubic.
///
/// `p` is monotone on `[0, 1]` when both end slopes have the chord's sign and
/// `m0^2 + m1^2 <= 9 d^2` (Fritsch & Carlson, SIAM J. Numer. Anal. 17 (1980) 238–246):
/// then its extremes are its ends and it has no interior maximum to look for.
#[derive(Clone, Copy)]
struct Hermite {
    c: [f64; 4],
    lo: f64,
    hi: f64,
    monotone: bool,
}

impl Hermite {
    fn new(t0: f64, t1: f64, m0: f64, m1: f64) -> Self {
        let d = t1 - t0;
        let slack = 0.25 * (m0 - d).abs().max((m1 - d).abs());
        let same_sign = (d > 0.0 && m0 >= 0.0 && m1 >= 0.0) || (d < 0.0 && m0 <= 0.0 && m1 <= 0.0);
        Hermite {
            c: [t0, m0, 3.0 * d - 2.0 * m0 - m1, m0 + m1 - 2.0 * d],
            lo: t0.min(t1) - slack,
            hi: t0.max(t1) + slack,
            monotone: same_sign && m0 * m0 + m1 * m1 <= 9.0 * d * d,
        }
    }

    #[inline]
    fn at(&self, s: f64) -> f64 {
        let c = &self.c;
        c[0] + s * (c[1] + s * (c[2] + s * c[3]))
    }

    /// The interior stationary points in `(0, 1)` (at most two).
    fn stationary(&self) -> [Option<f64>; 2] {
        let (a, b, c) = (3.0 * self.c[3], 2.0 * self.c[2], self.c[1]);
        let inside = |s: f64| if s > 0.0 && s < 1.0 { Some(s) } else { None };
        if a.abs() < 1e-14 * (b.abs() + c.abs()) {
            if b == 0.0 {
                return [None, None];
            }
            return [inside(-c / b), None];
        }
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return [None, None];
        }
        // Numerically stable roots of a s^2 + b s + c.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let r1 = q / a;
        let r2 = if q != 0.0 { c / q } else { r1 };
        [inside(r1), inside(r2)]
    }

    /// The interior maximum above `floor` (value, s), if any.
    fn max_above(&self, floor: f64) -> Option<(f64, f64)> {
        if self.monotone || self.hi <= floor {
            return None;
        }
        let mut best: Option<(f64, f64)> = None;
        for s in self.stationary().into_iter().flatten() {
            let v = self.at(s);
            if v > best.map_or(floor, |b| b.0) {
                best = Some((v, s));
            }
        }
        best
    }

    /// The first `s` in `(0, 1]` where the interpolant leaves `[lo, hi)`, given `p(0)`
    /// inside and either an interior extremum or `p(1)` outside: bisection to 1e-6.
    fn first_exit(&self, lo: f64, hi: f64) -> Option<f64> {
        if self.lo >= lo && self.hi < hi {
            return None;
        }
        let out = |v: f64| v < lo || v >= hi;
        let mut first: Option<f64> = None;
        for s in self.stationary().into_iter().flatten() {
            if out(self.at(s)) && first.is_none_or(|f| s < f) {
                first = Some(s);
            }
        }
        if first.is_none() && out(self.at(1.0)) {
            first = Some(1.0);
        }
        let mut b = first?;
        let mut a = 0.0;
        for _ in 0..20 {
            let m = 0.5 * (a + b);
            if out(self.at(m)) {
                b = m;
            } else {
                a = m;
            }
        }
        Some(b)
    }
}

pub(super) fn run_block(
    problem: &Problem,
    closed: Option<&super::ClosedLoop>,
    range: std::ops::Range<usize>,
    seed: u64,
    how: Stepping,
) -> Result<BlockOut> {
    let grid = &problem.grid;
    let model: &dyn Model = &*problem.model;
    let schedule = problem.schedule();
    let n_steps = problem.n_steps;
    let n_frames = schedule.times().len();
    let mut out = BlockOut::new(grid, n_frames);
    let two = grid.n[1] > 1;
    let substeps = how.substeps;
    let dt = problem.dt / substeps as f64;
    let (wlo, whi) = (
        [grid.lo[2], grid.lo[3]],
        [grid.hi(Axis::OmegaH), grid.hi(Axis::OmegaK)],
    );
    let (alo, ahi) = (
        [grid.lo[0], grid.lo[1]],
        [grid.hi(Axis::ThetaH), grid.hi(Axis::ThetaK)],
    );
    let windowed = [!grid.periodic[0], two && !grid.periodic[1]];
    let inside_angle = |x: f64, a: usize| -> bool { !windowed[a] || (x >= alo[a] && x < ahi[a]) };
    let noise = Noise::new(problem.telegraph.map(|(tau, _)| tau), dt, how.coarsen);
    let stepper = Step {
        scheme: how.scheme,
        dt,
        two,
        varies: model.diffusion_varies_with_velocity(),
        periodic: [grid.periodic[0], grid.periodic[1]],
        // A closed loop switches models; each could have its own `D`.
        factor: match closed {
            None => Step::constant_factor(model),
            Some(_) => None,
        },
    };
    let knee = if two { 1 } else { 0 };
    let n_ang = if two { 2 } else { 1 };
    let needs_sign = stepper.needs_sign();
    for path in range {
        let mut rng = path_rng(seed, path);
        let mut x = [0.0f64; 4];
        let (z0, z1) = normal_pair(&mut rng);
        let (z2, z3) = normal_pair(&mut rng);
        let z = [z0, z1, z2, z3];
        let mut eta = noise.initial(&mut rng);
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
        let (mut kmax, mut tk) = (x[knee], 0.0);
        let (mut hmax, mut th) = (x[0], 0.0);
        let mut frame = 0;
        let record = |out: &mut BlockOut, frame: usize, x: &[f64; 4], alive: bool| {
            if alive {
                out.record(grid, frame, x);
            }
            if how.record_knee {
                out.func
                    .knee_frames
                    .push(if alive { x[knee] as f32 } else { f32::NAN });
            }
        };
        record(&mut out, frame, &x, alive);
        frame += 1;
        for k in 1..=n_steps {
            for sub in 0..substeps {
                let step = (k - 1) * substeps + sub + 1;
                if !alive {
                    continue;
                }
                let t0 = (step - 1) as f64 * dt;
                let m: &dyn Model = match closed {
                    None => model,
                    Some(c) => &*c.models[c.policy.valve_index(t0, &x, kmax)],
                };
                let draws = noise.draw(&mut rng, needs_sign);
                let x0 = x;
                let Some(x1) = stepper.advance(m, &x0, &mut eta, &noise, &draws) else {
                    return Err(FpError::NonFinitePath {
                        path,
                        t: step as f64 * dt,
                        state: x0,
                    });
                };
                x = x1;
                // Unwrapped angle ends of the step, for the crossing check.
                let ends = [x[0], x[1]];
                for a in 0..2 {
                    if grid.n[a] > 1 && grid.periodic[a] {
                        x[a] = wrap_angle(x[a]);
                    }
                    if grid.n[2 + a] > 1 {
                        x[2 + a] = reflect(x[2 + a], wlo[a], whi[a]);
                    }
                }
                let t = step as f64 * dt;
                if how.crossing {
                    let cubic =
                        |a: usize| Hermite::new(x0[a], ends[a], dt * x0[2 + a], dt * x[2 + a]);
                    // Each angle's interpolant once per step.
                    let c0 = cubic(0);
                    let cubics = [c0, if two { cubic(1) } else { c0 }];
                    let mut first: Option<f64> = None;
                    for a in 0..n_ang {
                        if windowed[a] {
                            if let Some(s) = cubics[a].first_exit(alo[a], ahi[a]) {
                                first = Some(first.map_or(s, |f: f64| f.min(s)));
                            }
                        }
                    }
                    if let Some(s) = first {
                        alive = false;
                        exit_time = t0 + s * dt;
                        continue;
                    }
                    if let Some((v, s)) = cubics[knee].max_above(kmax) {
                        kmax = v;
                        tk = t0 + s * dt;
                    }
                    if knee != 0 {
                        if let Some((v, s)) = cubics[0].max_above(hmax) {
                            hmax = v;
                            th = t0 + s * dt;
                        }
                    } else {
                        (hmax, th) = (kmax, tk);
                    }
                } else if !(inside_angle(x[0], 0) && (!two || inside_angle(x[1], 1))) {
                    alive = false;
                    exit_time = t;
                    continue;
                }
                if x[knee] > kmax {
                    kmax = x[knee];
                    tk = t;
                }
                if x[0] > hmax {
                    hmax = x[0];
                    th = t;
                }
            }
            if schedule.saves(k) {
                record(&mut out, frame, &x, alive);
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

#[cfg(test)]
mod tests {
    use super::Hermite;

    /// The interpolant of a parabola is the parabola: its interior maximum and the
    /// first crossing of a level below it are exact.
    #[test]
    fn hermite_of_a_parabola_is_exact() {
        // theta(t) = 0.3 t - 0.5 t^2 on [0, 0.5]: max 0.045 at t = 0.3.
        let (h, f, df) = (0.5, |t: f64| 0.3 * t - 0.5 * t * t, |t: f64| 0.3 - t);
        let c = Hermite::new(f(0.0), f(h), h * df(0.0), h * df(h));
        assert!(c.hi >= 0.045 && c.lo <= 0.0);
        let (v, s) = c.max_above(f64::NEG_INFINITY).unwrap();
        assert!(
            (v - 0.045).abs() < 1e-15 && (s * h - 0.3).abs() < 1e-12,
            "{v} {s}"
        );
        let s = c.first_exit(-1.0, 0.04).unwrap();
        let t = 0.3 - (0.045f64 - 0.04).sqrt() * 2f64.sqrt();
        assert!((s * h - t).abs() < 1e-6, "{} vs {t}", s * h);
        assert!(c.first_exit(-1.0, 0.05).is_none());
        assert!(!c.monotone);
    }

    /// The monotonicity test: a chord-aligned step is monotone (no interior maximum);
    /// slopes that overshoot (Fritsch–Carlson circle left) or change sign are not, and
    /// then the interior maximum is found.
    #[test]
    fn monotone_steps_have_no_interior_maximum() {
        let line = Hermite::new(0.0, 1.0, 1.0, 1.0);
        assert!(line.monotone && line.max_above(f64::NEG_INFINITY).is_none());
        let down = Hermite::new(1.0, 0.0, -2.0, -0.5);
        assert!(down.monotone);
        let over = Hermite::new(0.0, 1.0, 4.0, 0.0);
        assert!(!over.monotone);
        let (v, s) = over.max_above(1.0).unwrap();
        assert!(v > 1.0 && s > 0.0 && s < 1.0, "{v} {s}");
    }
}
