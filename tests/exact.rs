//! The solver against exact answers (docs/method.md, "Exact answers"): Gaussian moments of
//! the linear oscillator with observed convergence orders (Lie and Strang separately), and
//! bitwise determinism across thread counts.

use crate::common;

use std::sync::Arc;

use common::{case_1dof, case_4d, Case};

use fp_core::exact::linear_moments;
use fp_core::scheme::{Scheme, SchemeParams, Splitting};
use fp_core::solver::{gaussian_density, Solver};
use fp_core::Grid;

/// (max relative variance error, max absolute mean error) at `t_end`.
fn run(case: &Case, grid: Grid, dt: f64, splitting: Splitting) -> (f64, f64) {
    let p0 = gaussian_density(&grid, case.mean, case.std);
    let params = SchemeParams {
        splitting,
        ..Default::default()
    };
    let mut s = Solver::new(grid.clone(), Arc::new(case.model.clone()), params, dt, p0);
    let n = (case.t_end / dt).round() as usize;
    for _ in 0..n {
        s.step().unwrap();
    }
    let obs = s.observables();
    let active = [
        grid.is_active(fp_core::Axis::ThetaH),
        grid.is_active(fp_core::Axis::ThetaK),
        true,
        grid.is_active(fp_core::Axis::OmegaK),
    ];
    let mut s0 = [[0.0; 4]; 4];
    let mut d = [[0.0; 4]; 4];
    let m0 = case.mean;
    for i in 0..4 {
        s0[i][i] = case.std[i] * case.std[i];
    }
    let dd = case.model.diffusion;
    d[2][2] = dd.d33;
    d[2][3] = dd.d34;
    d[3][2] = dd.d34;
    d[3][3] = dd.d44;
    let (m, c) = linear_moments(case.model.drift_matrix(), d, m0, s0, case.t_end);
    let mut ev: f64 = 0.0;
    let mut em: f64 = 0.0;
    for i in 0..4 {
        if active[i] {
            ev = ev.max(((obs.cov[i][i] - c[i][i]) / c[i][i]).abs());
            em = em.max((obs.mean[i] - m[i]).abs());
        }
    }
    (ev, em)
}

/// Declared convergence order of the paper scheme in combined grid-and-dt refinement: the
/// smaller of its space order and the splitting's time order, first order either way
/// (Strang improves the time error only, the space order stays 1).
const DECLARED_ORDER: f64 = Scheme::Paper.space_order();
/// Margin below the declared order an observed slope may fall (pre-asymptotic range).
const ORDER_MARGIN: f64 = 0.2;

fn observed_orders(errs: &[f64]) -> Vec<f64> {
    errs.windows(2).map(|w| (w[0] / w[1]).log2()).collect()
}

#[test]
fn linear_1dof_moments_converge_at_declared_order() {
    let case = case_1dof();
    for splitting in [Splitting::Lie, Splitting::Strang] {
        let mut ev = Vec::new();
        let mut em = Vec::new();
        for (n, dt) in [(32usize, 0.02), (64, 0.01), (128, 0.005), (256, 0.0025)] {
            let g = Grid::one_dof(n, n, [-8.0, 8.0]).unwrap();
            let (v, m) = run(&case, g, dt, splitting);
            ev.push(v);
            em.push(m);
        }
        let ov = observed_orders(&ev);
        eprintln!("1-DOF {splitting:?}: variance errors {ev:?} orders {ov:?}; mean errors {em:?}");
        for o in &ov[1..] {
            assert!(
                *o >= DECLARED_ORDER - ORDER_MARGIN,
                "{splitting:?}: observed order {o} < {DECLARED_ORDER} - {ORDER_MARGIN} ({ev:?})"
            );
        }
        assert!(
            ev[3] < 0.015,
            "{splitting:?}: 256-cell variance error {}",
            ev[3]
        );
        assert!(
            em[3] < 0.002,
            "{splitting:?}: 256-cell mean error {}",
            em[3]
        );
    }
}

#[test]
fn linear_4d_moments_converge_at_declared_order() {
    let case = case_4d();
    for splitting in [Splitting::Lie, Splitting::Strang] {
        let mut ev = Vec::new();
        let mut em = Vec::new();
        for (n, dt) in [(10usize, 0.04), (20, 0.02), (40, 0.01)] {
            let g = Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
            let (v, m) = run(&case, g, dt, splitting);
            ev.push(v);
            em.push(m);
        }
        let ov = observed_orders(&ev);
        eprintln!("4D {splitting:?}: variance errors {ev:?} orders {ov:?}; mean errors {em:?}");
        assert!(
            ov[1] >= DECLARED_ORDER - ORDER_MARGIN,
            "{splitting:?}: observed order {ov:?} ({ev:?})"
        );
        assert!(ev[2] < 0.08, "{splitting:?}: 40^4 variance error {}", ev[2]);
    }
}

#[test]
fn results_are_bitwise_identical_on_1_and_2_threads() {
    let case = case_4d();
    let grid = Grid::two_dof([12, 10, 14, 9], [-5.0, 5.0], [-4.0, 6.0]).unwrap();
    let run_on = |threads: usize, splitting: Splitting| -> Vec<f64> {
        common::on_threads(threads, || {
            let p0 = gaussian_density(&grid, case.mean, case.std);
            let params = SchemeParams {
                splitting,
                ..Default::default()
            };
            let mut s = Solver::new(grid.clone(), Arc::new(case.model.clone()), params, 0.02, p0);
            for _ in 0..10 {
                s.step().unwrap();
            }
            let obs = s.observables();
            let mut out = s.density();
            out.extend_from_slice(&obs.p_omega);
            out.extend(obs.cov.iter().flatten());
            out
        })
    };
    for splitting in [Splitting::Lie, Splitting::Strang] {
        let a = run_on(1, splitting);
        let b = run_on(2, splitting);
        let c = run_on(3, splitting);
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{splitting:?}: 1 vs 2 threads differ"
        );
        assert!(
            a.iter().zip(&c).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{splitting:?}: 1 vs 3 threads differ"
        );
    }
}

/// Kept Chang–Cooper factorizations ([`Solver::keep_factorizations`]) give bitwise the
/// steps of recomputed ones: Lie and Strang, a constant `D` (one reciprocal per line) and
/// a velocity-dependent correlated `D` (a division per face), on 1 and 2 threads, over
/// steps that reuse the factorizations (and then fill only `d34` of the coefficients).
#[test]
fn kept_factorizations_give_bitwise_the_same_steps() {
    struct Varying(fp_core::model::linear::LinearModel);
    impl fp_core::model::Model for Varying {
        fn name(&self) -> &str {
            "varying"
        }
        fn accel(&self, x: [f64; 4]) -> [f64; 2] {
            self.0.accel(x)
        }
        fn diffusion(&self, x: [f64; 4]) -> fp_core::model::VelDiffusion {
            let (a, b) = (x[2].tanh(), x[3].tanh());
            fp_core::model::VelDiffusion {
                d33: 0.3 + 0.2 * a * a,
                d34: 0.05 * a * b,
                d44: 0.25 + 0.1 * b * b,
            }
        }
        fn diffusion_varies_with_velocity(&self) -> bool {
            true
        }
    }
    use fp_core::model::Model;
    let case = case_4d();
    let grid = Grid::two_dof([10, 9, 12, 11], [-5.0, 5.0], [-4.0, 6.0]).unwrap();
    let varying: Arc<dyn Model> = Arc::new(Varying(case.model.clone()));
    let cached = fp_core::model::cached::CachedModel::new(varying.clone(), &grid).unwrap();
    let two_link = fp_core::model::two_link::TwoLinkModel::preset(
        fp_core::model::two_link::Preset::Adult,
        75.0,
        1.75,
    );
    // Each with its own `fill_cross_plane` (the default for `varying`).
    let models: [(&str, Arc<dyn Model>); 4] = [
        ("linear", Arc::new(case.model.clone())),
        ("two_link", Arc::new(two_link)),
        ("varying", varying),
        ("cached varying", Arc::new(cached)),
    ];
    for (name, model) in models {
        for splitting in [Splitting::Lie, Splitting::Strang] {
            let run_on = |threads: usize, keep: bool| -> Vec<f64> {
                common::on_threads(threads, || {
                    let p0 = gaussian_density(&grid, case.mean, case.std);
                    let params = SchemeParams {
                        splitting,
                        ..Default::default()
                    };
                    let mut s = Solver::new(grid.clone(), model.clone(), params, 0.02, p0);
                    s.keep_factorizations(keep);
                    for _ in 0..6 {
                        s.step().unwrap();
                    }
                    s.density()
                })
            };
            let fresh = run_on(1, false);
            for threads in [1, 2] {
                let kept = run_on(threads, true);
                assert!(
                    fresh
                        .iter()
                        .zip(&kept)
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{name} {splitting:?}, {threads} threads: kept factorizations differ"
                );
            }
        }
    }
}

#[test]
fn advection_and_chang_cooper_conserve_mass_in_the_full_solver() {
    let case = case_4d();
    let grid = Grid::two_dof([16; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let p0 = gaussian_density(&grid, case.mean, case.std);
    let mut s = Solver::new(
        grid,
        Arc::new(case.model.clone()),
        SchemeParams::default(),
        0.02,
        p0,
    );
    for _ in 0..20 {
        let info = s.step().unwrap();
        assert!(
            (info.mass_after_advection - info.mass_in).abs() < 1e-13,
            "{info:?}"
        );
        assert!(
            (info.mass_after_chang_cooper - info.mass_after_advection).abs() < 1e-13,
            "{info:?}"
        );
    }
    let dv = s.grid().dv();
    let p = s.density();
    let mass: f64 = p.iter().sum::<f64>() * dv;
    assert!((mass - 1.0).abs() < 1e-13);
}
