//! The density-following grid (`grid.frame = "moving"`, `fp_core::frame`): exactness on
//! Gaussian cases with closed-form moments, conservation and positivity of the frame
//! change, determinism, and config errors.

use crate::common;

use std::sync::Arc;

use common::{case_4d, Case, FreeFlightWindow};
use fp_core::exact::max_rel_variance_error;
use fp_core::frame::{remap_density, FrameBox, FrameParams};
use fp_core::model::linear::LinearModel;
use fp_core::model::VelDiffusion;
use fp_core::scheme::{Scheme, SchemeParams, Splitting};
use fp_core::solver::{gaussian_cell_averages, Solver};
use fp_core::Grid;

fn params() -> SchemeParams {
    SchemeParams {
        scheme: Scheme::HighOrder,
        splitting: Splitting::Strang,
        ..Default::default()
    }
}

struct Outcome {
    var_err: f64,
    mean_err: f64,
    min_p: f64,
    mass_err: f64,
    leak: f64,
}

/// Run `case` on a moving frame over `lab` and compare the lab moments with the exact
/// Gaussian ones.
fn run_moving(case: &Case, lab: Grid, dt: f64, fp: FrameParams) -> Outcome {
    let mut s = Solver::moving(
        lab.clone(),
        Arc::new(case.model.clone()),
        params(),
        dt,
        case.mean,
        case.std,
        fp,
    );
    let n = (case.t_end / dt).round() as usize;
    for _ in 0..n {
        s.step().unwrap();
    }
    let own = s.observables();
    let obs = s.lab_observables(&own).expect("a moving-frame solver");
    let (m, c) = case.exact_moments();
    let active = [0, 1, 2, 3].map(|a| lab.n[a] > 1);
    let mean_err = (0..4)
        .filter(|&a| active[a])
        .map(|a| (obs.mean[a] - m[a]).abs() / c[a][a].sqrt())
        .fold(0.0, f64::max);
    let diag = *s.diagnostics();
    Outcome {
        var_err: max_rel_variance_error(&obs.cov, &c, active),
        mean_err,
        min_p: diag.min_density,
        mass_err: diag.max_abs_error_before_renorm,
        leak: diag.frame_leak_mass,
    }
}

fn lab4() -> Grid {
    // The lab domain the fixed-grid test uses; the moving frame spends its cells on
    // +- 6 standard deviations of the density inside it.
    Grid::two_dof([24; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap()
}

#[test]
fn linear_oscillator_moving_frame_is_exact_to_the_declared_order() {
    let case = case_4d();
    // Convergence with the box at +- 6 standard deviations: measured 1.29 %, 0.64 %,
    // 0.48 % at 16^4, 24^4, 32^4, order 1.42 from 16 to 32 -- below the fixed grid's 2:
    // every frame update that resizes the box interpolates, and the positivity limit of
    // that remap acts in the tails, which weigh on the variance (docs/moving-frame.md).
    let mut ev = Vec::new();
    for n in [16usize, 24, 32] {
        let lab = Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
        let mut fp = FrameParams::defaults(&lab);
        fp.span = 6.0;
        let o = run_moving(&case, lab, 0.01, fp);
        eprintln!(
            "moving {n}^4 (span 6): variance error {:.3e}, mean error {:.2e} sd, min p {:.2e}, \
             mass error {:.2e}, leak {:.2e}",
            o.var_err, o.mean_err, o.min_p, o.mass_err, o.leak
        );
        assert!(o.min_p >= 0.0, "negative density {}", o.min_p);
        assert!(o.mass_err < 1e-13, "mass error {}", o.mass_err);
        assert!(o.leak < 1e-8, "leak {}", o.leak);
        ev.push(o.var_err);
    }
    let order = (ev[0] / ev[2]).ln() / 2.0f64.ln();
    eprintln!("moving-frame variance errors {ev:?}, order {order:.2}");
    assert!(order >= 1.35, "order {order} ({ev:?})");
    // The defaults (box at +- 5 standard deviations) at 24^4: measured 0.565 % (fixed
    // frame on the same lab domain: 1.31 %), mean within 6.3e-5 standard deviations.
    let lab = lab4();
    let fp = FrameParams::defaults(&lab);
    let o = run_moving(&case, lab, 0.01, fp);
    eprintln!(
        "moving 24^4 (defaults): variance error {:.3e}, mean error {:.2e} sd, leak {:.2e}",
        o.var_err, o.mean_err, o.leak
    );
    assert!(o.var_err <= 0.006, "24^4 moving: {}", o.var_err);
    assert!(o.mean_err <= 1e-4, "{}", o.mean_err);
    assert!(o.min_p >= 0.0 && o.mass_err < 1e-13);
    assert!(o.leak < 1e-6, "leak {}", o.leak);
}

#[test]
fn free_flight_moving_frame_matches_the_exact_gaussian() {
    // No forces, no noise: theta(t) = theta_0 + omega t, a Gaussian whose mean moves by
    // about 6 of its standard deviations and which shears in (theta, omega). Nothing
    // mixes the velocity lanes, so the angle error is the remap's alone: measured
    // variance errors 23 %, 3.9 %, 0.52 % at 16^4, 24^4, 32^4 (the positivity limiter
    // clipping the third-order flux in the tails at 2-3 cells per standard deviation).
    let case = Case {
        model: LinearModel {
            stiffness: [0.0, 0.0],
            damping: [0.0, 0.0],
            diffusion: VelDiffusion::default(),
        },
        mean: [0.2, -0.3, 3.0, -2.0],
        std: [0.1, 0.12, 0.2, 0.2],
        t_end: 0.2,
    };
    let lab = Grid::two_dof([32; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let fp = FrameParams::defaults(&lab);
    let o = run_moving(&case, lab, 0.005, fp);
    eprintln!(
        "free flight 32^4: variance error {:.3e}, mean error {:.2e} sd, min p {:.2e}, leak {:.2e}",
        o.var_err, o.mean_err, o.min_p, o.leak
    );
    assert!(o.min_p >= 0.0);
    assert!(o.mass_err < 1e-13);
    // Measured: mean 2.3e-4 standard deviations, variances 0.52 %.
    assert!(o.mean_err < 3e-4, "{}", o.mean_err);
    assert!(o.var_err < 6e-3, "{}", o.var_err);
}

#[test]
fn frame_change_conserves_mass_and_positivity_through_a_shear() {
    let lab = Grid::two_dof([10, 11, 12, 13], [-4.0, 4.0], [-4.0, 4.0]).unwrap();
    let from = FrameBox {
        lo: [-1.0, -1.2, -2.0, -2.5],
        hi: [1.0, 0.9, 2.0, 2.5],
        kshear: 0.0,
    }
    .grid(&lab, lab.n);
    let to = FrameBox {
        lo: [-1.1, -1.3, -2.2, -2.6],
        hi: [1.05, 1.1, 2.1, 2.4],
        kshear: 0.3,
    }
    .grid(&lab, lab.n);
    let p = gaussian_cell_averages(&from, [0.0, -0.1, 0.1, 0.0], [0.15, 0.15, 0.3, 0.3]);
    let (q, lost) = remap_density(&from, &to, &p, true);
    let m0: f64 = p.iter().sum::<f64>() * from.dv();
    let m1: f64 = q.iter().sum::<f64>() * to.dv();
    eprintln!("remap: mass {m0} -> {m1}, lost {lost:.3e}");
    assert!(q.iter().all(|&v| v >= 0.0));
    assert!((m0 - m1 - lost).abs() < 1e-14, "{m0} {m1} {lost}");
    assert!(lost < 1e-12);
    // Back again: conservative up to what falls outside, and the mean survives two
    // remaps to well below a cell.
    let (r, lost2) = remap_density(&to, &from, &q, true);
    let m2: f64 = r.iter().sum::<f64>() * from.dv();
    assert!((m1 - m2 - lost2).abs() < 1e-14, "{m1} {m2} {lost2}");
    let mean_k = |g: &Grid, v: &[f64]| -> f64 {
        let pl = g.n[2] * g.n[3];
        let mut s = 0.0;
        for (i, x) in v.iter().enumerate() {
            let ik = (i / pl) % g.n[1];
            s += x * g.centre(fp_core::Axis::ThetaK, ik);
        }
        s * g.dv()
    };
    let (a, b) = (mean_k(&from, &p), mean_k(&from, &r));
    // Measured 2.3e-3 of a cell on this coarse grid (under one cell per std).
    assert!((a - b).abs() < 3e-3 * from.d[1], "{a} {b}");
}

#[test]
fn moving_frame_is_bitwise_identical_on_1_and_2_threads() {
    let case = case_4d();
    let lab = Grid::two_dof([12, 10, 14, 9], [-5.0, 5.0], [-4.0, 6.0]).unwrap();
    let run_on = |threads: usize| -> Vec<f64> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut fp = FrameParams::defaults(&lab);
            fp.decorrelate = true;
            let mut s = Solver::moving(
                lab.clone(),
                Arc::new(case.model.clone()),
                params(),
                0.02,
                case.mean,
                case.std,
                fp,
            );
            for _ in 0..10 {
                s.step().unwrap();
            }
            let mut d = s.lab_density();
            d.extend(s.grid().lo);
            d
        })
    };
    let a = run_on(1);
    let b = run_on(2);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
}

/// Free flight into a window edge: the box slides against the lab window, whose edge is
/// then an outflow edge; the probability that has left through it is the closed form
/// `P(theta_0 + omega t > hi)`, as on the fixed grid (which needs 100 x 60 cells for 1 %).
#[test]
fn window_exits_through_the_lab_edge_match_the_crossing_probability() {
    let case = FreeFlightWindow::new();
    let (m, s) = (case.mean, case.std);
    let [lo, hi] = case.window;
    let (_, exact_hi) = case.exact_exits();
    let lab = Grid::one_dof(40, 30, [-2.0, 4.0])
        .unwrap()
        .with_angle_window(fp_core::Axis::ThetaH, [lo, hi], "grid.theta")
        .unwrap();
    let fp = FrameParams::defaults(&lab);
    let mut sol = Solver::moving(lab, Arc::new(case.model.clone()), params(), 0.01, m, s, fp);
    for _ in 0..80 {
        sol.step().unwrap();
    }
    let e = sol.exit_probability();
    let leak = sol.diagnostics().frame_leak_mass;
    eprintln!("moving 40 x 30: exits {e:?} vs exact upper {exact_hi}, leak {leak:.2e}");
    // Measured: 0.42 % relative (0.32873 against 0.32736).
    assert!(
        (e[1] - exact_hi).abs() < 0.005 * exact_hi,
        "upper exit {} vs {exact_hi}",
        e[1]
    );
    assert!((sol.survival() + e[0] + e[1] - 1.0).abs() < 1e-12);
    let obs = sol.observables();
    assert!((obs.mass - sol.survival()).abs() < 1e-12);
}

/// The `paper` scheme and the telegraph equation also run on a moving frame: mass is
/// conserved and, with the same cells, the moving frame is closer to a fine fixed grid
/// than the fixed grid is.
#[test]
fn paper_scheme_and_telegraph_on_a_moving_frame() {
    use fp_core::config::Config;
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/small_linear.toml"
    ))
    .unwrap();
    let run = |text: &str| -> fp_core::run::SolveSummary {
        let cfg = Config::from_toml_str(text).unwrap();
        let p = cfg.build(std::path::Path::new(".")).unwrap();
        fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap()
    };
    for (tag, extra_time, noise) in [
        ("paper", "scheme = \"paper\"", "kind = \"white\""),
        (
            "telegraph",
            "scheme = \"high_order\"",
            "kind = \"colored\"\ntau_c = 0.02",
        ),
    ] {
        let text = base
            .replace("[time]", &format!("[time]\n{extra_time}"))
            .replace("kind = \"white\"", noise)
            .replace("[output]\nfull_density = true", "");
        let moving = run(&text.replace(
            "n = [12, 12, 10, 10]",
            "n = [16, 16, 16, 16]\nframe = \"moving\"",
        ));
        let fixed = run(&text.replace("n = [12, 12, 10, 10]", "n = [16, 16, 16, 16]"));
        let fine = run(&text.replace("n = [12, 12, 10, 10]", "n = [40, 40, 40, 40]"));
        let d = moving.diagnostics;
        let last = moving.moments.cov.len() - 1;
        let diff = |a: &fp_core::run::SolveSummary| {
            (0..4)
                .map(|k| (a.moments.cov[last][k][k] / fine.moments.cov[last][k][k] - 1.0).abs())
                .fold(0.0, f64::max)
        };
        let (rel, rel_fixed) = (diff(&moving), diff(&fixed));
        eprintln!(
            "{tag}: variance difference to fixed 40^4: moving 16^4 {rel:.3e}, fixed 16^4 \
             {rel_fixed:.3e}; mass error {:.2e}, updates {}, min p {:.2e}",
            d.max_abs_error_before_renorm, d.frame_updates, d.min_density
        );
        assert!(d.frame_updates > 0);
        assert!(moving.frame.is_some());
        // The telegraph rate's tails beyond a new box are cut by the remap: measured
        // mass error 1.8e-7 (restored by the renormalization); the paper scheme 2e-11.
        assert!(d.max_abs_error_before_renorm < if tag == "paper" { 1e-9 } else { 1e-6 });
        assert!(
            rel < 0.7 * rel_fixed,
            "{tag}: moving {rel} vs fixed {rel_fixed}"
        );
    }
}

/// The shipped swing on moving frames of 16^4, 20^4 and 24^4 against a Monte Carlo of
/// the same SDE (2e5 paths at dt/10; the README's table uses 1e6 and 32^4): the knee
/// quantiles and the tail probability converge at (at least) the declared order 2.
/// Measured here: largest knee-quantile difference 2.91, 1.23, 0.60 deg (order 3.9);
/// `P(outside 45-65 deg at t*)` off by +0.016, +0.0045, +0.0007.
#[test]
fn swing_against_monte_carlo_converges_with_the_cells() {
    use fp_core::config::Config;
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../examples/swing.toml"
    ))
    .unwrap();
    let with_n = |n: &str, moving: bool| -> String {
        text.lines()
            .filter(|l| {
                !l.starts_with("frame") && !l.starts_with("n =") && !l.starts_with("definition")
            })
            .map(|l| {
                if l == "[grid]" {
                    format!(
                        "[grid]\nn = {n}{}",
                        if moving { "\nframe = \"moving\"" } else { "" }
                    )
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let build = |t: &str| {
        Config::from_toml_str(t)
            .unwrap()
            .build(std::path::Path::new("."))
            .unwrap()
    };
    // MC histograms on a fine knee axis (0.29 deg bins).
    let p_mc = build(&with_n("[32, 360, 16, 16]", false));
    let mc = fp_core::mc::monte_carlo_with(&p_mc, 200_000, 7, 10, None).unwrap();
    let s_mc = fp_core::mc::summarize(&p_mc, &mc);
    let q_mc = &s_mc.quantiles["theta_k_deg"];
    let p_ref = s_mc.limit_state.as_ref().unwrap().probability_outside;
    let mut dq = Vec::new();
    let mut dp = Vec::new();
    for n in [16, 20, 24] {
        let p = build(&with_n(&format!("[{n}, {n}, {n}, {n}]"), true));
        let s = fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        let q = &s.quantiles["theta_k_deg"];
        let d = [
            (&q.p05, &q_mc.p05),
            (&q.p50, &q_mc.p50),
            (&q.p95, &q_mc.p95),
        ]
        .iter()
        .flat_map(|(a, b)| a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()))
        .fold(0.0, f64::max);
        let e = s.limit_state.as_ref().unwrap().probability_outside - p_ref;
        eprintln!(
            "swing moving {n}^4: knee quantiles within {d:.3} deg, P diff {e:+.4} (MC P {p_ref:.4}), min p {:.1e}",
            s.min_density
        );
        assert!(s.min_density >= 0.0);
        dq.push(d);
        dp.push(e.abs());
    }
    let order = (dq[0] / dq[2]).ln() / 1.5f64.ln();
    eprintln!("knee-quantile error order 16 -> 24: {order:.2}");
    assert!(dq[0] > dq[1] && dq[1] > dq[2], "{dq:?}");
    assert!(order >= 2.0, "order {order} ({dq:?})");
    assert!(dq[2] < 0.75, "24^4: {}", dq[2]);
    assert!(dp[2] < 0.003, "24^4: P off by {}", dp[2]);
}
