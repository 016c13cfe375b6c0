//! The Monte Carlo's schemes and step control (docs/method.md, "Monte Carlo"): the weak
//! order of Euler–Maruyama and of the weak2 scheme against the exact moments of the linear
//! oscillator, the exit-time (crossing) correction against closed forms, the coupling of
//! the step control's coarse and fine runs, its rule, and bitwise reproducibility.

use crate::common;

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
    build(&knee_toml(k, g, d44, window, mean, std, t_end, dt))
}

#[allow(clippy::too_many_arguments)]
fn knee_toml(
    k: f64,
    g: f64,
    d44: f64,
    window: [f64; 2],
    mean: [f64; 2],
    std: [f64; 2],
    t_end: f64,
    dt: f64,
) -> String {
    format!(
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
    )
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
    let paths = 100_000;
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

fn exit_fraction(r: &McResult) -> f64 {
    r.functionals
        .exit_time
        .iter()
        .filter(|e| !e.is_nan())
        .count() as f64
        / r.paths as f64
}

fn run(p: &Problem, scheme: McScheme, substeps: usize, crossing: bool, paths: usize) -> McResult {
    let o = McOptions {
        scheme,
        substeps,
        crossing,
    };
    monte_carlo_opts(p, None, paths, 3, &o, Some(&pool(2))).unwrap()
}

/// A noiseless oscillator path `theta_k = 0.3 sin 2t` (closed form): its peak 0.3 at
/// `t = pi/4` falls midway between two weak2 steps (`h = (pi/4) / 15.5`), and a window
/// edge at `0.2` is crossed at `t = asin(2/3) / 2`.
///
/// * With the crossing correction the recorded maximum is the peak to the scheme's error
///   (6e-5 at this step), and a window edge 1.8e-4 below the peak is crossed: exit
///   probability 1, the exact answer. Without it the discrete maximum misses the peak by
///   `0.3 (1 - cos(h))`, and the same edge is never crossed: probability 0.
/// * The exit time through `0.2`: without the correction the end of the step, half a step
///   late for either scheme. With it the interpolant's crossing: within 3 % of a step of
///   the exact time for weak2; for Euler–Maruyama within its own first-order path error
///   (0.32 steps measured).
#[test]
fn crossing_correction_against_the_noiseless_oscillator() {
    let h = std::f64::consts::FRAC_PI_4 / 15.5;
    let path = |window: [f64; 2], dt: f64| {
        let t_end = dt * (1.2 / dt).round();
        knee(4.0, 0.0, 1e-14, window, [0.0, 0.6], [1e-9, 1e-9], t_end, dt)
    };
    let peak = |r: &McResult| r.functionals.theta_k_max[0];
    let wide = path([-1.0, 1.0], h);
    let (with, without) = (
        run(&wide, McScheme::Weak2, 1, true, 64),
        run(&wide, McScheme::Weak2, 1, false, 64),
    );
    let miss = 0.3 * (1.0 - h.cos());
    eprintln!(
        "peak 0.3: with correction {:.6}, without {:.6} (closed-form miss {miss:.2e})",
        peak(&with),
        peak(&without)
    );
    assert!((peak(&with) - 0.3).abs() < 1e-4, "{}", peak(&with));
    // The scheme's phase error (2.6e-3 rad here) moves its peak off the midpoint a little.
    let seen = peak(&with) - peak(&without);
    assert!((seen - miss).abs() < 0.15 * miss, "{seen} vs {miss}");
    let edge = 0.3 - 1.8e-4;
    let narrow = path([-1.0, edge], h);
    assert_eq!(
        exit_fraction(&run(&narrow, McScheme::Weak2, 1, true, 64)),
        1.0
    );
    assert_eq!(
        exit_fraction(&run(&narrow, McScheme::Weak2, 1, false, 64)),
        0.0
    );
    // Exit time through 0.2, at a step that puts the crossing mid-step.
    let t_exact = (2.0f64 / 3.0).asin() / 2.0;
    for (scheme, dt, tol) in [
        (McScheme::Weak2, t_exact / 7.5, 0.03),
        (McScheme::EulerMaruyama, t_exact / 60.5, 0.4),
    ] {
        let p = path([-1.0, 0.2], dt);
        let t = |c: bool| run(&p, scheme, 1, c, 64).functionals.exit_time[0];
        let (tc, tn) = (t(true), t(false));
        eprintln!("{scheme:?} exit time: exact {t_exact:.5}, corrected {tc:.5}, step end {tn:.5} (h = {dt:.4})");
        assert!((tc - t_exact).abs() < tol * dt, "{tc} vs {t_exact}");
        assert!(
            (tn - t_exact - 0.5 * dt).abs() < 0.05 * dt,
            "{tn} vs {t_exact}"
        );
    }
}

/// A damped knee oscillator with noise, window edge at the median of the maximum knee
/// angle: the exit probability by the end. The correction only adds exits (path by path,
/// on the same random numbers) for either scheme, and at the coarse step it moves weak2
/// toward the reference (weak2 with the correction at a sixteenth of the step).
#[test]
fn crossing_correction_with_noise() {
    let knee_at = |hi: f64| {
        knee(
            4.0,
            1.0,
            0.02,
            [-1.0, hi],
            [0.0, 0.6],
            [0.02, 0.05],
            1.5,
            0.1,
        )
    };
    let (n, edge) = (200_000, 0.2183);
    let p = knee_at(edge);
    let reference = exit_fraction(&run(&p, McScheme::Weak2, 16, true, n));
    for scheme in [McScheme::EulerMaruyama, McScheme::Weak2] {
        let (a, b) = (run(&p, scheme, 1, false, n), run(&p, scheme, 1, true, n));
        let more = a
            .functionals
            .exit_time
            .iter()
            .zip(&b.functionals.exit_time)
            .all(|(u, c)| u.is_nan() || (!c.is_nan() && c <= u));
        assert!(
            more,
            "{scheme:?}: the correction lost an exit or delayed one"
        );
        let (pa, pb) = (exit_fraction(&a), exit_fraction(&b));
        eprintln!("{scheme:?} h = 0.1: P(exit) {pa:.4} without, {pb:.4} with the correction; reference {reference:.4}");
        assert!(pb > pa);
        if scheme == McScheme::Weak2 {
            assert!((pb - reference).abs() < (pa - reference).abs());
        }
    }
}

/// The step control on the noisy knee oscillator with a limit state (band 6–12 deg):
/// every level but the accepted one fails the rule for some probability, the accepted
/// one meets it for all (bias bound plus its standard error at most a third of the
/// standard error), the result is the accepted level's fine run bitwise, and the whole
/// control is the same on 1 and 2 threads. weak2 converges; Euler–Maruyama needs a finer
/// step (here it is still refining at dt/64, where the control stops and says so).
#[test]
fn step_control_meets_its_rule() {
    let mut toml = knee_toml(
        4.0,
        1.0,
        0.02,
        [-1.0, 1.0],
        [0.0, 0.6],
        [0.02, 0.05],
        1.5,
        0.1,
    );
    toml.push_str("[analysis.limit_state]\nband_deg = [6.0, 12.0]\n");
    let p = build(&toml);
    const PATHS: usize = 10_000;
    let mut accepted = Vec::new();
    for scheme in [McScheme::Weak2, McScheme::EulerMaruyama] {
        let o = McOptions {
            scheme,
            substeps: 1,
            crossing: true,
        };
        let (r, sc) = monte_carlo_auto(&p, None, PATHS, 4, &o, Some(&pool(2))).unwrap();
        for l in &sc.levels {
            let names: Vec<&String> = l.checks.keys().collect();
            eprintln!(
                "{scheme:?} dt/{}: accepted {} {:?}",
                l.substeps, l.accepted, l.checks
            );
            assert_eq!(
                names,
                ["exited_by_end", "limit_state_at_t_star", "max_knee_outside"]
            );
            assert_eq!(l.accepted, l.checks.values().all(|c| c.ok));
            for c in l.checks.values() {
                assert_eq!(c.ok, c.bias + c.bias_se <= c.standard_error / 3.0);
                assert_eq!(c.bias, (c.coarse - c.fine).abs());
            }
        }
        let last = sc.levels.last().unwrap();
        assert_eq!(sc.converged, last.accepted);
        assert!(sc.converged || sc.substeps == fp_core::mc::MAX_SUBSTEPS);
        assert!(scheme == McScheme::EulerMaruyama || sc.converged);
        assert!(sc.levels[..sc.levels.len() - 1].iter().all(|l| !l.accepted));
        assert_eq!(sc.substeps, last.substeps);
        let fixed = monte_carlo_opts(
            &p,
            None,
            PATHS,
            4,
            &McOptions {
                substeps: sc.substeps,
                ..o
            },
            None,
        )
        .unwrap();
        assert_eq!(fixed.functionals.theta_k_max, r.functionals.theta_k_max);
        let (r1, sc1) = monte_carlo_auto(&p, None, PATHS, 4, &o, Some(&pool(1))).unwrap();
        assert_eq!(r1.functionals.theta_k_max, r.functionals.theta_k_max);
        assert_eq!(sc1.levels, sc.levels);
        let mut summary = fp_core::mc::summarize(&p, &r);
        sc.attach(&mut summary);
        let mk = summary.max_knee.as_ref().unwrap();
        assert_eq!(mk.bias, Some(sc.bias["max_knee_outside"]));
        assert!(mk.verdict().contains("step bias <="), "{}", mk.verdict());
        accepted.push(sc.substeps);
    }
    assert!(
        accepted[1] > accepted[0],
        "EM dt/{} vs weak2 dt/{}",
        accepted[1],
        accepted[0]
    );
}

/// Knee oscillator with a velocity-dependent diffusion, `D44 = d0 (1 + c omega_k^2)`, so
/// the full Platen scheme runs (its `R` support values and the `(dW^2 - h)` term). The
/// moment equations close (the diffusion is quadratic in the state):
/// `E[theta]' = E[omega]`, `E[omega]' = -k E[theta] - g E[omega]`,
/// `E[theta^2]' = 2 E[theta omega]`,
/// `E[theta omega]' = E[omega^2] - k E[theta^2] - g E[theta omega]`,
/// `E[omega^2]' = -2 k E[theta omega] - 2 g E[omega^2] + 2 d0 (1 + c E[omega^2])`.
/// Measured with 200 000 paths: weak2 orders 1.98 (mean) and 2.19 (variance), Euler–
/// Maruyama 1.07 and 1.08 (9 standard errors off at the finest step, where weak2 is
/// within 1).
struct VelocityNoise {
    k: f64,
    g: f64,
    d0: f64,
    c: f64,
}

impl fp_core::model::Model for VelocityNoise {
    fn name(&self) -> &str {
        "velocity_noise"
    }
    fn accel(&self, x: [f64; 4]) -> [f64; 2] {
        [-x[0] - x[2], -self.k * x[1] - self.g * x[3]]
    }
    fn diffusion(&self, x: [f64; 4]) -> fp_core::model::VelDiffusion {
        fp_core::model::VelDiffusion {
            d33: 1e-12,
            d34: 0.0,
            d44: self.d0 * (1.0 + self.c * x[3] * x[3]),
        }
    }
}

#[test]
fn weak2_keeps_its_order_with_velocity_dependent_noise() {
    let m = VelocityNoise {
        k: 4.0,
        g: 0.5,
        d0: 0.2,
        c: 0.5,
    };
    let (t_end, mean, std) = (1.0, [0.3, 0.8], [0.2, 0.3]);
    let mut p = knee(m.k, m.g, 0.2, [-3.0, 3.0], mean, std, t_end, 0.1);
    // Exact moments by RK4 on the closed moment equations (h = 1e-4).
    let f = |y: [f64; 5]| {
        let [et, ew, tt, tw, ww] = y;
        [
            ew,
            -m.k * et - m.g * ew,
            2.0 * tw,
            ww - m.k * tt - m.g * tw,
            -2.0 * m.k * tw - 2.0 * m.g * ww + 2.0 * m.d0 * (1.0 + m.c * ww),
        ]
    };
    let mut y = [
        mean[0],
        mean[1],
        mean[0] * mean[0] + std[0] * std[0],
        mean[0] * mean[1],
        mean[1] * mean[1] + std[1] * std[1],
    ];
    let h = 1e-4;
    for _ in 0..(t_end / h).round() as usize {
        let add = |a: [f64; 5], b: [f64; 5], s: f64| std::array::from_fn(|i| a[i] + s * b[i]);
        let k1 = f(y);
        let k2 = f(add(y, k1, 0.5 * h));
        let k3 = f(add(y, k2, 0.5 * h));
        let k4 = f(add(y, k3, h));
        y = std::array::from_fn(|i| y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    let var = [y[2] - y[0] * y[0], y[4] - y[1] * y[1]];
    p.model = std::sync::Arc::new(m);
    assert!(p.model.diffusion_varies_with_velocity());
    let paths = 100_000;
    let mut orders = Vec::new();
    for scheme in [McScheme::Weak2] {
        let mut pts = Vec::new();
        let mut fine = None;
        for s in [2usize, 4, 8, 16] {
            let o = McOptions {
                scheme,
                substeps: s,
                crossing: false,
            };
            let (a, b) = monte_carlo_coupled(&p, None, paths, 13, &o, None).unwrap();
            let (fa, fb) = (a.frames.last().unwrap(), b.frames.last().unwrap());
            let dm = ((fb.mean[1] - fa.mean[1]).powi(2) / var[0]
                + (fb.mean[3] - fa.mean[3]).powi(2) / var[1])
                .sqrt();
            let dv = (((fb.cov[1][1] - fa.cov[1][1]) / var[0]).powi(2)
                + ((fb.cov[3][3] - fa.cov[3][3]) / var[1]).powi(2))
            .sqrt();
            eprintln!(
                "{scheme:?} h = {:.4}: |d mean| {dm:.3e}, |d var| {dv:.3e}",
                a.dt
            );
            pts.push((a.dt.ln(), [dm.ln(), dv.ln()]));
            fine = Some(a);
        }
        let n = pts.len() as f64;
        let xm = pts.iter().map(|q| q.0).sum::<f64>() / n;
        let slope = |j: usize| {
            let ym = pts.iter().map(|q| q.1[j]).sum::<f64>() / n;
            pts.iter().map(|q| (q.0 - xm) * (q.1[j] - ym)).sum::<f64>()
                / pts.iter().map(|q| (q.0 - xm).powi(2)).sum::<f64>()
        };
        orders.push([slope(0), slope(1)]);
        let f = fine.unwrap();
        let fl = f.frames.last().unwrap();
        let se = |v: f64| (v / paths as f64).sqrt();
        eprintln!(
            "{scheme:?} finest: mean {:+.2} / {:+.2} se, variance {:+.2} / {:+.2} se",
            (fl.mean[1] - y[0]) / se(var[0]),
            (fl.mean[3] - y[1]) / se(var[1]),
            (fl.cov[1][1] - var[0]) / (var[0] * (2.0 / paths as f64).sqrt()),
            (fl.cov[3][3] - var[1]) / (var[1] * (2.0 / paths as f64).sqrt()),
        );
        assert!((fl.mean[3] - y[1]).abs() < 4.0 * se(var[1]));
        assert!((fl.cov[3][3] - var[1]).abs() < 4.0 * var[1] * (2.0 / paths as f64).sqrt());
    }
    eprintln!("weak2 orders (mean, variance): {:.3?}", orders[0]);
    for o in orders[0] {
        assert!(o >= 1.8, "weak2 order {o:.3}");
    }
}
