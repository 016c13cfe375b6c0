//! The telegraph (coloured-noise) solver: convergence to Fokker–Planck as tau_c -> 0 at
//! the expected rate, the closed-form Goldstein–Kac solution with its finite front
//! speed sqrt(D / tau_c), mass conservation, determinism.

use std::sync::Arc;

use fp_core::model::linear::LinearModel;
use fp_core::model::VelDiffusion;
use fp_core::operator::telegraph::InitialRate;
use fp_core::scheme::SchemeParams;
use fp_core::solver::{gaussian_density, Solver};
use fp_core::Grid;

/// The 1-DOF Ornstein–Uhlenbeck subsystem of the shared fixtures (k = 4, g = 0.8, D = 0.4).
fn ou() -> LinearModel {
    crate::common::case_1dof().model
}

fn run(
    model: LinearModel,
    grid: &Grid,
    mean: [f64; 4],
    std: [f64; 4],
    dt: f64,
    steps: usize,
    tau: Option<f64>,
    rate: InitialRate,
) -> (Vec<f64>, Vec<f64>, Solver) {
    let p0 = gaussian_density(grid, mean, std);
    let mut s = Solver::new(
        grid.clone(),
        Arc::new(model),
        SchemeParams::default(),
        dt,
        p0,
    );
    if let Some(t) = tau {
        s = s.with_telegraph(t, rate);
    }
    for _ in 0..steps {
        s.step().unwrap();
    }
    let obs = s.observables();
    (s.density(), obs.p_omega, s)
}

#[test]
fn tends_to_fokker_planck_as_tau_goes_to_zero_at_first_order() {
    let grid = Grid::one_dof(64, 64, [-6.0, 6.0]).unwrap();
    let (mean, std) = ([0.5, 0.0, -0.5, 0.0], [0.3, 1.0, 0.6, 1.0]);
    let (dt, steps) = (0.002, 250);
    let (fp, _, _) = run(ou(), &grid, mean, std, dt, steps, None, InitialRate::Zero);
    let peak = fp.iter().cloned().fold(0.0, f64::max);
    let mut errs = Vec::new();
    for tau in [0.04, 0.02, 0.01] {
        let (tel, _, _) = run(
            ou(),
            &grid,
            mean,
            std,
            dt,
            steps,
            Some(tau),
            InitialRate::Consistent,
        );
        let e = fp
            .iter()
            .zip(&tel)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
            / peak;
        errs.push(e);
    }
    let orders: Vec<f64> = errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    eprintln!("telegraph vs FP: errors {errs:?}, orders in tau {orders:?}");
    // Declared order 1 in tau_c; margin for the O(dt/tau) error of the step.
    for o in &orders {
        assert!(*o > 0.8, "observed order {o} in tau_c ({errs:?})");
    }
    // dt >> tau_c: the step is the Fokker–Planck step itself (to round-off).
    let (tel, _, _) = run(
        ou(),
        &grid,
        mean,
        std,
        dt,
        steps,
        Some(1e-12),
        InitialRate::Zero,
    );
    let e = fp
        .iter()
        .zip(&tel)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
        / peak;
    assert!(e < 1e-12, "tau -> 0 limit differs by {e}");
}

/// Modified Bessel functions I0, I1 by their power series (arguments below ~20 here).
fn bessel_i(nu: u32, x: f64) -> f64 {
    let h = 0.5 * x;
    let mut term = h.powi(nu as i32) / (1..=nu).map(|k| k as f64).product::<f64>();
    let mut sum = term;
    for k in 1..200 {
        term *= h * h / (k as f64 * (k + nu) as f64);
        sum += term;
        if term < 1e-17 * sum {
            break;
        }
    }
    sum
}

/// Goldstein–Kac: `tau p_tt + p_t = D p_xx`, `p(0) = g` (Gaussian), `p_t(0) = 0`, with
/// `c = sqrt(D / tau)`, `lambda = 1 / (2 tau)`:
/// `p = e^{-lambda t}/2 [g(x - ct) + g(x + ct)] + int_{-ct}^{ct} K(s, t) g(x - s) ds`,
/// `K = lambda e^{-lambda t} / (2c) [I0(lambda r) + t I1(lambda r) / r]`,
/// `r = sqrt(t^2 - s^2/c^2)` (M. Kac 1974).
fn goldstein_kac(x: f64, t: f64, d: f64, tau: f64, sigma: f64) -> f64 {
    let c = (d / tau).sqrt();
    let lam = 0.5 / tau;
    let g = |y: f64| {
        (-(y * y) / (2.0 * sigma * sigma)).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt())
    };
    let k = |s: f64| {
        let r = (t * t - s * s / (c * c)).max(0.0).sqrt();
        let i1_over_r = if r > 1e-12 {
            bessel_i(1, lam * r) / r
        } else {
            0.5 * lam
        };
        lam * (-lam * t).exp() / (2.0 * c) * (bessel_i(0, lam * r) + t * i1_over_r)
    };
    let m = 4000;
    let h = 2.0 * c * t / m as f64;
    let mut integral = 0.0;
    for i in 0..=m {
        let s = -c * t + i as f64 * h;
        let w = if i == 0 || i == m { 0.5 } else { 1.0 };
        integral += w * k(s) * g(x - s);
    }
    0.5 * (-lam * t).exp() * (g(x - c * t) + g(x + c * t)) + integral * h
}

#[test]
fn matches_the_goldstein_kac_solution_and_its_finite_front() {
    let (d, tau, sigma, t_end): (f64, f64, f64, f64) = (0.5, 0.25, 0.15, 1.0);
    let c = (d / tau).sqrt();
    // The closed form itself integrates to one (checks the formula as written).
    let mass_exact: f64 = (0..4000)
        .map(|i| goldstein_kac(-4.0 + (i as f64 + 0.5) * 0.002, t_end, d, tau, sigma) * 0.002)
        .sum();
    assert!(
        (mass_exact - 1.0).abs() < 2e-3,
        "closed form mass {mass_exact}"
    );
    let free = LinearModel {
        stiffness: [0.0, 0.0],
        damping: [0.0, 0.0],
        diffusion: VelDiffusion {
            d33: d,
            d34: 0.0,
            d44: 0.0,
        },
    };
    let n = 400;
    let grid = Grid::one_dof(4, n, [-4.0, 4.0]).unwrap();
    let dt = 0.0005;
    let steps = (t_end / dt).round() as usize;
    let (_, pw, s) = run(
        free.clone(),
        &grid,
        [0.0; 4],
        [1.0, 1.0, sigma, 1.0],
        dt,
        steps,
        Some(tau),
        InitialRate::Zero,
    );
    let dw = grid.d[2];
    let centre = |j: usize| grid.centre(fp_core::Axis::OmegaH, j);
    let mass_beyond_front = |m: &[f64]| -> f64 {
        m.iter()
            .enumerate()
            .filter(|(j, _)| centre(*j).abs() > c * t_end + 5.0 * sigma)
            .map(|(_, v)| v * dw)
            .sum()
    };
    let l1: f64 = pw
        .iter()
        .enumerate()
        .map(|(j, &v)| (v - goldstein_kac(centre(j), t_end, d, tau, sigma)).abs() * dw)
        .sum();
    let beyond_num = mass_beyond_front(&pw);
    eprintln!("Goldstein–Kac: L1 error {l1:.3e}, mass beyond the front {beyond_num:.3e}");
    // Measured 1.2e-2 (first order in dt, second in dw).
    assert!(l1 < 0.02, "L1 distance to the closed form {l1}");
    // Finite speed: (almost) nothing beyond c t + 5 sigma; the parabolic (FP) solution of
    // the same D puts several percent there.
    assert!(beyond_num < 2e-5, "mass beyond the front {beyond_num}");
    let (_, pw_fp, _) = run(
        free,
        &grid,
        [0.0; 4],
        [1.0, 1.0, sigma, 1.0],
        dt,
        steps,
        None,
        InitialRate::Zero,
    );
    let beyond_fp = mass_beyond_front(&pw_fp);
    assert!(
        beyond_fp > 10.0 * beyond_num.max(1e-6),
        "FP {beyond_fp} vs telegraph {beyond_num}"
    );
    // Mass conserved to round-off before renormalization.
    let diag = s.diagnostics();
    assert!(diag.max_abs_error_before_renorm < 1e-12, "{diag:?}");
}

#[test]
fn telegraph_is_bitwise_identical_on_1_and_2_threads() {
    let grid = Grid::two_dof([10, 9, 12, 8], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let m = LinearModel::reference_oscillator();
    let go = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                run(
                    m.clone(),
                    &grid,
                    [0.3, -0.2, 0.0, 0.5],
                    [0.45, 0.4, 0.6, 0.5],
                    0.01,
                    15,
                    Some(0.05),
                    InitialRate::Consistent,
                )
                .0
            })
    };
    let (a, b) = (go(1), go(2));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}
