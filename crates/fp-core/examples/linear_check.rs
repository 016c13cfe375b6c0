//! Paper scheme on the damped linear reference two-oscillator: relative variance
//! error at t = 1 s for a few grids. `cargo run --release --example linear_check -- 32 40`
use fp_core::exact::{linear_moments, max_rel_variance_error};
use fp_core::model::linear::LinearModel;
use fp_core::scheme::{SchemeParams, Splitting};
use fp_core::solver::{gaussian_density, Solver};
use fp_core::Grid;
use std::sync::Arc;

fn main() {
    let ns: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let strang = std::env::var("STRANG").is_ok();
    let model = LinearModel::reference_oscillator();
    let std = [0.45, 0.4, 0.6, 0.5];
    for n in ns {
        let grid = Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
        let p0 = gaussian_density(&grid, [0.0; 4], std);
        let params = SchemeParams {
            splitting: if strang {
                Splitting::Strang
            } else {
                Splitting::Lie
            },
            ..Default::default()
        };
        let mut s = Solver::new(grid.clone(), Arc::new(model.clone()), params, 0.01, p0);
        let t0 = std::time::Instant::now();
        for _ in 0..100 {
            s.step().unwrap();
        }
        let el = t0.elapsed().as_secs_f64();
        let obs = s.observables();
        let mut s0 = [[0.0; 4]; 4];
        for i in 0..4 {
            s0[i][i] = std[i] * std[i];
        }
        let mut d = [[0.0; 4]; 4];
        d[2][2] = 0.4;
        d[2][3] = 0.1;
        d[3][2] = 0.1;
        d[3][3] = 0.3;
        let (_m, ex) = linear_moments(model.drift_matrix(), d, [0.0; 4], s0, 1.0);
        let err = max_rel_variance_error(&obs.cov, &ex, [true; 4]);
        println!(
            "n={n} err={:.2}% var={:?} exact={:?} step={:.4}s diag={:?}",
            100.0 * err,
            (0..4).map(|i| obs.cov[i][i]).collect::<Vec<_>>(),
            (0..4).map(|i| ex[i][i]).collect::<Vec<_>>(),
            el / 100.0,
            s.diagnostics()
        );
    }
}
