//! The Monte Carlo's schemes and step control (docs/method.md, "Monte Carlo"): the weak
//! order of Euler–Maruyama and of the weak2 scheme against the exact moments of the linear
//! oscillator, the exit-time (crossing) correction against closed forms, the coupling of
//! the step control's coarse and fine runs, its rule, and bitwise reproducibility.

mod common;

use fp_core::config::Config;
use fp_core::mc::{
    monte_carlo_auto, monte_carlo_coupled, monte_carlo_opts, McOptions, McResult, McScheme,
};
use fp_core::problem::Problem;

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

fn build(toml: &str) -> Problem {
    Config::from_toml_str(toml)
        .unwrap()
        .build(std::path::Path::new("."))
        .unwrap()
}

/// The 4D reference oscillator (`common::case_4d`) to `t_end` with solver step `dt`.
fn oscillator(t_end: f64, dt: f64) -> Problem {
    let c = common::case_4d();
    build(&format!(
        r#"
[grid]
n = [8, 8, 8, 8]
theta_h = [-3.0, 3.0]
theta_k = [-3.0, 3.0]
omega_h = [-6.0, 6.0]
omega_k = [-6.0, 6.0]
[model]
kind = "linear"
stiffness = [4.0, 2.25]
damping = [0.8, 0.5]
[noise]
kind = "white"
diffusion = [[0.4, 0.1], [0.1, 0.3]]
[initial]
kind = "gaussian"
mean = {:?}
std = {:?}
[time]
t_end = {t_end}
dt = {dt}
save_every = {t_end}
"#,
        c.mean, c.std
    ))
}

/// A knee-only linear problem (the hip is a stiff, damped, nearly noiseless dummy on a
/// periodic axis): knee `theta'' = -k theta - g omega + noise` in the window
/// `theta_k in [lo, hi)`.
#[allow(clippy::too_many_arguments)]
fn knee(
    k: f64,
    g: f64,
    d44: f64,
    window: [f64; 2],
    mean: [f64; 2],
    std: [f64; 2],
    t_end: f64,
    dt: f64,
) -> Problem {
    build(&format!(
        r#"
[grid]
n = [3, 16, 3, 16]
theta_k = {window:?}
omega_h = [-3.0, 3.0]
omega_k = [-6.0, 6.0]
[model]
kind = "linear"
stiffness = [1.0, {k}]
damping = [1.0, {g}]
[noise]
kind = "white"
diffusion = [[1e-12, 0.0], [0.0, {d44}]]
[initial]
kind = "gaussian"
mean = [0.0, {}, 0.0, {}]
std = [1e-9, {}, 1e-9, {}]
[time]
t_end = {t_end}
dt = {dt}
save_every = {t_end}
"#,
        mean[0], mean[1], std[0], std[1]
    ))
}

/// Final mean and variance of the four coordinates.
fn final_moments(r: &McResult) -> [[f64; 4]; 2] {
    let f = r.frames.last().unwrap();
    [f.mean, [f.cov[0][0], f.cov[1][1], f.cov[2][2], f.cov[3][3]]]
}

/// Weak order from the coupled differences `d(h) = Q(2h) - Q(h)` at four step sizes
/// `h = dt/2 ... dt/16`: the least-squares slope of `log |d|` against `log h`, for the
/// mean block (each coordinate scaled by its exact standard deviation) and the variance
/// block (scaled by the exact variances), each measured by its Euclidean norm (single
/// components can have nearly vanishing error coefficients). Returns the two orders and
/// the finest run.
fn measured_orders(
    p: &Problem,
    scheme: McScheme,
    paths: usize,
    exact_var: [f64; 4],
) -> ([f64; 2], McResult) {
    let opts = |s| McOptions {
        scheme,
        substeps: s,
        crossing: false,
    };
    let mut pts: Vec<(f64, [f64; 2])> = Vec::new();
    let mut finest = None;
    for s in [2usize, 4, 8, 16] {
        let (fine, coarse) = monte_carlo_coupled(p, None, paths, 11, &opts(s), None).unwrap();
        let (a, b) = (final_moments(&fine), final_moments(&coarse));
        let (mut nm, mut nv) = (0.0, 0.0);
        for i in 0..4 {
            nm += ((b[0][i] - a[0][i]) / exact_var[i].sqrt()).powi(2);
            nv += ((b[1][i] - a[1][i]) / exact_var[i]).powi(2);
        }
        eprintln!(
            "{scheme:?} h = {:.4}: |d mean| = {:.3e}, |d var| = {:.3e}",
            fine.dt,
            nm.sqrt(),
            nv.sqrt()
        );
        pts.push((fine.dt.ln(), [nm.sqrt().ln(), nv.sqrt().ln()]));
        finest = Some(fine);
    }
    let n = pts.len() as f64;
    let xm = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let slope = |q: usize| {
        let ym = pts.iter().map(|p| p.1[q]).sum::<f64>() / n;
        let sxy: f64 = pts.iter().map(|p| (p.0 - xm) * (p.1[q] - ym)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - xm).powi(2)).sum();
        sxy / sxx
    };
    ([slope(0), slope(1)], finest.unwrap())
}

/// Linear oscillator, solver step 0.1, steps 0.05 ... 0.00625 (each against twice
/// itself): the weak2 scheme's mean and variance converge at second order and
/// Euler–Maruyama's at first; the finest weak2 moments match the exact ones within their
/// statistical error.
#[test]
fn weak_orders_on_the_linear_oscillator() {
    let p = oscillator(1.0, 0.1);
    let paths = 200_000;
    let c = common::Case {
        t_end: 1.0,
        ..common::case_4d()
    };
    let (m, s) = c.exact_moments();
    let var = [s[0][0], s[1][1], s[2][2], s[3][3]];
    let (em, _) = measured_orders(&p, McScheme::EulerMaruyama, paths, var);
    let (w2, fine) = measured_orders(&p, McScheme::Weak2, paths, var);
    eprintln!("weak orders (mean, variance): EM {em:.3?}, weak2 {w2:.3?}");
    for o in w2 {
        assert!(o >= 1.8, "weak2 order {o:.3}");
    }
    for o in em {
        assert!((0.9..1.2).contains(&o), "EM order {o:.3}");
    }
    let [mm, vv] = final_moments(&fine);
    for i in 0..4 {
        let se_m = (s[i][i] / paths as f64).sqrt();
        let se_v = s[i][i] * (2.0 / paths as f64).sqrt();
        eprintln!(
            "weak2 at h = {}: mean {i} {:+.2} se, variance {:+.2} se",
            fine.dt,
            (mm[i] - m[i]) / se_m,
            (vv[i] - s[i][i]) / se_v
        );
        assert!((mm[i] - m[i]).abs() < 4.0 * se_m);
        assert!((vv[i] - s[i][i]).abs() < 4.0 * se_v);
    }
}

/// The coarse run of a coupled pair takes the sums of the fine run's Brownian
/// increments: in free flight with noise (`d omega = sqrt(2 D) dW`) both runs' final
/// velocities are the same sums, for either scheme, to rounding.
#[test]
fn coupled_runs_share_their_brownian_increments() {
    let p = knee(0.0, 0.0, 0.5, [-3.0, 3.0], [0.0, 0.0], [0.1, 0.3], 1.0, 0.1);
    for scheme in [McScheme::EulerMaruyama, McScheme::Weak2] {
        let o = McOptions {
            scheme,
            substeps: 4,
            crossing: true,
        };
        let (fine, coarse) = monte_carlo_coupled(&p, None, 4096, 5, &o, None).unwrap();
        let (a, b) = (fine.frames.last().unwrap(), coarse.frames.last().unwrap());
        assert!((a.mean[3] - b.mean[3]).abs() < 1e-12, "{scheme:?}");
        assert!((a.cov[3][3] - b.cov[3][3]).abs() < 1e-12, "{scheme:?}");
        assert!(
            a.cov[3][3] > 0.5,
            "the velocities did spread: {}",
            a.cov[3][3]
        );
        // The fine run is the plain ensemble at the same options.
        let plain = monte_carlo_opts(&p, None, 4096, 5, &o, None).unwrap();
        assert_eq!(plain.functionals.theta_k_max, fine.functionals.theta_k_max);
    }
}
