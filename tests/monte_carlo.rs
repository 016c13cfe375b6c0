//! Monte Carlo of the same SDE (docs/method.md, "Exact answers"): reproducibility across
//! thread counts, the exact moments of the linear model within statistical error, and the
//! FP-vs-MC L1 distance of the knee marginal falling with refinement.

use fp_core::config::Config;
use fp_core::exact::linear_moments;
use fp_core::mc::{monte_carlo, summarize};
use fp_core::model::linear::LinearModel;

fn config(n: usize, scheme: &str, t_end: f64, dt: f64) -> Config {
    config_with_noise(n, scheme, t_end, dt, "kind = \"white\"")
}

fn config_with_noise(n: usize, scheme: &str, t_end: f64, dt: f64, noise: &str) -> Config {
    Config::from_toml_str(&format!(
        r#"
[grid]
n = [{n}, {n}, {n}, {n}]
omega_h = [-5.0, 5.0]
omega_k = [-5.0, 5.0]
theta_h = [-2.5, 2.5]
theta_k = [-2.5, 2.5]
[model]
kind = "linear"
stiffness = [4.0, 2.25]
damping = [0.8, 0.5]
[noise]
{noise}
diffusion = [[0.4, 0.1], [0.1, 0.3]]
[initial]
kind = "gaussian"
mean = [0.3, -0.2, 0.0, 0.5]
std = [0.45, 0.4, 0.6, 0.5]
[time]
t_end = {t_end}
dt = {dt}
scheme = "{scheme}"
[analysis.limit_state]
band_deg = [-30.0, 10.0]
"#
    ))
    .unwrap()
}

/// Exact mean and covariance of the reference oscillator at `t` from `p`'s initial
/// Gaussian (docs/method.md, "Exact answers").
fn exact_moments(p: &fp_core::problem::Problem, t: f64) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut s0 = [[0.0; 4]; 4];
    for i in 0..4 {
        s0[i][i] = p.initial_std[i] * p.initial_std[i];
    }
    let mut d = [[0.0; 4]; 4];
    d[2][2] = 0.4;
    d[2][3] = 0.1;
    d[3][2] = 0.1;
    d[3][3] = 0.3;
    let m = LinearModel::reference_oscillator();
    linear_moments(m.drift_matrix(), d, p.initial_mean, s0, t)
}

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

#[test]
fn same_seed_same_paths_on_1_and_2_threads() {
    let p = config(8, "paper", 0.2, 0.01)
        .build(std::path::Path::new("."))
        .unwrap();
    let a = monte_carlo(&p, 5000, 7, Some(&pool(1))).unwrap();
    let b = monte_carlo(&p, 5000, 7, Some(&pool(2))).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(
        bits(&a.functionals.theta_k_max),
        bits(&b.functionals.theta_k_max)
    );
    for (fa, fb) in a.frames.iter().zip(&b.frames) {
        assert_eq!(fa.counts_theta, fb.counts_theta);
        assert_eq!(fa.counts_omega, fb.counts_omega);
        for i in 0..4 {
            assert_eq!(fa.mean[i].to_bits(), fb.mean[i].to_bits());
            for j in 0..4 {
                assert_eq!(fa.cov[i][j].to_bits(), fb.cov[i][j].to_bits());
            }
        }
    }
    // A path's result does not depend on the ensemble around it: the paths are stepped
    // in groups, and the first 101 paths of 5000 are those of an ensemble of 101 (whose
    // last group is partial).
    let small = monte_carlo(&p, 101, 7, Some(&pool(1))).unwrap();
    for (x, y) in [
        (&small.functionals.theta_k_max, &a.functionals.theta_k_max),
        (
            &small.functionals.t_theta_h_max,
            &a.functionals.t_theta_h_max,
        ),
        (&small.functionals.exit_time, &a.functionals.exit_time),
    ] {
        assert_eq!(bits(x), bits(&y[..101]));
    }
    // A different seed gives different paths.
    let c = monte_carlo(&p, 5000, 8, Some(&pool(2))).unwrap();
    assert_ne!(
        bits(&a.functionals.theta_k_max),
        bits(&c.functionals.theta_k_max)
    );
}

/// Ensemble mean and variances against the exact Gaussian moments: within 4 standard
/// errors plus the Euler–Maruyama bias (weak order 1, measured below 1 % at dt = 2 ms).
#[test]
fn linear_ensemble_matches_exact_moments() {
    let (t_end, dt) = (0.5, 0.002);
    let p = config(8, "paper", t_end, dt)
        .build(std::path::Path::new("."))
        .unwrap();
    let n = 100_000;
    let r = monte_carlo(&p, n, 1, None).unwrap();
    let (me, se) = exact_moments(&p, t_end);
    let f = r.frames.last().unwrap();
    assert_eq!(
        f.alive as usize, n,
        "no path may leave the +-2.5 rad window here"
    );
    for i in 0..4 {
        let sd = se[i][i].sqrt();
        let err_m = (f.mean[i] - me[i]).abs();
        assert!(
            err_m < 4.0 * sd / (n as f64).sqrt() + 0.01 * sd,
            "mean {i}: {} vs {}",
            f.mean[i],
            me[i]
        );
        // Standard error of a sample variance: s^2 sqrt(2 / n).
        let err_v = (f.cov[i][i] - se[i][i]).abs() / se[i][i];
        assert!(
            err_v < 4.0 * (2.0 / n as f64).sqrt() + 0.01,
            "variance {i}: {} vs {}",
            f.cov[i][i],
            se[i][i]
        );
    }
    let rho_mc = f.cov[2][3] / (f.cov[2][2] * f.cov[3][3]).sqrt();
    let rho_ex = se[2][3] / (se[2][2] * se[3][3]).sqrt();
    assert!(
        (rho_mc - rho_ex).abs() < 0.02,
        "velocity correlation {rho_mc} vs {rho_ex}"
    );
    let s = summarize(&p, &r);
    assert!(s.max_knee.is_some() && s.limit_state.is_some());
}

/// L1 distance between the FP knee marginal and the MC histogram at t*: falls as the
/// grid is refined and the paths increase together (high_order FP, MC dt = FP dt).
#[test]
fn fp_and_mc_knee_marginals_converge_together() {
    let mut l1s = Vec::new();
    for (n, paths) in [(10usize, 20_000usize), (16, 80_000), (24, 320_000)] {
        let c = config(n, "high_order", 0.5, 0.005);
        let p = c.build(std::path::Path::new(".")).unwrap();
        let fp = fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        let r = monte_carlo(&p, paths, 3, None).unwrap();
        let ls = fp.limit_state.as_ref().unwrap();
        let k = fp.times.iter().position(|&t| t == ls.t_star).unwrap();
        // The FP knee marginal at t*: rerun to that frame and take its observables.
        let mut marg = Vec::new();
        let mut on_frame = |f: &fp_core::run::Frame| -> fp_core::Result<()> {
            if f.index == k {
                marg = f.obs.p_theta_k.clone();
            }
            Ok(())
        };
        fp_core::run::solve(&p, &mut on_frame, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        let mc = r.marginals(&p.grid, k)[2].clone();
        let l1: f64 = marg
            .iter()
            .zip(&mc)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            * p.grid.d[1];
        l1s.push(l1);
    }
    eprintln!("FP vs MC knee-marginal L1 at t*: {l1s:?}");
    assert!(
        l1s[0] > l1s[1] && l1s[1] > l1s[2],
        "not decreasing: {l1s:?}"
    );
    assert!(l1s[2] < 0.025, "finest L1 {l1s:?}");
}

/// `P(theta_k(t*) outside band)` of the FP solution on the linear model against the
/// exact Gaussian probability at the same `t*`, and the MC estimate against both.
#[test]
fn linear_limit_state_matches_the_exact_gaussian_probability() {
    let c = config(20, "high_order", 0.5, 0.005);
    let p = c.build(std::path::Path::new(".")).unwrap();
    let fp = fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    let ls = fp.limit_state.clone().unwrap();
    let (me, se) = exact_moments(&p, ls.t_star);
    let (mu, sd) = (me[1], se[1][1].sqrt());
    let (a, b) = (ls.band_deg[0].to_radians(), ls.band_deg[1].to_radians());
    let exact = normal_cdf((a - mu) / sd) + 1.0 - normal_cdf((b - mu) / sd);
    let r = monte_carlo(&p, 200_000, 5, None).unwrap();
    let s = summarize(&p, &r);
    let p_mc = s.limit_state.unwrap().probability_outside;
    eprintln!(
        "limit state at t* = {}: FP {} exact {exact} MC {p_mc}",
        ls.t_star, ls.probability_outside
    );
    assert!(
        (ls.probability_outside - exact).abs() < 0.01 * exact.max(0.1),
        "FP {} vs exact {exact}",
        ls.probability_outside
    );
    let se_mc = (exact * (1.0 - exact) / 200_000.0).sqrt();
    assert!(
        (p_mc - exact).abs() < 4.0 * se_mc + 0.01 * exact,
        "MC {p_mc} vs exact {exact}"
    );
}

/// Standard normal CDF by composite Simpson from -12 (error < 1e-10 here).
fn normal_cdf(z: f64) -> f64 {
    let lo = -12.0;
    if z <= lo {
        return 0.0;
    }
    let n = 20_000;
    let h = (z - lo) / n as f64;
    let f = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let mut s = f(lo) + f(z);
    for i in 1..n {
        s += f(lo + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

/// `substeps` K with dt is exactly the ensemble of dt / K (same streams, same paths), and
/// reduces the Euler–Maruyama bias of the moments.
#[test]
fn substeps_are_the_finer_step_and_reduce_the_bias() {
    use fp_core::mc::monte_carlo_with;
    let coarse = config(8, "paper", 0.5, 0.05)
        .build(std::path::Path::new("."))
        .unwrap();
    let fine = config(8, "paper", 0.5, 0.005)
        .build(std::path::Path::new("."))
        .unwrap();
    let a = monte_carlo_with(&coarse, 3000, 4, 10, None).unwrap();
    let b = monte_carlo_with(&fine, 3000, 4, 1, None).unwrap();
    assert_eq!(a.functionals.theta_k_max, b.functionals.theta_k_max);
    assert_eq!(
        a.frames.last().unwrap().counts_theta,
        b.frames.last().unwrap().counts_theta
    );
    // Bias of the knee-velocity variance at t = 0.5 against the exact value.
    let (_, se) = exact_moments(&coarse, 0.5);
    let err = |k: usize| {
        let r = monte_carlo_with(&coarse, 200_000, 6, k, None).unwrap();
        let f = r.frames.last().unwrap();
        (0..4)
            .map(|i| ((f.cov[i][i] - se[i][i]) / se[i][i]).abs())
            .fold(0.0, f64::max)
    };
    let (e1, e10) = (err(1), err(10));
    eprintln!("EM variance error at dt = 0.05: {e1:.4}; with 10 substeps: {e10:.4}");
    assert!(e10 < 0.5 * e1, "{e1} -> {e10}");
}

/// Exact covariance of the linear oscillator driven by Ornstein–Uhlenbeck noise: the
/// augmented state `y = (theta, omega, eta)` (6D) is linear, `dy = A y dt + G dW` with
/// `d omega = (A_x x + L eta) dt`, `d eta = -eta / tau dt + dW / tau`; its covariance
/// obeys `S' = A S + S A^T + G G^T`, integrated here by RK4 (`h = 1e-4`).
fn colored_exact_cov(
    p: &fp_core::problem::Problem,
    d: [[f64; 2]; 2],
    tau: f64,
    t: f64,
) -> [[f64; 6]; 6] {
    type M = [[f64; 6]; 6];
    let ax = LinearModel::reference_oscillator().drift_matrix();
    let l11 = (2.0 * d[0][0]).sqrt();
    let l21 = 2.0 * d[0][1] / l11;
    let l22 = (2.0 * d[1][1] - l21 * l21).sqrt();
    let mut a: M = [[0.0; 6]; 6];
    for i in 0..4 {
        for j in 0..4 {
            a[i][j] = ax[i][j];
        }
    }
    a[2][4] = l11;
    a[3][4] = l21;
    a[3][5] = l22;
    a[4][4] = -1.0 / tau;
    a[5][5] = -1.0 / tau;
    let q = 1.0 / (tau * tau);
    let f = |s: &M| -> M {
        let mut ds = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let mut v = if i == j && i >= 4 { q } else { 0.0 };
                for k in 0..6 {
                    v += a[i][k] * s[k][j] + s[i][k] * a[j][k];
                }
                ds[i][j] = v;
            }
        }
        ds
    };
    let mut s: M = [[0.0; 6]; 6];
    for i in 0..4 {
        s[i][i] = p.initial_std[i] * p.initial_std[i];
    }
    s[4][4] = 0.5 / tau;
    s[5][5] = 0.5 / tau;
    let h = 1e-4;
    let steps = (t / h).round() as usize;
    let add = |s: &M, k: &M, c: f64| -> M {
        let mut o = *s;
        for i in 0..6 {
            for j in 0..6 {
                o[i][j] += c * k[i][j];
            }
        }
        o
    };
    for _ in 0..steps {
        let k1 = f(&s);
        let k2 = f(&add(&s, &k1, 0.5 * h));
        let k3 = f(&add(&s, &k2, 0.5 * h));
        let k4 = f(&add(&s, &k3, h));
        for i in 0..6 {
            for j in 0..6 {
                s[i][j] += h / 6.0 * (k1[i][j] + 2.0 * k2[i][j] + 2.0 * k3[i][j] + k4[i][j]);
            }
        }
    }
    s
}

/// `noise.kind = "colored"`: the ensemble is the Ornstein–Uhlenbeck-driven SDE. Its
/// variances match the exact augmented-state covariance (and differ clearly from the
/// white-noise ones), and the ensemble is the same on 1 and 2 threads.
#[test]
fn colored_noise_ensemble_matches_the_ou_driven_oscillator() {
    let (t_end, dt, tau) = (0.6, 0.002, 0.25);
    let noise = format!("kind = \"colored\"\ntau_c = {tau}");
    let p = config_with_noise(8, "paper", t_end, dt, &noise)
        .build(std::path::Path::new("."))
        .unwrap();
    assert!(p.telegraph.is_some());
    let n = 100_000;
    let r = monte_carlo(&p, n, 3, None).unwrap();
    let f = r.frames.last().unwrap();
    let se = colored_exact_cov(&p, [[0.4, 0.1], [0.1, 0.3]], tau, t_end);
    let (_, white) = exact_moments(&p, t_end);
    for i in 0..4 {
        let rel = (f.cov[i][i] - se[i][i]) / se[i][i];
        // Statistical error 4 sqrt(2/n) = 1.8 %, plus the Euler step (h / tau = 0.8 %
        // of the correlation time): at most 0.8 % measured.
        assert!(
            rel.abs() < 0.025,
            "variance {i}: {} vs exact {} ({rel:+.4})",
            f.cov[i][i],
            se[i][i]
        );
        eprintln!(
            "var {i}: mc {:.5} colored exact {:.5} white exact {:.5}",
            f.cov[i][i], se[i][i], white[i][i]
        );
    }
    // The coloured velocity variances are well below the white ones at this tau_c.
    assert!(
        se[3][3] < 0.85 * white[3][3],
        "{} vs {}",
        se[3][3],
        white[3][3]
    );
    let b = monte_carlo(&p, 4096, 3, Some(&pool(2))).unwrap();
    let a = monte_carlo(&p, 4096, 3, Some(&pool(1))).unwrap();
    assert_eq!(a.functionals.theta_k_max, b.functionals.theta_k_max);
}

/// The reference oscillator with its drift made NaN above a knee angle: a user field that
/// breaks down away from the data.
struct BreaksAbove(LinearModel, f64);

impl fp_core::model::Model for BreaksAbove {
    fn name(&self) -> &str {
        "breaks_above"
    }
    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        if x[1] > self.1 {
            [f64::NAN; 2]
        } else {
            self.0.accel(x)
        }
    }
    fn diffusion(&self, x: [f64; 4]) -> fp_core::model::VelDiffusion {
        self.0.diffusion(x)
    }
}

/// A non-finite drift stops the ensemble with the first path (in index order) that met
/// it, whatever group it was stepped in and whatever the thread count, and names its
/// state: the path the plain model's ensemble shows first reaching that knee angle
/// before the last step.
#[test]
fn a_non_finite_drift_names_the_first_path_that_met_it() {
    let mut p = config(8, "paper", 0.2, 0.01)
        .build(std::path::Path::new("."))
        .unwrap();
    let plain = monte_carlo(&p, 3000, 3, Some(&pool(2))).unwrap();
    let f = &plain.functionals;
    let level = 1.0;
    let want = (0..3000)
        .find(|&q| f.theta_k_max[q] > level && f.t_theta_k_max[q] < 0.2 - 0.005)
        .expect("some path reaches the level");
    assert!(
        want > 64,
        "the first such path {want} is not in the first group"
    );
    p.model = std::sync::Arc::new(BreaksAbove(LinearModel::reference_oscillator(), level));
    for threads in [1, 2] {
        match monte_carlo(&p, 3000, 3, Some(&pool(threads))) {
            Err(fp_core::error::FpError::NonFinitePath { path, state, t }) => {
                assert_eq!(path, want, "{threads} threads");
                assert!(state[1] > level && t > 0.0 && t <= 0.2, "{state:?} at {t}");
            }
            other => panic!("expected NonFinitePath, got {:?}", other.map(|r| r.paths)),
        }
    }
}
