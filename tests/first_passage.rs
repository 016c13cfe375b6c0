//! First passage of the knee angle from the Fokker–Planck equation with an absorbing
//! barrier (docs/method.md, "First passage"), against Monte Carlo of the same SDE: free
//! flight and a linear oscillator with a million paths, and the swing example's
//! maximum-knee distribution.

use fp_core::config::Config;
use fp_core::first_passage::{barrier_problem, exceedance};
use fp_core::mc::monte_carlo_with;
use fp_core::problem::Problem;

fn pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
}

/// A knee-only linear problem (hip and knee uncoupled, so the hip axes need only three
/// cells: the knee density evolves exactly as on a 2D grid).
fn knee_problem(stiffness: f64, damping: f64, d44: f64, t_end: f64) -> Problem {
    Config::from_toml_str(&format!(
        r#"
[grid]
n = [3, 160, 3, 96]
theta_k = [-1.6, 1.4]
omega_h = [-3.0, 3.0]
omega_k = [-3.5, 3.5]
[model]
kind = "linear"
stiffness = [1.0, {stiffness}]
damping = [1.0, {damping}]
[noise]
kind = "white"
diffusion = [[0.1, 0.0], [0.0, {d44}]]
[initial]
kind = "gaussian"
mean = [0.0, 0.0, 0.0, 0.6]
std = [0.3, 0.1, 0.3, 0.3]
[time]
t_end = {t_end}
dt = 0.005
save_every = {t_end}
scheme = "high_order"
"#
    ))
    .unwrap()
    .build(std::path::Path::new("."))
    .unwrap()
}

/// `P(max theta_k > level)` from `paths` Euler–Maruyama paths of `dt / substeps`.
fn mc_exceedance(
    p: &Problem,
    levels: &[f64],
    paths: usize,
    seed: u64,
    substeps: usize,
) -> Vec<f64> {
    let r = monte_carlo_with(p, paths, seed, substeps, Some(&pool())).unwrap();
    levels
        .iter()
        .map(|&l| {
            r.functionals.theta_k_max.iter().filter(|&&m| m > l).count() as f64 / paths as f64
        })
        .collect()
}

fn fp_exceedance(p: &Problem, levels: &[f64]) -> Vec<f64> {
    levels
        .iter()
        .map(|&l| {
            exceedance(p, l, Some(&pool()), &mut |_| {
                std::ops::ControlFlow::Continue(())
            })
            .unwrap()
            .probability
        })
        .collect()
}

fn compare(p: &Problem, levels: &[f64], tol: f64) {
    let t0 = std::time::Instant::now();
    let fp = fp_exceedance(p, levels);
    let t1 = std::time::Instant::now();
    let mc = mc_exceedance(p, levels, 1_000_000, 7, 5);
    eprintln!(
        "FP {:.1} s, MC {:.1} s",
        (t1 - t0).as_secs_f64(),
        t1.elapsed().as_secs_f64()
    );
    for ((l, a), b) in levels.iter().zip(&fp).zip(&mc) {
        eprintln!("level {l:.2} rad: FP {a:.5}  MC {b:.5}  diff {:+.5}", a - b);
    }
    for ((l, a), b) in levels.iter().zip(&fp).zip(&mc) {
        assert!(
            (a - b).abs() < tol,
            "level {l}: FP {a} vs MC {b} (1e6 paths)"
        );
    }
}

#[test]
fn free_flight_exceedance_matches_a_million_paths() {
    // theta'' = noise: the knee drifts up at 0.6 rad/s and spreads; levels below, at and
    // beyond the mean's reach.
    let p = knee_problem(0.0, 0.0, 0.2, 0.6);
    compare(&p, &[0.1, 0.3, 0.5, 0.7], 0.003);
}

#[test]
fn linear_oscillator_exceedance_matches_a_million_paths() {
    // A damped oscillator: the knee rises to a maximum and comes back, the swing's shape.
    let p = knee_problem(2.25, 0.5, 0.3, 1.0);
    compare(&p, &[0.2, 0.35, 0.5, 0.7], 0.003);
}

#[test]
fn barrier_cuts_the_knee_window_on_a_cell_face() {
    let p = knee_problem(0.0, 0.0, 0.2, 0.1);
    let b = barrier_problem(&p, 0.5).unwrap();
    let hi = b.grid.lo[1] + b.grid.n[1] as f64 * b.grid.d[1];
    assert!((hi - 0.5).abs() < 1e-12, "upper edge {hi}");
    assert_eq!(b.grid.d[1], p.grid.d[1]);
    assert!(b.grid.lo[1] <= p.grid.lo[1] && p.grid.lo[1] - b.grid.lo[1] < p.grid.d[1]);
    let err = match barrier_problem(&p, -1.58) {
        Ok(_) => panic!("a level below the window was accepted"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("analysis.first_passage.levels_deg"), "{err}");
}

#[test]
fn swing_max_knee_distribution_matches_monte_carlo() {
    // The shipped swing example (moving frame, 32^4) and its own Monte Carlo.
    let src = std::fs::read_to_string("../../examples/swing.toml").unwrap();
    let p = Config::from_toml_str(&src)
        .unwrap()
        .build(std::path::Path::new("../../examples"))
        .unwrap();
    let levels: Vec<f64> = [50.0f64, 55.0, 60.0, 65.0]
        .iter()
        .map(|d| d.to_radians())
        .collect();
    let fp = fp_exceedance(&p, &levels);
    // The maximum of the Euler–Maruyama paths moves by ~0.004 between dt/5 and dt/10
    // steps at 55 deg (its weak error): the reference needs fine steps.
    let mc = mc_exceedance(&p, &levels, 200_000, 3, 20);
    for ((l, a), b) in levels.iter().zip(&fp).zip(&mc) {
        eprintln!(
            "max knee <= {:.0} deg: FP {:.4}  MC {:.4}",
            l.to_degrees(),
            1.0 - a,
            1.0 - b
        );
        assert!(
            (a - b).abs() < 0.01,
            "level {}: FP {a} vs MC {b}",
            l.to_degrees()
        );
    }
}

/// The small coupled oscillator (correlated noise, so the cross term is in the scheme)
/// with knee and hip windows.
fn coupled_problem() -> Problem {
    Config::from_toml_str(
        r#"
[grid]
n = [8, 14, 8, 10]
theta_h = [-2.0, 2.0]
theta_k = [-1.5, 1.5]
omega_h = [-3.0, 3.0]
omega_k = [-3.0, 3.0]
[model]
kind = "linear"
stiffness = [4.0, 2.25]
damping = [0.8, 0.5]
[noise]
kind = "white"
diffusion = [[0.4, 0.1], [0.1, 0.3]]
[initial]
kind = "gaussian"
mean = [0.3, -0.2, 0.0, 0.5]
std = [0.45, 0.4, 0.6, 0.5]
[time]
t_end = 0.5
dt = 0.01
"#,
    )
    .unwrap()
    .build(std::path::Path::new("."))
    .unwrap()
}

#[test]
fn backward_solution_is_the_exact_adjoint_of_the_forward_scheme() {
    use fp_core::risk::{dot, BarrierScheme};
    let p = coupled_problem();
    let s = BarrierScheme::new(&p, 0.4).unwrap();
    let u = s.backward();
    let (umin, umax) = u
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    eprintln!("u in [{umin:.3e}, {umax:.6}]");
    let dv = s.grid.dv();
    // Several initial densities: the config's Gaussian and two single cells.
    let gauss = fp_core::solver::gaussian_density(&s.grid, p.initial_mean, p.initial_std);
    let mut worst = 0.0f64;
    for p0 in [
        gauss,
        {
            let mut v = vec![0.0; s.grid.cells()];
            v[s.grid.index([4, 10, 4, 8])] = 1.0 / dv;
            v
        },
        {
            let mut v = vec![0.0; s.grid.cells()];
            v[s.grid.index([2, 6, 5, 7])] = 1.0 / dv;
            v
        },
    ] {
        let fwd = s.forward(&p0);
        let adj = dv * dot(&u, &p0);
        eprintln!("forward {fwd:.15} adjoint {adj:.15}");
        assert!(fwd > 1e-3, "the test case should hit the barrier ({fwd})");
        worst = worst.max((fwd - adj).abs());
    }
    assert!(worst < 1e-12, "adjoint mismatch {worst:e}");
}

/// The backward solve, whose products go by the stages' diagonals, is bitwise the
/// same recursion written out with the compressed-column products.
#[test]
fn backward_solution_is_the_compressed_column_recursion_bitwise() {
    use fp_core::risk::BarrierScheme;
    let p = coupled_problem();
    let s = BarrierScheme::new(&p, 0.4).unwrap();
    let n = s.grid.cells();
    let (mut u, mut w) = (vec![0.0; n], vec![0.0; n]);
    for _ in 0..s.steps {
        s.velocity.matvec_transpose(&u, &mut w);
        for (a, b) in w.iter_mut().zip(&u) {
            *a = b + s.h * *a;
        }
        s.angle_k.matvec_transpose(&w, &mut u);
        for (a, f) in u.iter_mut().zip(&s.outflow) {
            *a += s.h * f;
        }
        if let Some(ah) = &s.angle_h {
            std::mem::swap(&mut u, &mut w);
            ah.matvec_transpose(&w, &mut u);
        }
    }
    let got = s.backward();
    assert!(u.iter().any(|&v| v > 0.1), "the barrier is reached");
    for (c, (a, b)) in got.iter().zip(&u).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "cell {c}");
    }
}

#[test]
fn backward_risk_at_five_states_matches_forward_solves_and_mc() {
    use fp_core::risk::{dot, BarrierScheme};
    let base = knee_problem(2.25, 0.5, 0.3, 1.0);
    let level = 0.5;
    let s = BarrierScheme::new(&base, level).unwrap();
    let u = s.backward();
    let dv = s.grid.dv();
    let starts = [[0.0, 0.6], [0.2, 0.0], [-0.3, 1.2], [0.3, 0.5], [0.1, -0.4]];
    for (k, [th, w]) in starts.into_iter().enumerate() {
        let mut p = base.clone();
        p.initial_mean = [0.0, th, 0.0, w];
        p.initial_std = [0.3, 0.03, 0.3, 0.1];
        let p0 = fp_core::solver::gaussian_density(&s.grid, p.initial_mean, p.initial_std);
        let backward = dv * dot(&u, &p0);
        let forward = fp_exceedance(&p, &[level])[0];
        let mc = mc_exceedance(&p, &[level], 100_000, 11 + k as u64, 5)[0];
        eprintln!("start ({th}, {w}): backward {backward:.4}  forward {forward:.4}  MC {mc:.4}");
        assert!((backward - forward).abs() < 0.002, "backward vs forward");
        assert!((backward - mc).abs() < 0.01, "backward vs MC");
    }
}
