//! Kernel regression: recovers a known 1-DOF pendulum acceleration field where
//! the data are, and falls back to the prior far from them.

use fp_core::config::Config;
use fp_core::identify::kernel::kernel_regression;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn pendulum(damping: f64) -> fp_core::problem::Problem {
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

// ---------------------------------------------------------------------------------------
// Neural SDE (`model.kind = "mlp"`): the native evaluation of exported weights.

mod mlp {
    use std::path::Path;

    use fp_core::config::Config;
    use fp_core::model::cached::CachedModel;
    use fp_core::model::{Model, PlaneCoeffs, VelDiffusion};
    use safetensors::tensor::{Dtype, TensorView};

    /// A 5-3-2 drift net and a 5-3 diffusion net with the given weights, as safetensors.
    fn write_weights(dir: &Path, scale_last: f64) -> Vec<f64> {
        let w0: Vec<f64> = (0..15).map(|i| 0.1 * ((i as f64) - 7.0)).collect();
        let b0 = vec![0.1, -0.2, 0.3];
        let w1: Vec<f64> = (0..6)
            .map(|i| scale_last * (0.5 - 0.2 * i as f64))
            .collect();
        let b1 = vec![0.05 * scale_last, -0.1 * scale_last];
        let v0: Vec<f64> = (0..15).map(|i| 0.05 * ((i % 4) as f64)).collect();
        let c0 = vec![0.2, 0.1, -0.3];
        let bytes = |v: &Vec<f64>| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let t = [
            ("drift.0.weight", vec![3, 5], bytes(&w0)),
            ("drift.0.bias", vec![3], bytes(&b0)),
            ("drift.2.weight", vec![2, 3], bytes(&w1)),
            ("drift.2.bias", vec![2], bytes(&b1)),
            ("diffusion.0.weight", vec![3, 5], bytes(&v0)),
            ("diffusion.0.bias", vec![3], bytes(&c0)),
        ];
        let views: Vec<(String, TensorView)> = t
            .iter()
            .map(|(n, s, b)| {
                (
                    n.to_string(),
                    TensorView::new(Dtype::F64, s.clone(), b).unwrap(),
                )
            })
            .collect();
        let data = safetensors::serialize(views, None).unwrap();
        std::fs::write(dir.join("net.safetensors"), data).unwrap();
        let desc = serde_json::json!({
            "format": "fpgait-neural-sde", "version": 1,
            "inputs": ["theta_h", "theta_k", "omega_h", "omega_k", "u"],
            "input_mean": [0.3, 0.6, 0.0, 0.0, 0.5],
            "input_std": [0.3, 0.4, 2.0, 4.0, 0.3],
            "activation": "tanh",
            "drift": {"layers": ["drift.0", "drift.2"]},
            "diffusion": {"layers": ["diffusion.0"]},
            "drift_scale": [10.0, 20.0],
            "diffusion_scale": 1.5,
            "gate_radius": 2.0,
            "valve": 0.4,
            "prior": {"kind": "two_link", "preset": "prosthetic", "hip": {"damping": 0.3}},
        });
        std::fs::write(
            dir.join("net.json"),
            serde_json::to_string_pretty(&desc).unwrap(),
        )
        .unwrap();
        let mut all = w0;
        all.extend(b0);
        all.extend(w1);
        all.extend(b1);
        all.extend(v0);
        all.extend(c0);
        all
    }

    /// A small 4D problem around a `[model]` table.
    fn problem_toml(model: &str) -> String {
        format!(
            r#"
[grid]
n = [8, 8, 6, 6]
omega_h = [-4.0, 4.0]
omega_k = [-8.0, 8.0]
[model]
{model}
[initial]
kind = "gaussian"
mean = [0.3, 0.6, 0.0, 0.0]
std = [0.2, 0.2, 0.5, 0.5]
[time]
t_end = 0.02
dt = 0.01
"#
        )
    }

    /// The error (its message) of building the problem of config text `toml` in `dir`.
    fn build_error(toml: &str, dir: &Path) -> String {
        Config::from_toml_str(toml)
            .unwrap()
            .build(dir)
            .err()
            .expect("the config should be refused")
            .to_string()
    }

    /// The `mlp` model of `write_weights`, plus `extra` keys.
    fn config(extra: &str) -> String {
        problem_toml(&format!(
            "kind = \"mlp\"\nfile = \"net.safetensors\"\n{extra}"
        ))
    }

    /// The description's prior as a `two_link` problem at valve `valve`.
    fn prior(valve: f64) -> fp_core::problem::Problem {
        let m = format!("kind = \"two_link\"\npreset = \"prosthetic\"\nhip = {{ damping = 0.3 }}\nknee = {{ valve = {valve} }}");
        Config::from_toml_str(&problem_toml(&m))
            .unwrap()
            .build(Path::new("."))
            .unwrap()
    }

    /// Hand evaluation of the little nets of `write_weights`.
    fn by_hand(w: &[f64], x: [f64; 4], u: f64) -> ([f64; 2], [f64; 3]) {
        let mean = [0.3, 0.6, 0.0, 0.0, 0.5];
        let std = [0.3, 0.4, 2.0, 4.0, 0.3];
        let v = [x[0], x[1], x[2], x[3], u];
        let z: Vec<f64> = (0..5).map(|i| (v[i] - mean[i]) / std[i]).collect();
        let (w0, b0, w1, b1, v0, c0) = (
            &w[0..15],
            &w[15..18],
            &w[18..24],
            &w[24..26],
            &w[26..41],
            &w[41..44],
        );
        let h: Vec<f64> = (0..3)
            .map(|o| (b0[o] + (0..5).map(|i| w0[o * 5 + i] * z[i]).sum::<f64>()).tanh())
            .collect();
        let n: Vec<f64> = (0..2)
            .map(|o| b1[o] + (0..3).map(|i| w1[o * 3 + i] * h[i]).sum::<f64>())
            .collect();
        let gate = (-0.5
            * z.iter()
                .map(|zi| (zi.abs() - 2.0f64).max(0.0).powi(2))
                .sum::<f64>())
        .exp();
        let m: Vec<f64> = (0..3)
            .map(|o| c0[o] + (0..5).map(|i| v0[o * 5 + i] * z[i]).sum::<f64>())
            .collect();
        let sp = |t: f64| (1.0 + t.exp()).ln();
        let (l11, l21, l22) = (1.5 * sp(m[0]), 1.5 * m[1], 1.5 * sp(m[2]));
        (
            [gate * 10.0 * n[0], gate * 20.0 * n[1]],
            [
                0.5 * l11 * l11,
                0.5 * l11 * l21,
                0.5 * (l21 * l21 + l22 * l22),
            ],
        )
    }

    #[test]
    fn native_mlp_matches_a_hand_evaluation_and_reverts_to_the_prior() {
        let dir = std::env::temp_dir().join(format!("fpgait-mlp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let w = write_weights(&dir, 1.0);
        let p = Config::from_toml_str(&config(""))
            .unwrap()
            .build(&dir)
            .unwrap();
        let pr = prior(0.4);
        let states = [
            [0.3, 0.6, 0.5, -1.0],
            [0.1, 1.0, -2.0, 3.0],
            [0.5, 0.2, 1.0, 0.5],
        ];
        for x in states {
            let (corr, d) = by_hand(&w, x, 0.4);
            let a = p.model.accel(x);
            let a0 = pr.model.accel(x);
            for i in 0..2 {
                let want = a0[i] + corr[i];
                assert!(
                    (a[i] - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "accel {i}: {} vs {want}",
                    a[i]
                );
            }
            let dm = p.model.diffusion(x);
            for (got, want) in [dm.d33, dm.d34, dm.d44].iter().zip(d) {
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs().max(1e-3),
                    "D: {got} vs {want}"
                );
            }
        }
        // The batched evaluation the Monte Carlo uses is bitwise the pointwise one.
        let mut ab = [[0.0; 2]; 3];
        let mut db = [VelDiffusion::default(); 3];
        p.model.accel_batch(&states, &mut ab);
        p.model.diffusion_batch(&states, &mut db);
        for (i, x) in states.iter().enumerate() {
            assert_eq!(ab[i].map(f64::to_bits), p.model.accel(*x).map(f64::to_bits));
            let bits = |d: VelDiffusion| [d.d33, d.d34, d.d44].map(f64::to_bits);
            assert_eq!(bits(db[i]), bits(p.model.diffusion(*x)));
        }
        // Far outside the data box (|z| >> r) the correction is gone: the pendulum prior.
        let far = [3.0, 0.6, 0.0, 0.0]; // z_h = 9, gate = exp(-24.5)
        let (a, a0) = (p.model.accel(far), pr.model.accel(far));
        assert!(
            (a[0] - a0[0]).abs() < 1e-9 * a0[0].abs().max(1.0)
                && (a[1] - a0[1]).abs() < 1e-9 * a0[1].abs().max(1.0)
        );
        // `model.knee.valve` overrides the description's valve, in the prior and the input.
        let p7 = Config::from_toml_str(&config("knee = { valve = 0.7 }"))
            .unwrap()
            .build(&dir)
            .unwrap();
        let x = states[0];
        let (corr, _) = by_hand(&w, x, 0.7);
        let want = prior(0.7).model.accel(x)[1] + corr[1];
        assert!((p7.model.accel(x)[1] - want).abs() < 1e-12 * want.abs().max(1.0));
        // The plane cache hands the solver bitwise the inner model's coefficients.
        let g = &p.grid;
        let inner: std::sync::Arc<dyn Model> = std::sync::Arc::new(
            fp_core::model::mlp::NeuralSdeModel::load(
                &dir.join("net.safetensors"),
                fp_core::model::factory::two_link_parameters(
                    &serde_json::from_value(serde_json::json!({"kind": "two_link", "preset": "prosthetic", "hip": {"damping": 0.3}})).unwrap(),
                )
                .unwrap(),
                &serde_json::from_str(&std::fs::read_to_string(dir.join("net.json")).unwrap()).unwrap(),
                None,
            )
            .unwrap(),
        );
        let cached = CachedModel::new(inner.clone(), g).unwrap();
        let (mut c1, mut c2) = (PlaneCoeffs::new(g), PlaneCoeffs::new(g));
        for (ih, ik) in [(0, 0), (3, 5), (7, 7)] {
            inner.fill_velocity_plane(g, ih, ik, &mut c1);
            cached.fill_velocity_plane(g, ih, ik, &mut c2);
            assert_eq!(
                (&c1.bh, &c1.bk, &c1.dh, &c1.dk, &c1.d34),
                (&c2.bh, &c2.bk, &c2.dh, &c2.dk, &c2.d34)
            );
        }
        // And the solver runs on it and conserves mass before renormalization.
        let sum = fp_core::run::solve(&p, &mut |_| Ok(()), &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(sum.model, "mlp");
        assert!(
            sum.mass.max_abs_error_before_renorm < 1e-10,
            "{}",
            sum.mass.max_abs_error_before_renorm
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    /// `model.tabulate`: the networks on a lattice over the grid's box. The build reports
    /// its measured error, the summaries carry it, and the Fokker–Planck solve and the
    /// Monte Carlo (same seed, so the same random numbers) follow the exact network's to
    /// within that error's effect. Measured: 1.6 % of the correction's scale and 0.02 %
    /// of `D`'s on this lattice; largest gaps in the means 9.5e-5 (solver) and 1.9e-4
    /// (Monte Carlo). A key for the wrong kind and bad counts are refused.
    #[test]
    fn tabulated_networks_follow_the_exact_ones() {
        let dir = std::env::temp_dir().join(format!("fpgait-mlp-tab-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write_weights(&dir, 1.0);
        let build = |extra: &str| Config::from_toml_str(&config(extra)).unwrap().build(&dir);
        let exact = build("").unwrap();
        let tab = build("tabulate = [65, 65, 17, 17]").unwrap();
        assert!(exact.model.tabulation().is_none());
        let r = tab.model.tabulation().unwrap();
        let g = &tab.grid;
        assert_eq!(r.nodes, [65, 65, 17, 17]);
        assert!(
            r.describe().contains("65x65x17x17 nodes"),
            "{}",
            r.describe()
        );
        assert_eq!(r.lo, g.lo);
        assert!((r.hi[3] - 8.0).abs() < 1e-12 && (r.hi[0] - std::f64::consts::PI).abs() < 1e-12);
        assert!(r.max_accel_error < 0.02 * r.accel_scale, "{r:?}");
        assert!(r.max_diffusion_error < 5e-4 * r.diffusion_scale, "{r:?}");

        let solve = |p: &fp_core::problem::Problem| {
            fp_core::run::solve(p, &mut |_| Ok(()), &mut |_| {
                std::ops::ControlFlow::Continue(())
            })
            .unwrap()
        };
        let (se, st) = (solve(&exact), solve(&tab));
        assert!(se.model_tabulation.is_none());
        assert_eq!(st.model_tabulation, Some(r));
        let gap = |a: &fp_core::run::Moments, b: &fp_core::run::Moments| {
            a.mean
                .iter()
                .flatten()
                .zip(b.mean.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        let fp_gap = gap(&se.moments, &st.moments);
        assert!(fp_gap < 2e-4, "solver means {fp_gap}");

        use fp_core::mc::{monte_carlo_opts, summarize, McOptions};
        let mc = |p: &fp_core::problem::Problem| {
            let res = monte_carlo_opts(p, None, 2000, 7, &McOptions::weak2(2), None).unwrap();
            summarize(p, &res)
        };
        let (me, mt) = (mc(&exact), mc(&tab));
        assert_eq!(mt.model_tabulation, Some(r));
        let mc_gap = gap(&me.moments, &mt.moments);
        assert!(mc_gap < 4e-4, "Monte Carlo means {mc_gap}");
        eprintln!("tabulation {r:?}: mean gaps FP {fp_gap:.2e}, MC {mc_gap:.2e}");

        let e = build_error(&config("tabulate = [33, 33, 17]"), &dir);
        assert!(
            e.contains("model.tabulate") && e.contains("four node counts"),
            "{e}"
        );
        let two_link = problem_toml("kind = \"two_link\"\ntabulate = [9, 9, 9, 9]");
        let e = build_error(&two_link, &dir);
        assert!(
            e.contains("model.tabulate") && e.contains("two_link"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_weights_and_descriptions_are_named() {
        let dir = std::env::temp_dir().join(format!("fpgait-mlp-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write_weights(&dir, 1.0);
        let build = |extra: &str| {
            Config::from_toml_str(&config(extra))
                .unwrap()
                .build(&dir)
                .err()
                .map(|e| e.to_string())
        };
        let e = build("description = \"nothere.json\"").unwrap();
        assert!(e.contains("nothere.json"), "{e}");
        let e = build("knee = { valve = 1.5 }").unwrap();
        assert!(
            e.contains("model.knee.valve") && e.contains("[0, 1]"),
            "{e}"
        );
        let e = build_error(
            &config("").replace("[initial]", "[noise]\ntorque_std = [1.0, 0.5]\n[initial]"),
            &dir,
        );
        assert!(e.contains("noise"), "{e}");
        // A layer with the wrong width.
        let desc = std::fs::read_to_string(dir.join("net.json")).unwrap();
        std::fs::write(
            dir.join("bad.json"),
            desc.replace("\"diffusion.0\"", "\"drift.0\", \"drift.2\""),
        )
        .unwrap();
        let e = build("description = \"bad.json\"").unwrap();
        assert!(
            e.contains("drift.2.weight") && e.contains("expected 3"),
            "{e}"
        );
        std::fs::write(
            dir.join("bad2.json"),
            desc.replace("\"drift.2\"", "\"drift.9\""),
        )
        .unwrap();
        let e = build("description = \"bad2.json\"").unwrap();
        assert!(e.contains("drift.9.weight") && e.contains("missing"), "{e}");
        // Keys of other model kinds are refused for `table` too (not silently ignored).
        let e = build_error(
            &problem_toml("kind = \"table\"\nfile = \"t.npz\"\ndescription = \"net.json\""),
            &dir,
        );
        assert!(
            e.contains("model.description") && e.contains("table"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
