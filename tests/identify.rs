//! Kernel regression (issue 5): recovers a known 1-DOF pendulum acceleration field where
//! the data are, and falls back to the prior far from them.

use fp_core::config::Config;
use fp_core::identify::kernel::kernel_regression;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn pendulum(damping: f64) -> fp_core::config::Problem {
    Config::from_toml_str(&format!(
        r#"
[grid]
n = [48, 48]
omega = [-6.0, 6.0]
[model]
kind = "single_link"
preset = "adult"
hip = {{ damping = {damping} }}
[noise]
kind = "white"
torque_std = [0.5]
[initial]
kind = "gaussian"
mean = [0.0, 0.0]
std = [0.2, 0.5]
[time]
t_end = 0.1
dt = 0.01
"#
    ))
    .unwrap()
    .build(std::path::Path::new("."))
    .unwrap()
}

#[test]
fn kernel_regression_recovers_the_field_in_the_data_and_the_prior_outside() {
    let truth = pendulum(3.0);
    let prior = pendulum(0.3);
    let mut rng = StdRng::seed_from_u64(9);
    let (mut xs, mut as_) = (Vec::new(), Vec::new());
    for _ in 0..20_000 {
        let x = [
            rng.random_range(-0.6..0.6),
            0.0,
            rng.random_range(-2.5..2.5),
            0.0,
        ];
        let a = truth.model.accel(x);
        xs.push(x);
        as_.push([a[0] + 0.3 * (rng.random::<f64>() - 0.5), 0.0]);
    }
    let f = kernel_regression(&prior, &xs, &as_, None, 5.0).unwrap();
    let g = &prior.grid;
    let (mut se, mut ss, mut n_in, mut max_far) = (0.0, 0.0, 0, 0.0f64);
    for i in 0..g.n[0] {
        for j in 0..g.n[2] {
            let c = g.index([i, 0, j, 0]);
            let x = [
                g.centre(fp_core::Axis::ThetaH, i),
                0.0,
                g.centre(fp_core::Axis::OmegaH, j),
                0.0,
            ];
            let at = truth.model.accel(x)[0];
            let ap = prior.model.accel(x)[0];
            if f.weight[c] > 0.95 {
                se += (f.a3[c] - at).powi(2);
                ss += at * at;
                n_in += 1;
            }
            if f.n_eff[c] < 1e-6 {
                max_far = max_far.max((f.a3[c] - ap).abs());
            }
        }
    }
    let rel = (se / ss).sqrt();
    eprintln!("kernel regression: h = {:?}, {n_in} data cells, relative RMSE {rel:.4}, far from data |a - prior| <= {max_far:.2e}", f.bandwidth);
    assert!(n_in > 50, "data-dense cells {n_in}");
    assert!(rel < 0.03, "relative RMSE {rel}");
    assert!(
        max_far < 1e-6,
        "prior not recovered far from the data: {max_far}"
    );
    // Bad input is refused.
    assert!(kernel_regression(&prior, &xs[..3], &as_[..2], None, 5.0).is_err());
    assert!(kernel_regression(&prior, &xs, &as_, Some([0.0; 4]), 5.0).is_err());
}
