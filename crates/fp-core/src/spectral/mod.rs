//! Spectral analysis of the discrete Kolmogorov (Fokker–Planck) operator: stationary
//! invariant measure, leading eigenpairs, Weyl-law counting and the mode budget of a
//! reduced (tabular) model.
//!
//! Two routes:
//!
//! * **`lu`** — the generator `L` is assembled as a sparse matrix ([`assemble()`]); the
//!   stationary measure solves `L p = 0`, `sum p dV = 1` with one row of `L` replaced by
//!   the mass constraint (so the exactly singular `L` causes no failure), by faer's sparse
//!   LU; the eigenvalues nearest a shift `sigma` come from Krylov–Schur (faer
//!   `partial_eigen`) applied to `(L - sigma I)^-1` through the LU of `L - sigma I`
//!   (shift-invert: `lambda = sigma + 1/nu`).
//! * **`propagator`** — matrix-free: one step of the linear splitting scheme (upwind
//!   advection, Chang–Cooper, central cross term; [`propagator`]) is the operator
//!   `P ~ exp(dt L)`; its dominant eigenvector is the stationary measure (power
//!   iteration, two density vectors of memory) and its largest eigenvalues
//!   `mu = exp(lambda dt)` give `lambda = ln(mu) / dt` (Krylov–Schur on `P`).
//!
//! References: G. W. Stewart, SIAM J. Matrix Anal. Appl. 23 (2001) 601–614
//! (Krylov–Schur); Y. Saad, *Numerical Methods for Large Eigenvalue Problems*, SIAM 2011,
//! §4 (shift-invert); H. Weyl, Math. Ann. 71 (1912) 441–479.

pub mod assemble;
pub mod diagonals;
pub mod eigen;
pub mod propagator;
pub mod weyl;

pub use assemble::{assemble, assemble_velocity, assemble_with, Generator, GeneratorScheme};
pub use diagonals::{Diagonals, Transposed};

use crate::grid::Axis;
use crate::problem::Problem;

/// The cell containing the rest state `x = 0` (or the nearest cell inside the grid): where
/// a stationary measure of a damped system is large, so pinning it there is well
/// conditioned.
pub fn rest_cell(problem: &Problem) -> usize {
    let g = &problem.grid;
    let cell = |a: Axis| -> usize {
        let i = a as usize;
        (((0.0 - g.lo[i]) / g.d[i]).floor().max(0.0) as usize).min(g.n[i] - 1)
    };
    g.index([
        cell(Axis::ThetaH),
        cell(Axis::ThetaK),
        cell(Axis::OmegaH),
        cell(Axis::OmegaK),
    ])
}

use std::time::Instant;

use serde::Serialize;

use crate::error::{FpError, Result};
use eigen::EigenPair;

/// Which route computes the spectrum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    Lu,
    Propagator,
}

/// What to compute.
#[derive(Debug, Clone)]
pub struct SpectrumOptions {
    /// `None`: `lu` when the factorization fits in memory, else `propagator`.
    pub route: Option<Route>,
    /// Number of eigenpairs wanted (besides the stationary measure).
    pub modes: usize,
    /// Shift of the shift-invert (1/s; real, > 0 keeps `L - sigma I` regular).
    pub shift: f64,
    /// Krylov–Schur tolerance.
    pub tol: f64,
    /// Mode-budget accuracy.
    pub epsilon: f64,
    /// Step of the propagator (default: the config's dt).
    pub propagator_dt: Option<f64>,
    /// Power-iteration limit of the propagator route's stationary measure.
    pub max_iter: usize,
    /// Propagator route: the time one Krylov–Schur application spans (s). Krylov–Schur
    /// runs on `P^m`, `m = max(1, round(krylov_span / dt))` steps of the propagator per
    /// application; see [`krylov_steps`].
    pub krylov_span: f64,
    /// Discretization of the assembled generator (route `lu`; the propagator's linear step
    /// is `upwind`).
    pub generator: GeneratorScheme,
}

/// Default number of eigenpairs (the command line, Python and [`SpectrumOptions::default`]).
pub const DEFAULT_MODES: usize = 20;
/// Default shift of the shift-invert (1/s).
pub const DEFAULT_SHIFT: f64 = 0.05;
/// Default mode-budget accuracy.
pub const DEFAULT_EPSILON: f64 = 1e-3;
/// Default time one Krylov–Schur application of the propagator route spans (s).
pub const DEFAULT_KRYLOV_SPAN: f64 = 0.1;

/// Propagator steps per Krylov–Schur application: `max(1, round(span / dt))`.
///
/// `P^m` has the eigenvectors of `P` and the eigenvalues `exp(m lambda dt)`: a short step
/// crowds the wanted eigenvalues of `P` near 1, and Krylov–Schur needs many Arnoldi
/// steps, each orthogonalizing against the whole basis; `P^m` spreads them `m` times
/// more, for `m` propagator steps per application (docs/method.md, "The Kolmogorov
/// operator and its spectrum"). The
/// eigenvalues are then taken from `P` itself (Rayleigh quotients of the eigenvectors), so
/// they keep the propagator's step, and the residuals are those of `P`. Two eigenvalues of
/// `P` whose `exp(m lambda dt)` coincide (equal decay rates and frequencies differing by a
/// multiple of `2 pi / (m dt)`, 63 rad/s at the default span) cannot be told apart by
/// `P^m`; their residuals show it.
pub fn krylov_steps(dt: f64, span: f64) -> usize {
    let m = (span / dt).round();
    if m.is_finite() && m >= 1.0 {
        m as usize
    } else {
        1
    }
}

impl Default for SpectrumOptions {
    fn default() -> Self {
        SpectrumOptions {
            route: None,
            modes: DEFAULT_MODES,
            shift: DEFAULT_SHIFT,
            tol: 1e-10,
            epsilon: DEFAULT_EPSILON,
            propagator_dt: None,
            max_iter: 200_000,
            krylov_span: DEFAULT_KRYLOV_SPAN,
            generator: GeneratorScheme::default(),
        }
    }
}

impl SpectrumOptions {
    /// The options a user asked for, checked: `route` is `None`/`"auto"`, `"lu"` or
    /// `"propagator"`, `generator` `None`, `"upwind"` or `"second_order"`, `modes >= 1`,
    /// `shift > 0`, `0 < epsilon < 1`, `propagator_dt` and `krylov_span` `None` or `> 0`
    /// (not with route `"lu"`). The message names the option as `{flag}name` (`flag = "--"`
    /// on the command line, `""` from Python; `propagator_dt` and `krylov_span` are spelt
    /// with `-` after `--`).
    #[allow(clippy::too_many_arguments)]
    pub fn from_user(
        modes: usize,
        route: Option<&str>,
        generator: Option<&str>,
        shift: f64,
        epsilon: f64,
        propagator_dt: Option<f64>,
        krylov_span: Option<f64>,
        flag: &str,
    ) -> std::result::Result<Self, String> {
        let name = |n: &str| {
            if flag == "--" {
                format!("--{}", n.replace('_', "-"))
            } else {
                n.to_string()
            }
        };
        for (key, value, what) in [
            (
                "propagator_dt",
                propagator_dt,
                "the step of the propagator route",
            ),
            (
                "krylov_span",
                krylov_span,
                "the time one Krylov-Schur application of the propagator route spans",
            ),
        ] {
            let Some(v) = value else { continue };
            let key = name(key);
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("`{key}` = {v}: expected a time > 0 (s)"));
            }
            if route == Some("lu") {
                return Err(format!("`{key}` is {what}; `{flag}route` is \"lu\""));
            }
        }
        let generator = match generator {
            None | Some("upwind") => GeneratorScheme::Upwind,
            Some("second_order") => GeneratorScheme::SecondOrder,
            Some(o) => {
                return Err(format!(
                    "`{flag}generator` = {o:?}: expected \"upwind\" or \"second_order\""
                ))
            }
        };
        if generator == GeneratorScheme::SecondOrder && route == Some("propagator") {
            return Err(format!(
                "`{flag}generator` = \"second_order\" needs `{flag}route` \"lu\" or \"auto\": \
                 the propagator is the upwind scheme's step"
            ));
        }
        let route = match route {
            None | Some("auto") => None,
            Some("lu") => Some(Route::Lu),
            Some("propagator") => Some(Route::Propagator),
            Some(o) => {
                return Err(format!(
                    "`{flag}route` = {o:?}: expected \"lu\", \"propagator\" or \"auto\""
                ))
            }
        };
        if modes == 0 {
            return Err(format!("`{flag}modes` = 0: expected at least 1 eigenpair"));
        }
        if !(shift.is_finite() && shift > 0.0) {
            return Err(format!(
                "`{flag}shift` = {shift}: expected a number > 0 (1/s)"
            ));
        }
        if !(epsilon > 0.0 && epsilon < 1.0) {
            return Err(format!(
                "`{flag}epsilon` = {epsilon}: expected a number in (0, 1)"
            ));
        }
        Ok(SpectrumOptions {
            route,
            generator,
            propagator_dt,
            krylov_span: krylov_span.unwrap_or(DEFAULT_KRYLOV_SPAN),
            modes,
            shift,
            epsilon,
            ..Default::default()
        })
    }
}

/// `spectrum.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SpectrumReport {
    pub version: String,
    pub model: String,
    pub route: Route,
    /// Discretization of the operator: the assembled generator's (`lu`), or `upwind` (the
    /// propagator's linear step).
    pub generator: GeneratorScheme,
    pub cells: usize,
    pub nnz: usize,
    /// `[[re, im], ...]` sorted by modulus (1/s).
    pub eigenvalues: Vec<[f64; 2]>,
    /// `||L v - lambda v|| / ||v||` per eigenvalue (`lu`), or the propagator's
    /// `||P v - mu v|| / ||v||` (`propagator`).
    pub residuals: Vec<f64>,
    pub requested: usize,
    pub converged: usize,
    pub shift: f64,
    /// `Re lambda_0 - max_{k>0} Re lambda_k` with `lambda_0` the leading (stationary, or on
    /// windows quasi-stationary) eigenvalue (1/s), and `1 / gap` (s).
    pub spectral_gap: f64,
    pub relaxation_time_s: f64,
    /// `|Im lambda| / (2 pi)` of the computed eigenvalues (Hz).
    pub oscillation_frequencies_hz: Vec<f64>,
    pub stationary: StationaryReport,
    pub weyl: weyl::WeylFit,
    pub mode_budget: weyl::ModeBudget,
    pub timing: SpectrumTiming,
    /// Propagator route: propagator steps per Krylov–Schur application ([`krylov_steps`]);
    /// `None` on the `lu` route.
    pub krylov_steps: Option<usize>,
    pub lu_memory_estimate_bytes: u64,
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StationaryReport {
    /// `lu`: `||L p||_inf / (max|L| ||p||_inf)`; `propagator`: the last power-iteration
    /// L1 change.
    pub residual: f64,
    /// `propagator`: power-iteration steps, started from the Krylov–Schur vector of the
    /// eigenvalue nearest 0 (so usually 1 or 2); 0 on the `lu` route.
    pub iterations: usize,
    /// `sum max(-p, 0) dV`: the central cross term is not monotone, so the discrete
    /// measure can dip below zero where the noise correlation is strong for the cells.
    pub negative_mass: f64,
    /// Mean and covariance of the stationary measure (angles as linear coordinates).
    pub mean: [f64; 4],
    pub cov: [[f64; 4]; 4],
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct SpectrumTiming {
    pub assemble_s: f64,
    pub stationary_s: f64,
    pub eigen_s: f64,
}

/// Everything [`analyze`] computes.
pub struct SpectrumResult {
    pub report: SpectrumReport,
    /// Stationary measure, C order (empty when the grid leaks mass through windows).
    pub stationary: Vec<f64>,
    pub pairs: Vec<EigenPair>,
}

/// Mean and covariance of a C-order density, by the solver's own reductions.
fn moments(g: &crate::grid::Grid, p: &[f64]) -> ([f64; 4], [[f64; 4]; 4]) {
    let blk = crate::layout::Blocking::new(g.n);
    let mut tiled = vec![0.0; p.len()];
    blk.to_blocked(p, &mut tiled);
    let o = crate::observables::Observables::compute(g, &blk, &tiled, 1.0);
    (o.mean, o.cov)
}

/// Run the spectral analysis of `problem` (see the module docs).
///
/// # Errors
/// [`FpError::GridTooLarge`] when the `lu` route is asked for a grid whose factorization
/// would not fit in memory (checked before anything large is allocated);
/// [`FpError::Spectral`] when a factorization fails.
pub fn analyze(problem: &Problem, opts: &SpectrumOptions) -> Result<SpectrumResult> {
    let g = &problem.grid;
    let n = g.cells();
    let dims = (0..4).filter(|&a| g.n[a] > 1).count();
    // nnz estimate before assembly: ~(1 + 2 angles x (1 upwind or 3 third-order
    // neighbours) + 4 velocity + 8 cross) per cell.
    let per_angle = match opts.generator {
        GeneratorScheme::Upwind => 1,
        GeneratorScheme::SecondOrder => 3,
    };
    let nnz_est = n * (1 + 2 * per_angle + 4 + if dims == 4 { 8 } else { 0 });
    let lu_mem = eigen::lu_memory_estimate(n, dims, nnz_est);
    let avail = crate::grid::available_memory_bytes();
    let route = match opts.route {
        Some(r) => r,
        None => {
            if avail.is_none_or(|a| lu_mem < a / 2) {
                Route::Lu
            } else {
                Route::Propagator
            }
        }
    };
    if route == Route::Lu {
        if let Some(a) = avail {
            if lu_mem > a {
                return Err(FpError::GridTooLarge {
                    cells: n,
                    bytes: lu_mem,
                    available: a,
                });
            }
        }
    }
    let periodic = (0..2).all(|a| g.n[a] < 2 || g.periodic[a]);
    let mut warnings = Vec::new();
    let mut timing = SpectrumTiming::default();
    let mut krylov_steps_used = None;
    let t0 = Instant::now();
    let (stationary, st_res, st_iter, pairs, converged, nnz) = match route {
        Route::Lu => {
            let l = assemble::assemble_with(problem, opts.generator);
            timing.assemble_s = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let (st, res) = if periodic {
                eigen::stationary_lu(&l, g.dv(), rest_cell(problem))?
            } else {
                warnings.push(
                    "angle windows leak mass: there is no stationary measure; the eigenvalue \
                     nearest 0 is the decay rate of the quasi-stationary distribution"
                        .into(),
                );
                (Vec::new(), f64::NAN)
            };
            timing.stationary_s = t1.elapsed().as_secs_f64();
            let t2 = Instant::now();
            let (pairs, conv) = eigen::eigen_shift_invert(&l, opts.modes, opts.shift, opts.tol)?;
            timing.eigen_s = t2.elapsed().as_secs_f64();
            (st, res, 0, pairs, conv, l.nnz())
        }
        Route::Propagator => {
            let dt = opts.propagator_dt.unwrap_or(problem.dt);
            let prop = propagator::Propagator::new(problem, dt);
            let gaussian =
                || crate::solver::gaussian_density(g, problem.initial_mean, problem.initial_std);
            let t2 = Instant::now();
            // A start vector with a part along every mode: the Gaussian is symmetric about
            // its mean and would leave out modes of the other parity, so it is modulated
            // by a deterministic irrational sequence.
            let v0: Vec<f64> = gaussian()
                .iter()
                .enumerate()
                .map(|(i, v)| v * (1.0 + 0.3 * ((i as f64) * 0.754877666).sin()))
                .collect();
            let m = krylov_steps(dt, opts.krylov_span);
            let power = propagator::PropagatorPower { prop: &prop, m };
            let (mu, vecs, conv) = eigen::krylov_schur(&power, n, opts.modes, opts.tol, &v0);
            krylov_steps_used = Some(m);
            let mut pairs = Vec::new();
            let mut buf = Vec::new();
            for (j, mu) in mu.iter().enumerate().take(conv) {
                if mu.re == 0.0 && mu.im == 0.0 {
                    continue;
                }
                let vr: Vec<f64> = (0..n).map(|i| vecs[(i, j)].re).collect();
                let vi: Vec<f64> = (0..n).map(|i| vecs[(i, j)].im).collect();
                // The eigenvalue of one step `P` by the Rayleigh quotient
                // `v^H P v / v^H v` of the eigenvector, and that pair's residual.
                let (mut pr, mut pi) = (vec![0.0; n], vec![0.0; n]);
                prop.step(&vr, &mut pr, &mut buf);
                prop.step(&vi, &mut pi, &mut buf);
                let (mut q_re, mut q_im, mut den) = (0.0, 0.0, 0.0);
                for i in 0..n {
                    q_re += vr[i] * pr[i] + vi[i] * pi[i];
                    q_im += vr[i] * pi[i] - vi[i] * pr[i];
                    den += vr[i] * vr[i] + vi[i] * vi[i];
                }
                let den = den.max(1e-300);
                let (m_re, m_im) = (q_re / den, q_im / den);
                let r = m_re.hypot(m_im);
                if r == 0.0 {
                    continue;
                }
                let mut num = 0.0;
                for i in 0..n {
                    let a = pr[i] - (m_re * vr[i] - m_im * vi[i]);
                    let b = pi[i] - (m_re * vi[i] + m_im * vr[i]);
                    num += a * a + b * b;
                }
                pairs.push(EigenPair {
                    re: r.ln() / dt,
                    im: m_im.atan2(m_re) / dt,
                    vec_re: vr,
                    vec_im: vi,
                    residual: (num / den).sqrt(),
                });
            }
            pairs.sort_by(|a, b| a.re.hypot(a.im).total_cmp(&b.re.hypot(b.im)));
            timing.eigen_s = t2.elapsed().as_secs_f64();
            // The stationary measure: the power iteration of `P` to an L1 change below
            // 1e-10 per step, started from the Krylov–Schur vector of the eigenvalue
            // nearest 0 (normalized to unit mass), so that it usually stops after a
            // step or two; from the Gaussian when there is no such vector.
            let t1 = Instant::now();
            let (st, it, ch) = if periodic {
                let lead = pairs.iter().max_by(|a, b| a.re.total_cmp(&b.re));
                let dv = g.dv();
                let p0 = lead
                    .and_then(|p| {
                        let mass = p.vec_re.iter().sum::<f64>() * dv;
                        (mass.is_finite() && mass.abs() > 0.0)
                            .then(|| p.vec_re.iter().map(|v| v / mass).collect())
                    })
                    .unwrap_or_else(gaussian);
                let (st, it, ch) = prop.stationary(p0, 1e-10, opts.max_iter);
                if it == opts.max_iter {
                    warnings.push(format!(
                        "power iteration stopped after {it} steps with L1 change {ch:.2e} per step"
                    ));
                }
                (st, it, ch)
            } else {
                (Vec::new(), 0, f64::NAN)
            };
            timing.stationary_s = t1.elapsed().as_secs_f64();
            (st, ch, it, pairs, conv, 0)
        }
    };
    if converged < opts.modes.min(n.saturating_sub(2)) {
        warnings.push(format!(
            "Krylov-Schur converged {converged} of {} eigenpairs",
            opts.modes
        ));
    }
    let moduli: Vec<f64> = pairs.iter().map(|p| p.re.hypot(p.im)).collect();
    // Gap: distance in real part from the leading (stationary or quasi-stationary)
    // eigenvalue to the next one.
    let lead = pairs.iter().map(|p| p.re).fold(f64::NEG_INFINITY, f64::max);
    let mut seen_lead = false;
    let mut gap = f64::INFINITY;
    for p in &pairs {
        if p.re == lead && !seen_lead {
            seen_lead = true;
            continue;
        }
        gap = gap.min(lead - p.re);
    }
    let fit = weyl::weyl_fit(&moduli, dims);
    let t_min = problem.dt * problem.save_every_steps.max(1) as f64;
    let re: Vec<f64> = pairs.iter().map(|p| p.re).collect();
    let budget = weyl::mode_budget(&re, &fit, opts.epsilon, t_min, n);
    if budget.extrapolated && pairs.len() < 30 {
        warnings.push(format!(
            "the mode budget is extrapolated from only {} eigenvalues (fit exponent {:.2}); \
             ask for more (`--modes 50` or more) before sizing a controller with it",
            pairs.len(),
            fit.exponent_fit
        ));
    }
    let neg_mass = stationary.iter().map(|v| (-v).max(0.0)).sum::<f64>() * g.dv();
    if neg_mass > 1e-3 {
        warnings.push(format!(
            "the stationary vector has negative mass {neg_mass:.2e}: the second-order \
             generator is not monotone and this grid does not resolve the density; refine \
             the angle cells or use the upwind generator"
        ));
    }
    let first_order = route == Route::Propagator || opts.generator == GeneratorScheme::Upwind;
    if first_order && g.n.iter().take(2).any(|&n| n > 1 && n < 32) {
        warnings.push(
            "this operator is first order along the angles (upwind): on fewer than ~32 \
             angle cells its stationary measure is visibly over-diffused; check the spread \
             against a refined grid"
                .into(),
        );
    }
    let (mean, cov) = if stationary.is_empty() {
        ([f64::NAN; 4], [[f64::NAN; 4]; 4])
    } else {
        moments(g, &stationary)
    };
    let report = SpectrumReport {
        version: crate::VERSION.to_string(),
        model: problem.model.name().to_string(),
        route,
        generator: if route == Route::Lu {
            opts.generator
        } else {
            GeneratorScheme::Upwind
        },
        cells: n,
        nnz,
        eigenvalues: pairs.iter().map(|p| [p.re, p.im]).collect(),
        residuals: pairs.iter().map(|p| p.residual).collect(),
        requested: opts.modes,
        converged,
        shift: opts.shift,
        spectral_gap: gap,
        relaxation_time_s: 1.0 / gap,
        oscillation_frequencies_hz: pairs
            .iter()
            .map(|p| p.im.abs() / std::f64::consts::TAU)
            .collect(),
        stationary: StationaryReport {
            residual: st_res,
            iterations: st_iter,
            negative_mass: neg_mass,
            mean,
            cov,
        },
        weyl: fit,
        mode_budget: budget,
        timing,
        krylov_steps: krylov_steps_used,
        lu_memory_estimate_bytes: lu_mem,
        warnings,
    };
    Ok(SpectrumResult {
        report,
        stationary,
        pairs,
    })
}
