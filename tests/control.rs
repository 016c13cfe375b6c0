//! Risk-optimal control: the dynamic program against closed forms (LQR / Riccati), a
//! deterministic reach-avoid computation, its own comparison principle, and the closed
//! loop simulated by the Monte Carlo.

use fp_core::control::dp::{Dp, Objective, Timing};
use fp_core::control::semi_lagrangian::{state, ControlledSystem, SemiLagrangian};
use fp_core::grid::{Dofs, Grid};
use fp_core::model::VelDiffusion;

fn pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
}

/// A knee-only grid (one hip cell) with the knee window `theta` and velocities `omega`.
fn knee_grid(nk: usize, nw: usize, theta: [f64; 2], omega: [f64; 2]) -> Grid {
    Grid {
        n: [1, nk, 1, nw],
        lo: [-0.5, theta[0], -0.5, omega[0]],
        d: [
            1.0,
            (theta[1] - theta[0]) / nk as f64,
            1.0,
            (omega[1] - omega[0]) / nw as f64,
        ],
        dofs: Dofs::Two,
        periodic: [true, false],
        kshear: 0.0,
    }
}

/// `theta'' = -k theta - c omega + b u + noise`, cost `q theta^2 + qw omega^2 + r u^2`.
struct Lqr {
    k: f64,
    c: f64,
    b: f64,
    q: f64,
    qw: f64,
    r: f64,
    d44: f64,
    values: Vec<f64>,
}

impl ControlledSystem for Lqr {
    fn values(&self) -> &[f64] {
        &self.values
    }
    fn accel(&self, iu: usize, x: [f64; 4]) -> [f64; 2] {
        [
            0.0,
            -self.k * x[1] - self.c * x[3] + self.b * self.values[iu],
        ]
    }
    fn diffusion(&self, _: usize, _: [f64; 4]) -> VelDiffusion {
        VelDiffusion {
            d33: 0.0,
            d34: 0.0,
            d44: self.d44,
        }
    }
    fn running_cost(&self, iu: usize, x: [f64; 4]) -> f64 {
        let u = self.values[iu];
        self.q * x[1] * x[1] + self.qw * x[3] * x[3] + self.r * u * u
    }
}

/// The Riccati solution `P(0)`, `s(0)` of the LQR problem on `[0, t]` with zero terminal
/// cost, by RK4 backward in time at a fine step.
fn riccati(s: &Lqr, t: f64) -> ([[f64; 2]; 2], f64) {
    // -P' = A^T P + P A - P B B^T P / r + Q, -s' = 2 D44 P22 (state (theta, omega)).
    let rhs = |p: [f64; 3]| -> [f64; 4] {
        let (p11, p12, p22) = (p[0], p[1], p[2]);
        // A = [[0, 1], [-k, -c]], B = [0, b].
        let (k, c, b, r) = (s.k, s.c, s.b, s.r);
        let d11 = -2.0 * k * p12 - (b * p12).powi(2) / r + s.q;
        let d12 = p11 - c * p12 - k * p22 - b * b * p12 * p22 / r;
        let d22 = 2.0 * p12 - 2.0 * c * p22 - (b * p22).powi(2) / r + s.qw;
        [d11, d12, d22, 2.0 * s.d44 * p22]
    };
    let n = 20_000;
    let h = t / n as f64;
    let mut y = [0.0f64; 4];
    for _ in 0..n {
        let f = |y: [f64; 4]| rhs([y[0], y[1], y[2]]);
        let add = |y: [f64; 4], k: [f64; 4], a: f64| std::array::from_fn(|i| y[i] + a * k[i]);
        let k1 = f(y);
        let k2 = f(add(y, k1, h / 2.0));
        let k3 = f(add(y, k2, h / 2.0));
        let k4 = f(add(y, k3, h));
        y = std::array::from_fn(|i| y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    ([[y[0], y[1]], [y[1], y[2]]], y[3])
}

#[test]
fn dp_matches_the_lqr_riccati_solution() {
    let sys = Lqr {
        k: 1.0,
        c: 0.5,
        b: 1.0,
        q: 1.0,
        qw: 0.5,
        r: 0.5,
        d44: 0.05,
        values: (0..=40).map(|i| -2.0 + 0.1 * i as f64).collect(),
    };
    let t_end = 1.0;
    let (p, s0) = riccati(&sys, t_end);
    // Errors over |theta|, |omega| <= 1 on a grid and on one twice as coarse.
    let errors = |nk: usize, nw: usize| {
        let g = knee_grid(nk, nw, [-3.0, 3.0], [-4.0, 4.0]);
        let sl = SemiLagrangian::new(&sys, &g, 0.01, false);
        let dp = Dp {
            sl: &sl,
            objective: Objective::Terminal {
                terminal: vec![0.0; g.cells()],
                exit_value: 9.0,
            },
            timing: Timing::new(0.01, 100, 1),
            tick: None,
        };
        let opt = dp.optimum();
        let (mut ev, mut eu) = (0.0f64, 0.0f64);
        for c in 0..g.cells() {
            let x = state(&g, c);
            let (th, w) = (x[1], x[3]);
            if th.abs() > 1.0 || w.abs() > 1.0 {
                continue;
            }
            let exact = p[0][0] * th * th + 2.0 * p[0][1] * th * w + p[1][1] * w * w + s0;
            let u_star = -(sys.b / sys.r) * (p[0][1] * th + p[1][1] * w);
            let u_dp = sys.values[opt.policy[c] as usize];
            ev = ev.max((opt.value[0][c] - exact).abs());
            eu = eu.max((u_dp - u_star).abs());
        }
        (ev, eu)
    };
    pool().install(|| {
        let (ev2, eu2) = errors(60, 80);
        let (ev, eu) = errors(120, 160);
        eprintln!(
            "LQR: max |V - V*| = {ev2:.4} -> {ev:.4} (V*(0) = {s0:.3} at the origin), max |u - u*| = {eu2:.4} -> {eu:.4}"
        );
        assert!(ev < 0.04, "value error {ev}");
        assert!(ev < 0.7 * ev2, "no convergence: {ev2} -> {ev}");
        assert!(eu < 0.08, "policy error {eu} (control spacing 0.1)");
    });
}

/// `theta'' = -k theta - g(u) omega + noise`, `g(u) = g0 + u (g1 - g0)`: a knee whose valve
/// sets its damping.
struct ValveKnee {
    k: f64,
    g: [f64; 2],
    d44: f64,
    values: Vec<f64>,
}

impl ControlledSystem for ValveKnee {
    fn values(&self) -> &[f64] {
        &self.values
    }
    fn accel(&self, iu: usize, x: [f64; 4]) -> [f64; 2] {
        let g = self.g[0] + self.values[iu] * (self.g[1] - self.g[0]);
        [0.0, -self.k * x[1] - g * x[3]]
    }
    fn diffusion(&self, _: usize, _: [f64; 4]) -> VelDiffusion {
        VelDiffusion {
            d33: 0.0,
            d34: 0.0,
            d44: self.d44,
        }
    }
    fn running_cost(&self, _: usize, _: [f64; 4]) -> f64 {
        0.0
    }
}

/// The deterministic reach-avoid boundary: the largest `omega` from which the knee at
/// `theta` stays below `hi`. With `omega > 0`, more damping lowers the whole rising
/// branch (`d omega / d theta = -k theta / omega - g`), so the least peak is the
/// maximal-damping trajectory's: bisection on `omega` with RK4 integration to the peak.
fn safe_boundary(k: f64, g: f64, theta: f64, hi: f64) -> f64 {
    let peak = |w0: f64| {
        let (mut th, mut w) = (theta, w0);
        let h = 1e-4;
        let f = |th: f64, w: f64| (w, -k * th - g * w);
        while w > 0.0 {
            let (a1, b1) = f(th, w);
            let (a2, b2) = f(th + 0.5 * h * a1, w + 0.5 * h * b1);
            let (a3, b3) = f(th + 0.5 * h * a2, w + 0.5 * h * b2);
            let (a4, b4) = f(th + h * a3, w + h * b3);
            th += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            w += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        }
        th
    };
    let (mut a, mut b) = (0.0, 20.0);
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        if peak(m) > hi {
            b = m;
        } else {
            a = m;
        }
    }
    0.5 * (a + b)
}

#[test]
fn small_noise_safe_set_matches_the_deterministic_reach_avoid_set() {
    let sys = ValveKnee {
        k: 4.0,
        g: [0.5, 3.0],
        d44: 1e-4,
        values: vec![0.0, 0.5, 1.0],
    };
    let hi = 1.0;
    let g = knee_grid(200, 400, [-1.0, hi], [-2.0, 6.0]);
    pool().install(|| {
        let sl = SemiLagrangian::new(&sys, &g, 0.01, true);
        let dp = Dp {
            sl: &sl,
            objective: Objective::OverSwing { k_lo: 0 },
            timing: Timing::new(0.01, 100, 1),
            tick: None,
        };
        let opt = dp.optimum();
        let v = &opt.value[0];
        let dw = g.d[3];
        let mut worst = 0.0f64;
        let mut rows = 0;
        for ik in (20..180).step_by(10) {
            let theta = g.centre(fp_core::grid::Axis::ThetaK, ik);
            // The first omega cell with risk >= 1/2, interpolated to the crossing.
            let row: Vec<f64> = (0..g.n[3]).map(|j| v[g.index([0, ik, 0, j])]).collect();
            let w_exact = safe_boundary(sys.k, sys.g[1], theta, hi);
            if w_exact > 5.5 {
                continue;
            }
            let j = row.iter().position(|&r| r >= 0.5).expect("a crossing");
            let w0 = g.centre(fp_core::grid::Axis::OmegaK, j - 1);
            let w_dp = w0 + dw * (0.5 - row[j - 1]) / (row[j] - row[j - 1]);
            eprintln!(
                "theta {theta:+.3}: DP boundary {w_dp:.4}, deterministic {w_exact:.4} ({:+.2} cells)",
                (w_dp - w_exact) / dw
            );
            worst = worst.max((w_dp - w_exact).abs() / dw);
            rows += 1;
        }
        assert!(rows >= 10, "only {rows} rows compared");
        assert!(worst <= 1.0, "safe-set boundary off by {worst:.2} cells");
    });
}

/// A knee-only linear problem whose valve sets the knee damping (hip and knee uncoupled:
/// the hip axes need three cells), with the over-the-swing band.
fn valve_knee_problem(extra: &str) -> fp_core::problem::Problem {
    fp_core::config::Config::from_toml_str(&format!(
        r#"
[grid]
n = [3, 90, 3, 72]
theta_k = [-0.6, 1.2]
omega_h = [-3.0, 3.0]
omega_k = [-2.0, 4.0]
[model]
kind = "linear"
stiffness = [1.0, 4.0]
damping = [1.0, 0.5]
[model.knee]
valve = 0.5
damping = [0.2, 3.0]
[noise]
kind = "white"
diffusion = [[0.1, 0.0], [0.0, 0.3]]
[initial]
kind = "gaussian"
mean = [0.0, 0.0, 0.0, 2.0]
std = [0.3, 0.05, 0.3, 0.3]
[time]
t_end = 1.2
dt = 0.01
save_every = 1.2
[analysis.limit_state]
band_deg = [35, 50]
threshold = 0.05
definition = "over_swing"
{extra}
"#,
    ))
    .unwrap()
    .build(std::path::Path::new("."))
    .unwrap()
}

/// The semi-Lagrangian step of [`valve_knee_problem`] with two valve settings (0.3 and
/// 0.8, effort rate 0.5) on its control grid of `cells`, with the band's lower edge (rad).
fn valve_step(cells: Option<[usize; 4]>) -> (fp_core::problem::Problem, Grid, SemiLagrangian, f64) {
    let p = valve_knee_problem("");
    let (lo, hi) = (35f64.to_radians(), 50f64.to_radians());
    let g = fp_core::control::control_grid(&p, cells, lo, hi);
    let here = std::path::Path::new(".");
    let models = fp_core::control::valve_models(&p, here, &[0.3, 0.8]).unwrap();
    let sys = fp_core::control::ValveSystem {
        values: vec![0.3, 0.8],
        models,
        effort_rate: 0.5,
    };
    let sl = SemiLagrangian::new(&sys, &g, p.dt, true);
    (p, g, sl, lo)
}

/// The Monte Carlo's own over-the-swing probability (max above `hi` or below `lo`, or
/// left the domain) and its standard error.
fn mc_over_swing(p: &fp_core::problem::Problem, r: &fp_core::mc::McResult) -> (f64, f64) {
    let mk = fp_core::mc::summarize(p, r).max_knee.unwrap();
    (mk.probability_outside, mk.standard_error)
}

/// The knee-only problem's grid for the control: one hip cell (the hip is uncoupled).
const KNEE_CELLS: [usize; 4] = [1, 180, 1, 144];

#[test]
fn closed_loop_monte_carlo_gives_the_predicted_risk_and_beats_every_constant_valve() {
    use fp_core::control::{solve, valve_models};
    use fp_core::mc::{monte_carlo_closed_loop, monte_carlo_with, ClosedLoop};
    let p = valve_knee_problem("");
    let here = std::path::Path::new(".");
    pool().install(|| {
        let sol = solve(&p, here, Some(KNEE_CELLS)).unwrap();
        let r = &sol.report;
        // The comparison principle of a monotone scheme: the optimum lies below every
        // constant valve's value at every state (both modes), to round-off.
        let worst = sol
            .value
            .iter()
            .zip(&sol.constant_value)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| x - y))
            .fold(f64::MIN, f64::max);
        assert!(worst <= 1e-12, "optimum above the best constant by {worst:e}");
        assert!(r.dynamic_programming_cost <= r.optimal.cost + 1e-12);
        let policy = sol.feedback.as_ref().unwrap();
        let models = valve_models(&p, here, &policy.values).unwrap();
        let closed = ClosedLoop {
            models: &models,
            policy,
        };
        let mc = monte_carlo_closed_loop(&p, &closed, 100_000, 3, 5, None).unwrap();
        let (pm, se) = mc_over_swing(&p, &mc);
        let mut cfg = p.config.clone();
        cfg.model.knee.as_mut().unwrap().valve = Some(r.constant.valve);
        let bp = cfg.build(here).unwrap();
        let mcc = monte_carlo_with(&bp, 100_000, 3, 5, None).unwrap();
        let (pc, sec) = mc_over_swing(&bp, &mcc);
        eprintln!(
            "constants {:?}: best u = {} predicted {:.4}, MC {pc:.4} +- {sec:.4}; \
             optimal feedback predicted {:.4} (DP {:.4}), closed-loop MC {pm:.4} +- {se:.4}; {:.1} s",
            r.constant.probabilities,
            r.constant.valve,
            r.constant.probability,
            r.optimal.probability,
            r.dynamic_programming_cost,
            r.wall_s
        );
        // The closed loop is far safer than the best constant valve, in the simulation
        // as in the prediction.
        assert!(pm + 5.0 * se < pc - 5.0 * sec, "feedback {pm} vs constant {pc}");
        assert!(r.optimal.probability < r.constant.probability - 0.2);
        // Predicted against simulated: the scheme's discretization error at this grid
        // (it overstates both, by about the same).
        assert!((r.optimal.probability - pm).abs() < 0.015, "feedback: predicted {} vs MC {pm}", r.optimal.probability);
        assert!((r.constant.probability - pc).abs() < 0.016, "constant: predicted {} vs MC {pc}", r.constant.probability);
    });
}

#[test]
fn forward_step_is_the_exact_adjoint_and_the_schedule_sits_between_feedback_and_constant() {
    use fp_core::control::solve;
    let here = std::path::Path::new(".");
    let cells = Some([1, 90, 1, 72]);
    pool().install(|| {
        // <p0, V0> of a fixed valve equals the forward pass's cost, both modes.
        let (p, g, sl, lo) = valve_step(cells);
        let k_lo = ((lo - g.lo[1]) / g.d[1]).round() as usize;
        let dp = Dp {
            sl: &sl,
            objective: Objective::OverSwing { k_lo },
            timing: Timing::new(p.dt, p.n_steps, 1),
            tick: None,
        };
        let p0 = fp_core::solver::gaussian_density(&g, p.initial_mean, p.initial_std);
        for iu in 0..2 {
            let f = move |_: usize, _: usize, _: usize| iu;
            let back = dp.pair(&dp.initial_modes(&p0), &dp.evaluate(&f, true));
            let mut pm = dp.initial_modes(&p0);
            let acc = dp.forward(&mut pm, 0, dp.timing.steps(), iu, true);
            let fwd = acc + dp.pair(&pm, &dp.terminal());
            eprintln!(
                "valve {}: backward {back:.12}, forward {fwd:.12}",
                sl.values[iu]
            );
            assert!(
                (back - fwd).abs() < 1e-12,
                "adjoint mismatch {:e}",
                back - fwd
            );
        }
        let fb = solve(&p, here, cells).unwrap().report;
        let sc = solve(
            &valve_knee_problem("[control]\nkind = \"schedule\"\nphases = 6"),
            here,
            cells,
        )
        .unwrap()
        .report;
        let s = sc.schedule.as_ref().unwrap();
        eprintln!(
            "schedule {:?} over {:?} s: {:.4} after {} sweeps; feedback {:.4}; best constant {:.4}",
            s.index.iter().map(|&i| s.values[i]).collect::<Vec<_>>(),
            s.edges_s,
            sc.optimal.cost,
            sc.sweeps,
            fb.dynamic_programming_cost,
            sc.constant.cost
        );
        assert!(sc.optimal.cost <= sc.constant.cost + 1e-12);
        assert!(fb.dynamic_programming_cost <= sc.optimal.cost + 1e-12);
    });
}

#[test]
fn at_peak_objective_ends_at_the_noiseless_peak_and_keeps_the_comparison_principle() {
    use fp_core::control::solve;
    let mut cfg = valve_knee_problem("").config.clone();
    cfg.analysis.limit_state.as_mut().unwrap().definition = Some("at_peak_median".into());
    let p = cfg.build(std::path::Path::new(".")).unwrap();
    pool().install(|| {
        let sol = solve(&p, std::path::Path::new("."), Some([1, 90, 1, 72])).unwrap();
        let r = &sol.report;
        // The knee of theta'' = -4 theta - g omega from (0, 2) at the config's valve
        // (g = 0.2 + 0.5 * 2.8) peaks at atan(w_d / (zeta w_n)) / w_d.
        let (wn, g) = (2.0f64, 0.2 + 0.5 * 2.8);
        let zeta = g / (2.0 * wn);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let t_peak = (wd / (zeta * wn)).atan() / wd;
        eprintln!(
            "horizon {:.3} s (peak {t_peak:.4} s): optimal {:.4}, best constant u = {} {:.4}",
            r.horizon_s, r.optimal.probability, r.constant.valve, r.constant.probability
        );
        assert!((r.horizon_s - t_peak).abs() <= p.dt);
        assert_eq!(sol.value.len(), 1);
        let worst = sol.value[0]
            .iter()
            .zip(&sol.constant_value[0])
            .map(|(a, b)| a - b)
            .fold(f64::MIN, f64::max);
        assert!(
            worst <= 1e-12,
            "optimum above the best constant by {worst:e}"
        );
        assert!(r.optimal.probability < r.constant.probability);
        assert!(sol.value[0].iter().all(|v| (0.0..=1.0).contains(v)));
    });
}

/// The expectation `(S_u V)(c)` is the sum of `w V(node)` over the step's nodes taken in
/// their order, bitwise: for every cell and valve of a grid with all four axes resolved,
/// so that foot points between centres in every direction (summed without the node
/// list) and foot points at the window faces and velocity walls (summed node by node)
/// both occur, with values of no pattern in `V` and distinct values of leaving. In both
/// modes: without a switch, and with the knee window ending at the band's lower edge
/// (where a step's nodes carry no switch weight; otherwise the expectation resolves it
/// foot point by foot point, and the step's node lists in a different order).
#[test]
fn expectation_is_the_ordered_sum_over_the_step_nodes() {
    use fp_core::control::semi_lagrangian::Node;
    let (_, g, sl, lo) = valve_step(Some([4, 18, 5, 12]));
    let k_lo = ((lo - g.lo[1]) / g.d[1]).round() as usize;
    let v: Vec<f64> = (0..g.cells()).map(|i| scattered_value(i, 0)).collect();
    let va: Vec<f64> = (0..g.cells()).map(|i| scattered_value(i, 1)).collect();
    let (vb, ve) = (1.0, 0.375);
    let (mut out, mut other) = (Vec::new(), Vec::new());
    let (mut interior, mut edge, mut compared) = (0usize, 0usize, [0usize; 2]);
    for (mode, switch) in [None, Some(k_lo)].into_iter().enumerate() {
        for iu in 0..2 {
            for c in 0..g.cells() {
                sl.step_nodes(iu, c, switch, &mut out, &mut other);
                if !other.is_empty() {
                    assert!(switch.is_some(), "resolved switch nodes without a switch");
                    continue;
                }
                let mut want = 0.0;
                for &(n, w) in &out {
                    want += w * match n {
                        Node::Cell(i) => v[i],
                        Node::Barrier => vb,
                        Node::Exit => ve,
                        Node::Switch => unreachable!("switch nodes are resolved"),
                    };
                }
                let got = sl.expect(iu, c, &v, (vb, ve), switch.map(|k| (k, &va[..])));
                assert_eq!(
                    got.to_bits(),
                    want.to_bits(),
                    "mode {mode} valve {iu} cell {c}: {got} vs {want}"
                );
                compared[mode] += 1;
                // Four foot points; one with 16 cell nodes lies between centres
                // throughout.
                let (feet, nf) = sl.feet(iu, c);
                for &y in feet.iter().take(nf) {
                    let mut nodes = Vec::new();
                    sl.nodes(y, [0.0; 2], 1.0, switch, &mut nodes);
                    if nodes.len() == 16 && nodes.iter().all(|n| matches!(n.0, Node::Cell(_))) {
                        interior += 1;
                    } else {
                        edge += 1;
                    }
                }
            }
        }
    }
    eprintln!(
        "{interior} foot points between centres, {edge} at faces or walls; \
         {compared:?} cells compared without and with the switch"
    );
    assert!(interior > 1000 && edge > 1000, "{interior} {edge}");
    assert!(compared[1] > compared[0] / 2, "{compared:?}");
}

/// A value in `(0.2, 1)` of no pattern over the cells `i` (golden-ratio steps), distinct
/// per `mode`: values of `V` for the expectation tests.
fn scattered_value(i: usize, mode: usize) -> f64 {
    let x = (i + 7 * mode) as f64 * 0.618_033_988_749_895;
    (x.fract() * 0.9 + 0.05).sqrt()
}

/// A control's choice at `(mode, cell)` given its value per control index: the value
/// and the index chosen.
type PickOne<'a> = dyn Fn(usize, usize, &dyn Fn(usize) -> f64) -> (f64, u8) + 'a;

/// The backward step forms the two modes of a cell together and leaves mode 1 out where
/// the mode switch overwrites it: its values and controls must be those of one
/// `expect` per mode, cell and control, bitwise, under the minimum (ties to the lowest
/// control) and under given controls (the same for both modes, and different).
#[test]
fn backward_step_is_one_expectation_per_mode_cell_and_valve() {
    use fp_core::control::dp::Pick;
    let (p, g, sl, lo) = valve_step(Some([4, 18, 5, 12]));
    let k_lo = ((lo - g.lo[1]) / g.d[1]).round() as usize;
    let n = g.cells();
    let v: Vec<Vec<f64>> = (0..2)
        .map(|m| (0..n).map(|i| scattered_value(i, m)).collect())
        .collect();
    let dp = Dp {
        sl: &sl,
        objective: Objective::OverSwing { k_lo },
        timing: Timing::new(p.dt, 4, 1),
        tick: None,
    };
    let plane = g.n[2] * g.n[3];
    let above = |x: usize| (x / plane) % g.n[1] >= k_lo;
    assert!((0..n).any(above) && !(0..n).all(above));
    // The reference: each mode on every cell, then mode 1 := mode 0 at and above k_lo.
    let reference = |pick: &PickOne<'_>| {
        let mut o = vec![vec![0.0; n]; 2];
        let mut a = vec![vec![0u8; n]; 2];
        for m in 0..2 {
            for x in 0..n {
                let q = |iu: usize| {
                    let sw = (m == 1).then_some((k_lo, &v[0][..]));
                    sl.expect(iu, x, &v[m], (1.0, 1.0), sw) + p.dt * sl.cost(iu, x)
                };
                (o[m][x], a[m][x]) = pick(m, x, &q);
            }
        }
        for x in (0..n).filter(|&x| above(x)) {
            o[1][x] = o[0][x];
            a[1][x] = a[0][x];
        }
        (o, a)
    };
    let min = |_: usize, _: usize, q: &dyn Fn(usize) -> f64| {
        let (mut b, mut bi) = (f64::INFINITY, 0u8);
        for iu in 0..sl.values.len() {
            if q(iu) < b {
                (b, bi) = (q(iu), iu as u8);
            }
        }
        (b, bi)
    };
    let same = |_: usize, x: usize| (x * 7) % 3 % 2;
    let differ = |m: usize, x: usize| (x + m) % 2;
    let mut chosen = [0usize; 2];
    for (name, pick) in [
        ("min", None),
        (
            "same control",
            Some(&same as &(dyn Fn(usize, usize) -> usize + Sync)),
        ),
        ("controls per mode", Some(&differ)),
    ] {
        let (want_o, want_a) = match pick {
            None => reference(&min),
            Some(f) => reference(&|m, x, q| (q(f(m, x)), f(m, x) as u8)),
        };
        let mut o = vec![vec![0.0; n]; 2];
        let mut a = vec![vec![0u8; n]; 2];
        let pk = match pick {
            None => Pick::Min,
            Some(f) => Pick::Fixed(f),
        };
        dp.step_back(&v, &mut o, &mut a, &pk, true);
        for m in 0..2 {
            for x in 0..n {
                assert_eq!(
                    o[m][x].to_bits(),
                    want_o[m][x].to_bits(),
                    "{name}: mode {m} cell {x}: {} vs {}",
                    o[m][x],
                    want_o[m][x]
                );
                assert_eq!(a[m][x], want_a[m][x], "{name}: mode {m} cell {x}");
            }
        }
        if pick.is_none() {
            for m in 0..2 {
                chosen[m] = a[m].iter().filter(|&&u| u == 1).count();
            }
        }
    }
    // The minimum picks both valves in both modes somewhere.
    eprintln!("cells choosing the second valve per mode: {chosen:?} of {n}");
    assert!(chosen.iter().all(|&c| c > 0 && c < n), "{chosen:?}");
}

/// The progress count of a control solve: it rises after every backward step, by the
/// number of settings the step evaluates (all of them when minimizing, one under a given
/// control), and ends at the announced total for a feedback valve (each constant setting,
/// the minimization, the policy's evaluation; twice each evaluation with an effort
/// penalty); a schedule announces none. The solve's results are those of `solve`.
#[test]
fn control_progress_counts_every_backward_step_up_to_its_total() {
    use fp_core::control::{solve, solve_with_progress, ControlProgress};
    use std::sync::Mutex;
    let here = std::path::Path::new(".");
    let cells = Some([1, 30, 1, 24]);
    for (extra, nu, effort, schedule) in [
        ("[control]\nvalues = [0.2, 0.5, 0.9]", 3u64, false, false),
        (
            "[control]\nvalues = [0.2, 0.9]\neffort = 0.1",
            2,
            true,
            false,
        ),
        (
            "[control]\nkind = \"schedule\"\nphases = 3\nvalues = [0.2, 0.9]",
            2,
            false,
            true,
        ),
    ] {
        let p = valve_knee_problem(extra);
        let seen = Mutex::new(Vec::<ControlProgress>::new());
        let sol = pool().install(|| {
            solve_with_progress(&p, here, cells, &|c| seen.lock().unwrap().push(c)).unwrap()
        });
        let seen = seen.into_inner().unwrap();
        let steps = p.n_steps as u64;
        let mut last = 0;
        for c in &seen {
            let step = c.done - last;
            assert!(step == 1 || step == nu, "{extra}: a step counted {step}");
            last = c.done;
        }
        if schedule {
            assert!(seen.iter().all(|c| c.total.is_none()), "{extra}");
            assert!(last > steps, "{extra}: {last}");
        } else {
            let twice = 1 + u64::from(effort);
            let total = steps * (nu * twice + nu + twice);
            assert!(seen.iter().all(|c| c.total == Some(total)), "{extra}");
            assert_eq!(last, total, "{extra}");
            // One count per backward step: the minimizing pass's `steps`, and the others.
            assert_eq!(
                seen.len() as u64,
                steps + steps * (nu * twice + twice),
                "{extra}"
            );
        }
        let plain = pool().install(|| solve(&p, here, cells).unwrap());
        let bits = |r: &fp_core::control::PolicyRisk| [r.probability.to_bits(), r.cost.to_bits()];
        assert_eq!(
            bits(&plain.report.optimal),
            bits(&sol.report.optimal),
            "{extra}"
        );
        assert_eq!(plain.value, sol.value, "{extra}");
    }
}
