//! Spectral analysis against exact answers (docs/method.md, "Exact answers"): the OU
//! generator's eigenvalues `{ sum_i n_i mu_i }` and its Gaussian stationary measure;
//! conservation and sign structure of the assembled operator; LU, propagator and long-time
//! solve agreeing on the two-link stationary measure.

use fp_core::config::Config;
use fp_core::spectral::eigen::{eigen_shift_invert, stationary_lu};
use fp_core::spectral::{
    assemble, assemble_with, propagator::Propagator, rest_cell, GeneratorScheme,
};

fn ou_1dof(n: usize) -> fp_core::problem::Problem {
    Config::from_toml_str(&format!(
        r#"
[grid]
n = [{n}, {n}]
omega = [-4.0, 4.0]
[model]
kind = "linear"
stiffness = [4.0]
damping = [0.8]
[noise]
kind = "white"
diffusion = 0.4
[initial]
kind = "gaussian"
mean = [0.0, 0.0]
std = [0.3, 0.6]
[time]
t_end = 1.0
dt = 0.01
"#
    ))
    .unwrap()
    .build(std::path::Path::new("."))
    .unwrap()
}

#[test]
fn generator_conserves_mass_and_has_metzler_structure_without_cross_term() {
    let p = ou_1dof(24);
    // The second-order generator conserves mass too, and its only negative off-diagonal
    // entries are the angle flux's two documented taps along theta.
    let l3 = assemble(&p);
    let cs3 = l3.column_sums();
    let scale3 = l3.val.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(cs3.iter().all(|s| s.abs() < 1e-12 * scale3));
    let g = &p.grid;
    let nw = g.n[2];
    for c in 0..l3.n {
        for k in l3.col_ptr[c]..l3.col_ptr[c + 1] {
            let (r, v) = (l3.row_idx[k], l3.val[k]);
            if r != c && v < 0.0 {
                let (ic, jc) = (c / nw, c % nw);
                let (ir, jr) = (r / nw, r % nw);
                assert_eq!(jr, jc, "negative entry off the theta line at ({r}, {c})");
                let u = g.centre(fp_core::Axis::OmegaH, jc);
                let step = (ir as isize - ic as isize).rem_euclid(g.n[0] as isize);
                let (down1, up2) = if u > 0.0 {
                    (g.n[0] as isize - 1, 2)
                } else {
                    (1, g.n[0] as isize - 2)
                };
                assert!(step == down1 || step == up2, "step {step} for u = {u}");
                let rate = u.abs() / g.d[0];
                let w = if step == down1 { 1.0 / 3.0 } else { 1.0 / 6.0 };
                assert!((v + w * rate).abs() < 1e-12 * rate, "{v} vs {}", -w * rate);
            }
        }
    }
    let l = assemble_with(&p, GeneratorScheme::Upwind);
    let cs = l.column_sums();
    let scale = l.val.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        cs.iter().all(|s| s.abs() < 1e-12 * scale),
        "column sums {:?}",
        cs.iter().fold(0.0f64, |m, v| m.max(v.abs()))
    );
    for c in 0..l.n {
        for k in l.col_ptr[c]..l.col_ptr[c + 1] {
            let (r, v) = (l.row_idx[k], l.val[k]);
            if r == c {
                assert!(v <= 0.0);
            } else {
                assert!(v >= 0.0, "negative off-diagonal {v} at ({r}, {c})");
            }
        }
    }
}

/// Largest relative error of the stationary variances of theta and omega on the 1-DOF OU,
/// and the negative mass of the stationary vector.
fn ou_stationary_errors(n: usize, scheme: GeneratorScheme) -> (f64, f64) {
    // Stationary covariance of theta'' = -k theta - g omega + noise: var(theta) = D/(g k),
    // var(omega) = D/g.
    let p = ou_1dof(n);
    let l = assemble_with(&p, scheme);
    let (st, res) = stationary_lu(&l, p.grid.dv(), rest_cell(&p)).unwrap();
    assert!(res < 1e-12, "residual {res}");
    let g = &p.grid;
    let (mut m2t, mut m2w, mut mass) = (0.0, 0.0, 0.0);
    for i in 0..g.n[0] {
        for j in 0..g.n[2] {
            let v = st[g.index([i, 0, j, 0])] * g.dv();
            let (t, w) = (
                g.centre(fp_core::Axis::ThetaH, i),
                g.centre(fp_core::Axis::OmegaH, j),
            );
            mass += v;
            m2t += v * t * t;
            m2w += v * w * w;
        }
    }
    assert!((mass - 1.0).abs() < 1e-12);
    let (vt, vw) = (0.4 / (0.8 * 4.0), 0.4 / 0.8);
    let neg = st.iter().map(|v| (-v).max(0.0)).sum::<f64>() * g.dv();
    eprintln!(
        "n = {n} {scheme:?}: var theta {:+.4e}, var omega {:+.4e}",
        (m2t - vt) / vt,
        (m2w - vw) / vw
    );
    (((m2t - vt) / vt).abs().max(((m2w - vw) / vw).abs()), neg)
}

#[test]
fn ou_stationary_measure_is_the_exact_gaussian() {
    // The second-order generator (the default): within 1 % at 64 cells.
    let r: Vec<(f64, f64)> = [64usize, 128, 256]
        .iter()
        .map(|&n| ou_stationary_errors(n, GeneratorScheme::SecondOrder))
        .collect();
    let errs: Vec<f64> = r.iter().map(|e| e.0).collect();
    let orders: Vec<f64> = errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    eprintln!(
        "OU stationary variance errors, second order, 64/128/256 cells: {r:?}; orders {orders:?}"
    );
    assert!(errs[1] < 0.01, "{errs:?}");
    assert!(orders.iter().all(|&o| o > 1.9), "orders {orders:?}");
    assert!(r.iter().all(|e| e.1 < 1e-5), "negative mass {r:?}");
    // Upwind: first order, non-negative, and far less accurate.
    let mut errs = Vec::new();
    for n in [64usize, 128, 256] {
        let (e, neg) = ou_stationary_errors(n, GeneratorScheme::Upwind);
        assert!(neg == 0.0, "upwind stationary measure is non-negative");
        errs.push(e);
    }
    eprintln!("OU stationary variance errors, upwind, 64/128/256 cells: {errs:?}");
    assert!(
        errs[1] < errs[0] && errs[2] < errs[1] && errs[2] < 0.12,
        "{errs:?}"
    );
}

/// Largest distance of the computed eigenvalues to the six leading OU lattice points
/// `{n1 mu + n2 conj(mu)}`, at each cell count.
fn ou_eigenvalue_errors(ns: &[usize], scheme: GeneratorScheme) -> Vec<f64> {
    // mu = (-g +- sqrt(g^2 - 4k)) / 2 = -0.4 +- 1.96 i.
    let w = (16.0f64 - 0.64).sqrt() / 2.0;
    let exact = [
        (0.0, 0.0),
        (-0.4, w),
        (-0.4, -w),
        (-0.8, 0.0),
        (-0.8, 2.0 * w),
        (-0.8, -2.0 * w),
    ];
    ns.iter()
        .map(|&n| {
            let p = ou_1dof(n);
            let l = assemble_with(&p, scheme);
            let (pairs, conv) = eigen_shift_invert(&l, 20, 0.05, 1e-10).unwrap();
            assert!(conv >= 6, "converged {conv}");
            let mut err: f64 = 0.0;
            for &(re, im) in &exact {
                let d = pairs
                    .iter()
                    .map(|q| ((q.re - re).powi(2) + (q.im - im).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min);
                err = err.max(d);
            }
            let res = pairs.iter().take(6).map(|q| q.residual).fold(0.0, f64::max);
            eprintln!("{scheme:?} n = {n}: eigenvalue error {err:.3e}, residual {res:.2e}");
            assert!(res < 1e-6, "residual {res}");
            err
        })
        .collect()
}

#[test]
fn ou_eigenvalues_match_the_lattice_and_converge() {
    // Upwind: first order.
    let e = ou_eigenvalue_errors(&[48, 96, 192], GeneratorScheme::Upwind);
    assert!(e[1] < e[0] && e[2] < e[1], "not converging: {e:?}");
    assert!(e[2] < 0.06, "eigenvalue error {e:?}");
    // Second order or better, and 20-1000x more accurate at the same cells.
    let e2 = ou_eigenvalue_errors(&[48, 96], GeneratorScheme::SecondOrder);
    let order = (e2[0] / e2[1]).log2();
    eprintln!("second-order generator: observed eigenvalue order {order:.2}");
    assert!(order > 2.0 && e2[0] < 2e-3 && e2[1] < 1e-5, "{e2:?}");
}

#[test]
fn propagator_stationary_measure_agrees_with_lu() {
    let p = ou_1dof(32);
    let l = assemble(&p);
    let (st, _) = stationary_lu(&l, p.grid.dv(), rest_cell(&p)).unwrap();
    let prop = Propagator::new(&p, 0.02);
    let p0 = vec![1.0 / (p.grid.cells() as f64 * p.grid.dv()); p.grid.cells()];
    let (sp, it, ch) = prop.stationary(p0, 1e-12, 20000);
    let l1: f64 = st.iter().zip(&sp).map(|(a, b)| (a - b).abs()).sum::<f64>() * p.grid.dv();
    eprintln!("propagator: {it} iterations, last change {ch:.2e}, L1 to LU {l1:.3e}");
    assert!(ch < 1e-12);
    // Splitting error O(dt) separates the two discrete stationary measures.
    assert!(l1 < 0.02, "L1 {l1}");
}

/// The propagator keeps its Chang–Cooper factorizations between applications: an
/// application that reuses them is bitwise that of a fresh propagator.
#[test]
fn propagator_reuses_its_factorizations_bitwise() {
    let p = two_link(6, 0.1);
    let kept = Propagator::new(&p, 0.01);
    let n = p.grid.cells();
    let x: Vec<f64> = (0..n)
        .map(|i| 1.0 + ((i * 7919) % 101) as f64 / 50.0)
        .collect();
    let (mut y, mut buf) = (vec![0.0; n], Vec::new());
    for _ in 0..3 {
        kept.step(&x, &mut y, &mut buf);
    }
    let mut fresh = vec![0.0; n];
    Propagator::new(&p, 0.01).step(&x, &mut fresh, &mut buf);
    assert!(y
        .iter()
        .zip(&fresh)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

fn two_link(n: usize, t_end: f64) -> fp_core::problem::Problem {
    two_link_config(n, t_end)
        .build(std::path::Path::new("."))
        .unwrap()
}

fn two_link_config(n: usize, t_end: f64) -> Config {
    Config::from_toml_str(&format!(
        r#"
[grid]
n = [{n}, {n}, 8, 8]
omega_h = [-2.0, 2.0]
omega_k = [-3.0, 3.0]
[model]
kind = "two_link"
preset = "adult"
hip = {{ damping = 2.0 }}
knee = {{ valve = 0.5, flexion_damping = [1.0, 3.0], extension_damping = [1.0, 3.0] }}
[noise]
kind = "white"
torque_std = [0.3, 0.1]
[initial]
kind = "gaussian"
mean = [0.0, 0.0, 0.0, 0.0]
std = [0.2, 0.2, 0.5, 0.5]
[time]
t_end = {t_end}
dt = 0.01
save_every = {t_end}
limiter = "upwind"
"#
    ))
    .unwrap()
}

/// Two-link leg with noise and damping: the stationary measure from the LU route, from
/// the matrix-free propagator and from a long-time solve of the splitting solver (upwind
/// limiter, so the same linear scheme) agree. The splitting's fixed point differs from
/// the generator's null vector at first order in dt, so the propagator is run at a
/// ladder of steps and must converge to the LU measure.
#[test]
fn two_link_stationary_measure_from_lu_propagator_and_long_solve_agree() {
    let p = two_link(12, 12.0);
    let l = assemble(&p);
    let cs = l.column_sums();
    let scale = l.val.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(
        cs.iter().all(|s| s.abs() < 1e-11 * scale),
        "two-link columns must sum to zero"
    );
    let dv = p.grid.dv();
    let (st, res) = stationary_lu(&l, dv, rest_cell(&p)).unwrap();
    assert!(res < 1e-10, "LU residual {res}");
    // The central cross term is not monotone: the measure may dip below zero a little.
    let neg: f64 = st.iter().map(|v| (-v).max(0.0)).sum::<f64>() * dv;
    eprintln!("two-link LU stationary: negative mass {neg:.2e}");
    assert!(neg < 0.01, "negative mass {neg}");
    let l1 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() * dv;
    let p0 = fp_core::solver::gaussian_density(&p.grid, p.initial_mean, p.initial_std);
    let mut errs = Vec::new();
    for dt in [0.01, 0.005, 0.0025] {
        let (sp, _, ch) = Propagator::new(&p, dt).stationary(p0.clone(), 1e-12, 200_000);
        assert!(ch < 1e-12);
        errs.push(l1(&st, &sp));
    }
    let order = (errs[0] / errs[2]).log2() / 2.0;
    // The long-time solve (its own renormalized steps) at the finest dt.
    let mut c = two_link_config(12, 12.0);
    c.time.dt = 0.0025;
    let ps = c.build(std::path::Path::new(".")).unwrap();
    let mut last = Vec::new();
    let mut on_frame = |f: &fp_core::run::Frame| -> fp_core::Result<()> {
        last = f.obs.p_theta.clone();
        Ok(())
    };
    fp_core::run::solve(&ps, &mut on_frame, &mut |_| {
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    let g = &p.grid;
    let (nh, nk, nwh, nwk) = (g.n[0], g.n[1], g.n[2], g.n[3]);
    let mut marg = vec![0.0; nh * nk];
    for a in 0..nh {
        for b in 0..nk {
            for i in 0..nwh {
                for j in 0..nwk {
                    marg[a * nk + b] += st[g.index([a, b, i, j])] * g.d[2] * g.d[3];
                }
            }
        }
    }
    let lu_solve: f64 = marg
        .iter()
        .zip(&last)
        .map(|(x, y)| (x - y).abs())
        .sum::<f64>()
        * g.d[0]
        * g.d[1];
    eprintln!("two-link stationary: L1(LU, propagator) at dt = 0.01/0.005/0.0025: {errs:?} (rate {order:.2}); L1(LU, 12 s solve at dt = 0.0025) of p_theta {lu_solve:.2e}");
    // The distance falls with dt toward a floor (~0.015 here) set by the velocity-wall
    // cells, where the assembled cross term is conservative and the solver's is the
    // truncated (mass-leaking, renormalized) stencil; the interior stencils are the same.
    assert!(
        errs[0] > errs[1] && errs[1] > errs[2],
        "propagator -> LU: {errs:?}"
    );
    assert!(errs[2] < 0.03, "{errs:?}");
    assert!(lu_solve < 0.01, "LU vs long solve {lu_solve}");
}

#[test]
fn analyze_reports_gap_weyl_and_budget() {
    let p = ou_1dof(48);
    let r = fp_core::spectral::analyze(
        &p,
        &fp_core::spectral::SpectrumOptions {
            modes: 12,
            ..Default::default()
        },
    )
    .unwrap();
    let rep = &r.report;
    assert_eq!(rep.route, fp_core::spectral::Route::Lu);
    assert!(rep.converged >= 12);
    assert!(
        rep.eigenvalues[0][0].abs() < 1e-10,
        "leading eigenvalue {:?}",
        rep.eigenvalues[0]
    );
    // Gap: the slowest decay, Re mu = -0.4 (up to the grid error at 48 cells).
    assert!(
        (rep.spectral_gap - 0.4).abs() < 0.02,
        "gap {}",
        rep.spectral_gap
    );
    // Symmetric model: the stationary mean is 0.
    assert!(
        rep.stationary.mean.iter().all(|m| m.abs() < 1e-9),
        "{:?}",
        rep.stationary.mean
    );
    assert!(rep.weyl.exponent_fit.is_finite() && rep.weyl.exponent_predicted == 2.0);
    assert!(rep.mode_budget.modes_estimated >= rep.mode_budget.modes_counted as f64);
    // A grid whose LU cannot fit is refused before factoring: tests/cli.rs
    // (`spectrum_refuses_an_lu_that_cannot_fit`), in a child process, since the memory
    // limit is read from the environment and this binary runs tests in parallel.
}

/// The propagator route at a longer step: its eigenvalues are those of `exp(dt L)` for the
/// Lie-split upwind scheme, so they approach the assembled upwind generator's at first
/// order in `dt`, and a 5x longer step stays close.
#[test]
fn propagator_eigenvalues_approach_the_generator_at_first_order_in_dt() {
    use fp_core::spectral::{analyze, Route, SpectrumOptions};
    let p = ou_1dof(32);
    let l = assemble(&p);
    let (lu, _) = eigen_shift_invert(&l, 20, 0.05, 1e-12).unwrap();
    let mut errs = Vec::new();
    for dt in [0.01, 0.02, 0.05] {
        let opts = SpectrumOptions {
            route: Some(Route::Propagator),
            modes: 6,
            propagator_dt: Some(dt),
            ..Default::default()
        };
        let r = analyze(&p, &opts).unwrap().report;
        assert!(r.converged >= 6, "dt = {dt}: converged {}", r.converged);
        // Each of the propagator's five slowest modes against the nearest of the
        // generator's twenty.
        let err = r
            .eigenvalues
            .iter()
            .take(5)
            .map(|e| {
                lu.iter()
                    .map(|q| ((e[0] - q.re).powi(2) + (e[1] - q.im).powi(2)).sqrt())
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max);
        errs.push(err);
    }
    let order = (errs[2] / errs[0]).ln() / 5f64.ln();
    eprintln!("propagator vs assembled generator, five leading eigenvalues, dt = 0.01 / 0.02 / 0.05: {errs:?}, order {order:.2}");
    assert!(errs[0] < errs[1] && errs[1] < errs[2], "{errs:?}");
    assert!((0.8..1.3).contains(&order), "order {order}");
}

/// Krylov–Schur on `m` propagator steps per application finds the eigenpairs of one step:
/// on the OU at 32 cells with a 0.01 s step, `m` = 1 (the span of one step), 10 (the
/// default span) and 25 give the same six leading eigenvalues (measured: within 9e-10
/// 1/s), each with a residual of one step `P` below 2e-10 (measured 4e-11), and the
/// report says which `m` ran.
#[test]
fn krylov_on_propagator_powers_finds_the_eigenpairs_of_one_step() {
    use fp_core::spectral::{analyze, krylov_steps, Route, SpectrumOptions, DEFAULT_KRYLOV_SPAN};
    let p = ou_1dof(32);
    let dt = 0.01;
    assert_eq!(krylov_steps(dt, DEFAULT_KRYLOV_SPAN), 10);
    assert_eq!(krylov_steps(dt, 0.0), 1);
    assert_eq!(krylov_steps(dt, f64::NAN), 1);
    let mut runs = Vec::new();
    for (span, m) in [(dt, 1), (DEFAULT_KRYLOV_SPAN, 10), (0.25, 25)] {
        let opts = SpectrumOptions {
            route: Some(Route::Propagator),
            modes: 6,
            propagator_dt: Some(dt),
            krylov_span: span,
            ..Default::default()
        };
        let r = analyze(&p, &opts).unwrap().report;
        assert_eq!(r.krylov_steps, Some(m));
        assert!(r.converged >= 6, "m = {m}: converged {}", r.converged);
        for (k, res) in r.residuals.iter().take(6).enumerate() {
            assert!(*res < 2e-10, "m = {m}, pair {k}: residual {res:e}");
        }
        runs.push(r.eigenvalues);
    }
    for (m, ev) in [(10, &runs[1]), (25, &runs[2])] {
        for (k, (a, b)) in runs[0].iter().zip(ev.iter()).take(6).enumerate() {
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!(d < 5e-9, "m = {m}, eigenvalue {k}: {a:?} vs {b:?} ({d:e})");
        }
    }
}

/// The propagator route's stationary measure is the power iteration started from the
/// Krylov–Schur vector of the eigenvalue nearest 0: it stops after a step or two, at the
/// same measure as the power iteration from the Gaussian (OU, 32 cells, dt = 0.01 s;
/// measured: L1 1.7e-8 apart, the latter's own error at its stopping change of 1e-10).
#[test]
fn propagator_route_stationary_measure_is_the_power_iterations() {
    use fp_core::spectral::{analyze, Route, SpectrumOptions};
    let p = ou_1dof(32);
    let dt = 0.01;
    let opts = SpectrumOptions {
        route: Some(Route::Propagator),
        modes: 4,
        propagator_dt: Some(dt),
        ..Default::default()
    };
    let res = analyze(&p, &opts).unwrap();
    let st = &res.report.stationary;
    let prop = Propagator::new(&p, dt);
    let p0 = fp_core::solver::gaussian_density(&p.grid, p.initial_mean, p.initial_std);
    let (power, it, ch) = prop.stationary(p0, 1e-10, 200_000);
    let dv = p.grid.dv();
    let l1: f64 = res
        .stationary
        .iter()
        .zip(&power)
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        * dv;
    eprintln!(
        "stationary: {} steps from the Krylov vector (change {:.1e}), {it} from the Gaussian (change {ch:.1e}); L1 apart {l1:.1e}",
        st.iterations, st.residual
    );
    assert!(st.iterations <= 2, "{} power steps", st.iterations);
    assert!(st.residual < 1e-10, "{}", st.residual);
    assert!(it > 100, "{it}");
    assert!(l1 < 1e-7, "L1 {l1:e}");
}
