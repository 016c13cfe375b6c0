//! The `high_order` scheme and angle windows against exact answers: each new operator's
//! conservation, positivity and order; the full scheme on the linear oscillator (2D
//! subsystem and 4D) with asserted errors and observed orders; exits through a window
//! against the closed-form crossing probability; thread-count determinism.

use crate::common;

use std::sync::Arc;

use common::{case_1dof, case_4d, Case, FreeFlightWindow};

use fp_core::exact::max_rel_variance_error;
use fp_core::operator::cross_diffusion::{
    cross_diffusion_diagonal, split_cross_diffusion, CrossSplit,
};
use fp_core::operator::diffusion::{diffuse_implicit, DiffusionWork};
use fp_core::operator::drift_advection::{advect_drift, DriftWork};
use fp_core::operator::remap::{remap_lanes, RemapWork};
use fp_core::problem::SaveSchedule;
use fp_core::scheme::{Scheme, SchemeParams, Splitting};
use fp_core::solver::{gaussian_cell_averages, initial_gaussian, Solver};
use fp_core::{Axis, Grid};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn sum(v: &[f64]) -> f64 {
    v.iter().sum()
}

/// Random non-negative data with some exact zeros and sharp jumps (the hard case for
/// positivity).
fn rough(rng: &mut StdRng, len: usize) -> Vec<f64> {
    (0..len)
        .map(|_| {
            if rng.random_bool(0.3) {
                0.0
            } else {
                rng.random_range(0.0..1.0f64).powi(3)
            }
        })
        .collect()
}

#[test]
fn remap_conserves_mass_keeps_positivity_any_courant() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut w = RemapWork::default();
    for &(n, nb) in &[(7usize, 1usize), (16, 5), (33, 8)] {
        for _ in 0..20 {
            let mut p = rough(&mut rng, n * nb);
            let c: Vec<f64> = (0..nb).map(|_| rng.random_range(-3.7..3.7)).collect();
            let m0 = sum(&p);
            let e = remap_lanes(&mut p, n, nb, &c, true, &mut w);
            assert_eq!(e, [0.0, 0.0]);
            assert!(p.iter().all(|&v| v >= 0.0), "negative after remap");
            assert!(
                (sum(&p) - m0).abs() <= 1e-13 * m0.max(1.0),
                "mass {m0} -> {}",
                sum(&p)
            );
            // Window: what is inside plus what left equals what was there.
            let mut q = rough(&mut rng, n * nb);
            let m0 = sum(&q);
            let e = remap_lanes(&mut q, n, nb, &c, false, &mut w);
            assert!(q.iter().all(|&v| v >= 0.0));
            assert!(e[0] >= 0.0 && e[1] >= 0.0);
            assert!((sum(&q) + e[0] + e[1] - m0).abs() <= 1e-13 * m0.max(1.0));
        }
    }
}

#[test]
fn remap_integer_courant_is_the_exact_shift_and_window_exits_are_the_cells_shifted_out() {
    let n = 10;
    let p0: Vec<f64> = (0..n).map(|i| (i * i) as f64).collect();
    let mut w = RemapWork::default();
    let mut p = p0.clone();
    remap_lanes(&mut p, n, 1, &[3.0], true, &mut w);
    for i in 0..n {
        assert_eq!(p[i], p0[(i + n - 3) % n]);
    }
    let mut q = p0.clone();
    let e = remap_lanes(&mut q, n, 1, &[-2.0], false, &mut w);
    assert_eq!(e, [p0[0] + p0[1], 0.0]);
    assert_eq!(&q[..n - 2], &p0[2..]);
    assert_eq!(&q[n - 2..], &[0.0, 0.0]);
}

/// Once around the circle with a fractional Courant number: error against the initial
/// smooth profile (cell averages of 2 + sin) falls at third order.
#[test]
fn remap_is_third_order_on_smooth_data() {
    let mut errs = Vec::new();
    for n in [32usize, 64, 128] {
        let h = 1.0 / n as f64;
        let avg = |i: usize| {
            let (a, b) = (i as f64 * h, (i + 1) as f64 * h);
            let tau = 2.0 * std::f64::consts::PI;
            2.0 + ((tau * a).cos() - (tau * b).cos()) / (tau * h)
        };
        let p0: Vec<f64> = (0..n).map(avg).collect();
        let mut p = p0.clone();
        let c = 0.37;
        let steps = (n as f64 / c).round() as usize;
        let c = n as f64 / steps as f64;
        let mut w = RemapWork::default();
        for _ in 0..steps {
            remap_lanes(&mut p, n, 1, &[c], true, &mut w);
        }
        let e: f64 = p.iter().zip(&p0).map(|(a, b)| (a - b).abs()).sum::<f64>() * h;
        errs.push(e);
    }
    let o1 = (errs[0] / errs[1]).log2();
    let o2 = (errs[1] / errs[2]).log2();
    eprintln!("remap L1 errors {errs:?}, orders {o1:.2} {o2:.2}");
    let declared = fp_core::operator::remap::SPACE_ORDER;
    assert!(
        o1 > declared - 0.3 && o2 > declared - 0.3,
        "orders {o1} {o2} ({errs:?})"
    );
}

#[test]
fn drift_advection_conserves_mass_and_positivity_with_variable_drift() {
    let mut rng = StdRng::seed_from_u64(2);
    let mut w = DriftWork::default();
    for &(n, nb) in &[(5usize, 1usize), (24, 3), (40, 8)] {
        for _ in 0..20 {
            let mut p = rough(&mut rng, n * nb);
            let b: Vec<f64> = (0..(n + 1) * nb)
                .map(|_| rng.random_range(-30.0..30.0))
                .collect();
            let m0 = sum(&p);
            let ns = advect_drift(&mut p, n, nb, &b, 0.1, 0.02, &mut w);
            assert!(ns >= 1);
            assert!(
                p.iter().all(|&v| v >= 0.0),
                "negative after drift advection"
            );
            assert!((sum(&p) - m0).abs() <= 1e-13 * m0.max(1.0));
        }
    }
}

/// Translation of a smooth bump by a constant drift away from the walls: second order in
/// time and space combined (SSP-RK2 with a third-order reconstruction).
#[test]
fn drift_advection_converges_at_second_order() {
    let mut errs = Vec::new();
    for n in [50usize, 100, 200] {
        let (lo, hi) = (-5.0f64, 5.0f64);
        let dw = (hi - lo) / n as f64;
        let bump = |x: f64| (-(x * x) / 0.5).exp();
        let avg = |i: usize, shift: f64| {
            // 4-point Gauss average over the cell.
            let c = lo + (i as f64 + 0.5) * dw;
            let g = [0.861_136_311_594_052_6, 0.339_981_043_584_856_3];
            let wts = [0.347_854_845_137_453_9, 0.652_145_154_862_546_1];
            let mut s = 0.0;
            for k in 0..2 {
                for sg in [-1.0, 1.0] {
                    s += wts[k] * bump(c + sg * g[k] * 0.5 * dw - shift);
                }
            }
            0.5 * s
        };
        let mut p: Vec<f64> = (0..n).map(|i| avg(i, -1.0)).collect();
        let b = vec![2.0; n + 1];
        let mut w = DriftWork::default();
        let dt = 0.5 * dw; // Courant 1 in total, sub-cycled to 0.8 inside.
        let steps = (1.0 / dt).round() as usize;
        for _ in 0..steps {
            advect_drift(&mut p, n, 1, &b, dw, dt, &mut w);
        }
        let t = steps as f64 * dt;
        let e: f64 = (0..n)
            .map(|i| (p[i] - avg(i, -1.0 + 2.0 * t)).abs())
            .sum::<f64>()
            * dw;
        errs.push(e);
    }
    let o = (errs[1] / errs[2]).log2();
    eprintln!("drift advection L1 errors {errs:?}, order {o:.2}");
    use fp_core::operator::drift_advection::{SPACE_ORDER, TIME_ORDER};
    assert!(
        o > SPACE_ORDER.min(TIME_ORDER) - 0.2,
        "order {o} ({errs:?})"
    );
}

#[test]
fn implicit_diffusion_conserves_mass_and_positivity_for_any_dt() {
    let mut rng = StdRng::seed_from_u64(3);
    let mut w = DiffusionWork::default();
    for &(n, nb) in &[(3usize, 2usize), (20, 4), (64, 8)] {
        for &dt in &[1e-4, 1e-2, 1.0, 1e3] {
            let mut p = rough(&mut rng, n * nb);
            let d: Vec<f64> = (0..(n + 1) * nb)
                .map(|_| rng.random_range(0.0..2.0))
                .collect();
            let m0 = sum(&p);
            diffuse_implicit(&mut p, n, nb, &d, 0.1, dt, &mut w);
            assert!(p.iter().all(|&v| v >= 0.0), "negative at dt = {dt}");
            // Round-off of the Thomas sweep grows with the stiffness dt D / dw^2 (2e5 at
            // the largest step, where 2.5e-12 relative is measured).
            let stiff = (dt * 2.0 / (0.1 * 0.1)).max(100.0);
            let tol = 1e-15 * stiff * m0.max(1.0);
            assert!(
                (sum(&p) - m0).abs() <= tol,
                "mass at dt = {dt}: {} -> {}",
                m0,
                sum(&p)
            );
        }
    }
}

/// The discrete cosine mode `cos(pi k (i + 1/2) / n)` is an eigenvector of the
/// zero-flux central Laplacian; Crank–Nicolson must reproduce its decay
/// `exp(lambda_h t)` at second order in `dt`.
#[test]
fn crank_nicolson_diffusion_is_second_order_in_time() {
    let n = 40;
    let dw = 0.1;
    let dcoef = 0.3;
    let k = 3.0;
    let lam_h =
        -4.0 * dcoef / (dw * dw) * (std::f64::consts::PI * k / (2.0 * n as f64)).sin().powi(2);
    let mode: Vec<f64> = (0..n)
        .map(|i| (std::f64::consts::PI * k * (i as f64 + 0.5) / n as f64).cos())
        .collect();
    let d = vec![dcoef; n + 1];
    let t = 0.5;
    let mut errs = Vec::new();
    for steps in [10usize, 20, 40] {
        let dt = t / steps as f64;
        let mut p: Vec<f64> = mode.iter().map(|m| 1.0 + 0.5 * m).collect();
        let mut w = DiffusionWork::default();
        for _ in 0..steps {
            diffuse_implicit(&mut p, n, 1, &d, dw, dt, &mut w);
        }
        let amp = 0.5 * (lam_h * t).exp();
        let e = (0..n)
            .map(|i| (p[i] - 1.0 - amp * mode[i]).abs())
            .fold(0.0, f64::max);
        errs.push(e);
    }
    let o = (errs[1] / errs[2]).log2();
    eprintln!("Crank-Nicolson errors {errs:?}, order {o:.2}");
    let declared = fp_core::operator::diffusion::TIME_ORDER;
    assert!(o > declared - 0.1, "order {o} ({errs:?})");
}

fn split_for(
    nwh: usize,
    nwk: usize,
    d33: f64,
    d34: f64,
    d44: f64,
    dwh: f64,
    dwk: f64,
) -> (CrossSplit, Vec<f64>, Vec<f64>) {
    let mut bh = vec![0.0; (nwh + 1) * nwk];
    let mut dh = vec![d33; (nwh + 1) * nwk];
    let mut bk = vec![0.0; (nwk + 1) * nwh];
    let mut dk = vec![d44; (nwk + 1) * nwh];
    let d = vec![d34; nwh * nwk];
    let mut s = CrossSplit::default();
    split_cross_diffusion(
        nwh, nwk, &d, &mut bh, &mut dh, &mut bk, &mut dk, dwh, dwk, &mut s,
    );
    (s, dh, dk)
}

#[test]
fn diagonal_cross_diffusion_conserves_mass_and_positivity() {
    let mut rng = StdRng::seed_from_u64(4);
    let mut work = Vec::new();
    for &d34 in &[0.1, -0.2] {
        let (s, dh, dk) = split_for(13, 9, 0.4, d34, 0.3, 0.2, 0.25);
        assert_eq!(s.violations, 0);
        // Reduced axis coefficients: D33 - |D34| dwh/dwk and D44 - |D34| dwk/dwh.
        assert!((dh[13] - (0.4 - d34.abs() * 0.2 / 0.25)).abs() < 1e-15);
        assert!((dk[9 * 2] - (0.3 - d34.abs() * 0.25 / 0.2)).abs() < 1e-15);
        for &dt in &[1e-3, 0.05, 2.0] {
            let mut p = rough(&mut rng, 13 * 9);
            let m0 = sum(&p);
            let ns = cross_diffusion_diagonal(&mut p, 13, 9, &s, 0.2, 0.25, dt, &mut work);
            assert!(ns >= 1);
            assert!(p.iter().all(|&v| v >= 0.0), "negative at dt = {dt}");
            assert!((sum(&p) - m0).abs() <= 1e-13 * m0.max(1.0));
        }
    }
    // Too strong a correlation for the cell aspect ratio: capped, the rest reported.
    let (s, dh, _) = split_for(6, 6, 0.1, 0.3, 0.3, 0.2, 0.2);
    assert_eq!(s.violations, 36);
    assert!(dh.iter().skip(6).take(5 * 6).all(|&v| v >= 0.0));
    assert!(s.residual.iter().all(|&r| (r - 0.2).abs() < 1e-15));
}

/// The split operator (reduced axis diffusions + diagonal) applied to a smooth Gaussian
/// equals `D33 p_hh + 2 D34 p_hk + D44 p_kk` to second order in the cell size.
#[test]
fn cross_splitting_is_consistent_at_second_order() {
    let (d33, d34, d44) = (0.4, 0.1, 0.3);
    let mut errs = Vec::new();
    for n in [20usize, 40, 80] {
        let (lo, hi) = (-4.0, 4.0);
        let dw = (hi - lo) / n as f64;
        let (s, dh, dk) = split_for(n, n, d33, d34, d44, dw, dw);
        let x = |i: usize| lo + (i as f64 + 0.5) * dw;
        let g = |a: f64, b: f64| (-(a * a + a * b + b * b) / 1.5).exp();
        let p: Vec<f64> = (0..n * n).map(|c| g(x(c / n), x(c % n))).collect();
        // Applied operator: diagonal stage increment + reduced axis Laplacians.
        let dt = 1e-7;
        let mut q = p.clone();
        let mut work = Vec::new();
        cross_diffusion_diagonal(&mut q, n, n, &s, dw, dw, dt, &mut work);
        let mut err: f64 = 0.0;
        for i in 2..n - 2 {
            for j in 2..n - 2 {
                let c = i * n + j;
                let lap_h = (dh[(i + 1) * n + j] * (p[c + n] - p[c])
                    - dh[i * n + j] * (p[c] - p[c - n]))
                    / (dw * dw);
                let lap_k = (dk[(j + 1) * n + i] * (p[c + 1] - p[c])
                    - dk[j * n + i] * (p[c] - p[c - 1]))
                    / (dw * dw);
                let applied = (q[c] - p[c]) / dt + lap_h + lap_k;
                // Exact second derivatives of g = exp(-Q / 1.5), Q = a^2 + ab + b^2.
                let (a, b) = (x(i), x(j));
                let (qa, qb) = ((2.0 * a + b) / 1.5, (a + 2.0 * b) / 1.5);
                let gv = g(a, b);
                let gaa = gv * (qa * qa - 2.0 / 1.5);
                let gbb = gv * (qb * qb - 2.0 / 1.5);
                let gab = gv * (qa * qb - 1.0 / 1.5);
                let exact = d33 * gaa + 2.0 * d34 * gab + d44 * gbb;
                err = err.max((applied - exact).abs());
            }
        }
        errs.push(err);
    }
    let o = (errs[1] / errs[2]).log2();
    eprintln!("cross splitting consistency errors {errs:?}, order {o:.2}");
    let declared = fp_core::operator::cross_diffusion::SPACE_ORDER;
    assert!(o > declared - 0.2, "order {o} ({errs:?})");
}

fn params(scheme: Scheme) -> SchemeParams {
    SchemeParams {
        scheme,
        splitting: Splitting::Strang,
        ..Default::default()
    }
}

/// (max relative variance error, min density, max mass error) at `t_end`.
fn run_case(case: &Case, grid: Grid, dt: f64, scheme: Scheme) -> (f64, f64, f64) {
    run_case_with(case, grid, dt, scheme, false)
}

/// [`run_case`], with `joined` the steps taken as one run that reads the density only at
/// `t_end` ([`Solver::run`]: the Strang steps' angle half steps joined), else step by step.
fn run_case_with(
    case: &Case,
    grid: Grid,
    dt: f64,
    scheme: Scheme,
    joined: bool,
) -> (f64, f64, f64) {
    let p0 = initial_gaussian(&grid, case.mean, case.std, scheme);
    let mut s = Solver::new(
        grid.clone(),
        Arc::new(case.model.clone()),
        params(scheme),
        dt,
        p0,
    );
    let n = (case.t_end / dt).round() as usize;
    advance(&mut s, n, joined);
    let obs = s.observables();
    let (_, c) = case.exact_moments();
    let active = [0, 1, 2, 3].map(|a| grid.n[a] > 1);
    let diag = s.diagnostics();
    (
        max_rel_variance_error(&obs.cov, &c, active),
        diag.min_density,
        diag.max_abs_error_before_renorm,
    )
}

/// `n` steps of `s`: one [`Solver::run`] that reads the density only at the end (its
/// Strang steps' angle half steps joined) when `joined`, else `n` whole steps.
fn advance(s: &mut Solver, n: usize, joined: bool) {
    if joined {
        let schedule = SaveSchedule {
            n_steps: n,
            every: n,
            dt: s.dt(),
        };
        let mut on_step = |_: &fp_core::solver::StepInfo| std::ops::ControlFlow::Continue(());
        s.run(schedule, None, &mut |_| Ok(()), &mut on_step)
            .unwrap();
    } else {
        for _ in 0..n {
            s.step().unwrap();
        }
    }
}

/// Declared order of the `high_order` scheme in space ([`Scheme::space_order`]), and how far
/// below it an observed slope may fall (pre-asymptotic range).
const DECLARED_SPACE_ORDER: f64 = Scheme::HighOrder.space_order();
const ORDER_MARGIN: f64 = 0.3;

#[test]
fn high_order_1dof_beats_the_paper_scheme_and_converges_at_second_order() {
    let case = case_1dof();
    let mut ev = Vec::new();
    for n in [32usize, 64, 128] {
        let g = Grid::one_dof(n, n, [-8.0, 8.0]).unwrap();
        let (e, mn, merr) = run_case(&case, g, 0.01, Scheme::HighOrder);
        assert!(mn >= 0.0, "negative density {mn}");
        assert!(merr < 1e-12, "mass error {merr}");
        ev.push(e);
    }
    let g = Grid::one_dof(64, 64, [-8.0, 8.0]).unwrap();
    let (paper64, _, _) = run_case(&case, g, 0.01, Scheme::Paper);
    let o: Vec<f64> = ev.windows(2).map(|w| (w[0] / w[1]).log2()).collect();
    eprintln!("1-DOF high_order variance errors {ev:?}, orders {o:?}; paper at 64: {paper64}");
    // Measured 1.2 %, 0.31 %, 0.07 % (paper scheme at 64 cells: 8.7 %).
    assert!(ev[0] < 0.015, "32 cells: {}", ev[0]);
    assert!(ev[1] < 0.004, "64 cells: {}", ev[1]);
    assert!(
        ev[0] < paper64 / 5.0,
        "32-cell high_order {} vs 64-cell paper {paper64}",
        ev[0]
    );
    for oi in &o {
        assert!(
            *oi >= DECLARED_SPACE_ORDER - ORDER_MARGIN,
            "order {oi} ({ev:?})"
        );
    }
}

/// Time order at a fine grid: the spatial error is negligible, the Strang step gives
/// second order in `dt`.
#[test]
fn high_order_strang_is_second_order_in_time() {
    let case = case_1dof();
    let mut ev = Vec::new();
    for dt in [0.1, 0.05, 0.025] {
        let g = Grid::one_dof(192, 192, [-8.0, 8.0]).unwrap();
        ev.push(run_case(&case, g, dt, Scheme::HighOrder).0);
    }
    let o = (ev[0] / ev[1]).log2();
    eprintln!("1-DOF high_order time errors {ev:?}, order {o:.2}");
    let declared = Splitting::Strang.time_order();
    assert!(o > declared - 0.3, "time order {o} ({ev:?})");
}

/// Joined half steps ([`Solver::run`] reading the density only at `t_end`): the same
/// second order in `dt` as whole Strang steps, with errors close to theirs (measured
/// values below): in 1-DOF (one angle axis: the joined pass is one remap of `dt` instead
/// of two of `dt/2`) and in 4D (two angle axes, whose joined order relies on their
/// commuting).
#[test]
fn joined_strang_steps_keep_the_time_order_and_errors() {
    let case = case_1dof();
    let mut ev = [Vec::new(), Vec::new()];
    for dt in [0.1, 0.05, 0.025] {
        for (j, e) in ev.iter_mut().enumerate() {
            let g = Grid::one_dof(192, 192, [-8.0, 8.0]).unwrap();
            e.push(run_case_with(&case, g, dt, Scheme::HighOrder, j == 1).0);
        }
    }
    let case = case_4d();
    let mut e4 = Vec::new();
    for joined in [false, true] {
        let g = Grid::two_dof([16; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
        let (e, mn, merr) = run_case_with(&case, g, 0.01, Scheme::HighOrder, joined);
        assert!(mn >= 0.0, "negative density {mn}");
        assert!(merr < 1e-12, "mass error {merr}");
        e4.push(e);
    }
    let o = (ev[1][0] / ev[1][1]).log2();
    eprintln!(
        "1-DOF time errors whole {:?}, joined {:?} (order {o:.2}); 4D 16^4 whole {}, joined {}",
        ev[0], ev[1], e4[0], e4[1]
    );
    assert!(
        o > Splitting::Strang.time_order() - 0.3,
        "joined time order {o}"
    );
    // Measured: 1-DOF within 5.5e-8 of the whole steps' errors (relative), 4D 0.55 %
    // smaller (5.81 % against 5.85 %).
    for (w, j) in ev[0].iter().zip(&ev[1]) {
        assert!(
            (j / w - 1.0).abs() < 2e-7,
            "1-DOF joined {j} against whole {w}"
        );
    }
    assert!(
        (e4[1] / e4[0] - 1.0).abs() < 0.01,
        "4D joined {} against whole {}",
        e4[1],
        e4[0]
    );
}

#[test]
fn high_order_4d_linear_oscillator() {
    let case = case_4d();
    let mut ev = Vec::new();
    for n in [12usize, 16, 24] {
        let g = Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
        let (e, mn, merr) = run_case(&case, g, 0.01, Scheme::HighOrder);
        assert!(mn >= 0.0, "negative density {mn}");
        assert!(merr < 1e-12, "mass error {merr}");
        ev.push(e);
    }
    let g = Grid::two_dof([24; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let (paper24, _, _) = run_case(&case, g, 0.01, Scheme::Paper);
    let o = (ev[1] / ev[2]).ln() / (24.0f64 / 16.0).ln();
    eprintln!("4D high_order variance errors {ev:?}, order {o:.2}; paper at 24: {paper24}");
    assert!(ev[2] < 0.015, "24^4: {}", ev[2]);
    assert!(ev[2] < paper24 / 5.0);
    assert!(
        o >= DECLARED_SPACE_ORDER - ORDER_MARGIN,
        "order {o} ({ev:?})"
    );
}

/// Free flight in a window: no drift, no noise, so `theta(t) = theta_0 + omega t` with
/// Gaussian `theta_0`, `omega`; the probability that has left through the upper edge
/// `hi` by `t` is `P(theta_0 + omega t > hi)`, a closed form.
#[test]
fn window_exit_probability_matches_the_crossing_probability() {
    let case = FreeFlightWindow::new();
    let (model, m, s) = (case.model.clone(), case.mean, case.std);
    let [lo, hi] = case.window;
    let (exact_lo, exact_hi) = case.exact_exits();
    for (scheme, joined) in [
        (Scheme::Paper, false),
        (Scheme::HighOrder, false),
        (Scheme::HighOrder, true),
    ] {
        let g = Grid::one_dof(100, 60, [-2.0, 4.0])
            .unwrap()
            .with_angle_window(Axis::ThetaH, [lo, hi], "grid.theta")
            .unwrap();
        let p0 = initial_gaussian(&g, m, s, scheme);
        let mut sol = Solver::new(g, Arc::new(model.clone()), params(scheme), 0.01, p0);
        advance(&mut sol, 80, joined);
        let e = sol.exit_probability();
        eprintln!("{scheme:?} (joined: {joined}): exits {e:?} vs exact [{exact_lo}, {exact_hi}]");
        assert!(
            (e[1] - exact_hi).abs() < 0.01 * exact_hi,
            "{scheme:?} upper exit {} vs {exact_hi}",
            e[1]
        );
        assert!(
            (e[0] - exact_lo).abs() < 2e-4,
            "{scheme:?} lower exit {} vs {exact_lo}",
            e[0]
        );
        assert!((sol.survival() + e[0] + e[1] - 1.0).abs() < 1e-12);
        let obs = sol.observables();
        assert!(
            (obs.mass - sol.survival()).abs() < 1e-12,
            "mass {} vs survival {}",
            obs.mass,
            sol.survival()
        );
    }
}

#[test]
fn high_order_is_bitwise_identical_on_1_and_2_threads() {
    let case = case_4d();
    let grid = Grid::two_dof([12, 10, 14, 9], [-5.0, 5.0], [-4.0, 6.0])
        .unwrap()
        .with_angle_window(Axis::ThetaK, [-2.0, 1.5], "grid.theta_k")
        .unwrap();
    let run_on = |threads: usize| -> Vec<f64> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let p0 = gaussian_cell_averages(&grid, case.mean, case.std);
            let mut s = Solver::new(
                grid.clone(),
                Arc::new(case.model.clone()),
                params(Scheme::HighOrder),
                0.02,
                p0,
            );
            for _ in 0..10 {
                s.step().unwrap();
            }
            let mut d = s.density();
            d.extend(s.exit_probability());
            d
        })
    };
    let a = run_on(1);
    let b = run_on(2);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}

/// The two negativity diagnostics describe one field: on the 4D oscillator (correlated
/// noise, so the `paper` scheme's explicit cross stage undershoots) `min_density < 0`
/// comes with a positive `max_negative_mass` between `|min| dV` and `|min|` times the
/// domain volume; the positive `high_order` scheme has neither.
#[test]
fn negative_mass_and_min_density_agree() {
    let case = case_4d();
    for scheme in [Scheme::Paper, Scheme::HighOrder] {
        let grid = Grid::two_dof([12; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
        let dv = grid.dv();
        let vol = dv * grid.cells() as f64;
        let p0 = initial_gaussian(&grid, case.mean, case.std, scheme);
        let mut s = Solver::new(grid, Arc::new(case.model.clone()), params(scheme), 0.05, p0);
        for _ in 0..10 {
            s.step().unwrap();
        }
        let d = s.diagnostics();
        eprintln!(
            "{scheme:?}: min density {:.3e}, max negative mass {:.3e}",
            d.min_density, d.max_negative_mass
        );
        if d.min_density < 0.0 {
            assert!(d.max_negative_mass >= -d.min_density * dv * (1.0 - 1e-12));
            assert!(d.max_negative_mass <= -d.min_density * vol);
        } else {
            assert_eq!(d.max_negative_mass, 0.0);
        }
        assert_eq!(scheme == Scheme::Paper, d.min_density < 0.0, "{scheme:?}");
    }
}

/// A model whose drift turns non-finite in one region: the solve stops at the step it
/// happens with the velocity plane and its state named, on both schemes (the
/// `high_order` drift limiter would map a NaN velocity to a zero flux and leave the
/// density finite, so the model's coefficients themselves are checked).
#[test]
fn a_non_finite_density_names_the_step_stage_and_cell() {
    struct Blows;
    impl fp_core::model::Model for Blows {
        fn name(&self) -> &str {
            "blows"
        }
        fn accel(&self, x: [f64; 4]) -> [f64; 2] {
            let bad = if x[0] > 1.0 { f64::NAN } else { 0.0 };
            [-x[0] - 0.5 * x[2] + bad, -x[1] - 0.5 * x[3]]
        }
        fn diffusion(&self, _x: [f64; 4]) -> fp_core::model::VelDiffusion {
            fp_core::model::VelDiffusion {
                d33: 0.2,
                d34: 0.0,
                d44: 0.2,
            }
        }
        fn diffusion_varies_with_velocity(&self) -> bool {
            false
        }
    }
    for scheme in [Scheme::Paper, Scheme::HighOrder] {
        let grid = Grid::two_dof([8; 4], [-3.0, 3.0], [-3.0, 3.0]).unwrap();
        let p0 = initial_gaussian(&grid, [0.0; 4], [0.5; 4], scheme);
        let mut s = Solver::new(grid, Arc::new(Blows), params(scheme), 0.05, p0);
        let e = s.step().unwrap_err().to_string();
        eprintln!("{scheme:?}: {e}");
        assert!(e.contains("at step 1"), "{e}");
        assert!(
            e.contains(
                "the model's drift or diffusion is not finite on the velocity plane of cell (5, "
            ),
            "{e}"
        );
        assert!(
            // Cell 5 of 8 on the periodic hip circle: centre -pi + 5.5 (2 pi / 8).
            e.contains("(theta_h, theta_k) = (1.1781"),
            "{e}"
        );
    }
}
