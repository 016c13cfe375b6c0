//! Model tests: two-link mechanics (energy, mass matrix, the fast plane path against the
//! pointwise definition), diffusion from generalized torques, table validation.

use std::sync::Arc;

use fp_core::grid::{Axis, Grid};
use fp_core::model::linear::LinearModel;
use fp_core::model::table::TableModel;
use fp_core::model::two_link::{Preset, TwoLinkModel};
use fp_core::model::{fill_plane_pointwise, Model, PlaneCoeffs, VelDiffusion};
use fp_core::noiseless::rk4_step;
use fp_core::scheme::SchemeParams;
use fp_core::solver::{gaussian_density, Solver};
use fp_core::FpError;
use ndarray::{ArrayD, IxDyn};

fn frictionless() -> TwoLinkModel {
    let mut m = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    m.hip.damping = 0.0;
    m.hip.stiffness = 0.0;
    m.knee.flexion_damping = [0.0, 0.0];
    m.knee.extension_damping = [0.0, 0.0];
    m
}

#[test]
fn winter_preset_matches_the_published_fractions() {
    let m = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    assert!((m.thigh.mass - 7.5).abs() < 1e-12);
    assert!((m.shank.mass - 4.575).abs() < 1e-12);
    assert!((m.thigh.length - 0.42875).abs() < 1e-12);
    assert!((m.shank.com - 0.606 * 0.246 * 1.75).abs() < 1e-12);
    let rg = 0.416 * 0.246 * 1.75;
    assert!((m.shank.inertia - 4.575 * rg * rg).abs() < 1e-12);
    let p = TwoLinkModel::preset(Preset::Prosthetic, 75.0, 1.75);
    assert!(p.shank.mass < m.shank.mass && p.thigh == m.thigh);
}

#[test]
fn noiseless_two_link_conserves_energy_without_damping() {
    let m = frictionless();
    let mut x = [0.4, 0.9, 2.0, -3.0];
    let e0 = m.energy(x);
    let h = 1e-4;
    let mut max_rel: f64 = 0.0;
    for _ in 0..20000 {
        x = rk4_step(&m, x, h);
        max_rel = max_rel.max(((m.energy(x) - e0) / e0.abs()).abs());
    }
    assert!(max_rel < 1e-9, "relative energy drift {max_rel}");
    // With damping the energy decreases.
    let md = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    let mut y = [0.4, 0.9, 2.0, -3.0];
    let f0 = md.energy(y);
    for _ in 0..5000 {
        y = rk4_step(&md, y, h);
    }
    assert!(md.energy(y) < f0);
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_on_the_grid() {
    for preset in [Preset::Adult, Preset::Prosthetic] {
        let m = TwoLinkModel::preset(preset, 75.0, 1.75);
        let grid = Grid::two_dof([8, 720, 4, 4], [-1.0, 1.0], [-1.0, 1.0]).unwrap();
        for k in 0..grid.n[1] {
            let mm = m.mass_matrix(grid.centre(Axis::ThetaK, k));
            assert_eq!(mm[0][1], mm[1][0]);
            let det = mm[0][0] * mm[1][1] - mm[0][1] * mm[1][0];
            assert!(
                mm[0][0] > 0.0 && det > 0.0,
                "{preset:?} theta_k #{k}: M = {mm:?}"
            );
            let d = m.diffusion([0.0, grid.centre(Axis::ThetaK, k), 0.0, 0.0]);
            assert!(d.d33 > 0.0 && d.d44 > 0.0 && d.d34 * d.d34 <= d.d33 * d.d44 * (1.0 + 1e-12));
        }
    }
}

#[test]
fn diffusion_is_half_m_inverse_sigma_m_inverse_transpose() {
    let m = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    let tk = 0.8;
    let mm = m.mass_matrix(tk);
    let det = mm[0][0] * mm[1][1] - mm[0][1] * mm[1][0];
    let mi = [
        [mm[1][1] / det, -mm[0][1] / det],
        [-mm[1][0] / det, mm[0][0] / det],
    ];
    let s = [m.torque_std[0].powi(2), m.torque_std[1].powi(2)];
    let mut d = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            for k in 0..2 {
                d[i][j] += 0.5 * mi[i][k] * s[k] * mi[j][k];
            }
        }
    }
    let got = m.diffusion([0.1, tk, 1.0, -1.0]);
    for (a, b) in [(got.d33, d[0][0]), (got.d34, d[0][1]), (got.d44, d[1][1])] {
        assert!((a - b).abs() <= 1e-14 * b.abs().max(1e-300), "{a} vs {b}");
    }
}

/// The two-link model's batched drift and diffusion (vectorized `sin`, `cos`, `tanh` over
/// a batch) are bitwise its one-state evaluations, on a batch longer than one block of
/// the slice loops, with angles beyond the branch-free range of `sin_cos` among them;
/// and the drift stays within a few ulp of the same formulas on the C library's `sin`,
/// `cos` and `tanh`, written out here with its own order of operations (measured:
/// 1.2e-14 relative to the drift or to 1e-3 rad/s^2, whichever is larger).
#[test]
fn two_link_batches_are_the_pointwise_values_bitwise() {
    let m = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    let mut xs: Vec<[f64; 4]> = (0..150)
        .map(|i| {
            let t = i as f64;
            [
                (0.37 * t).sin() * 2.0,
                (0.23 * t).cos() * 1.5,
                (0.11 * t).sin() * 6.0,
                (0.05 * t).cos() * 9.0,
            ]
        })
        .collect();
    xs.extend([[3e6, 0.4, 1.0, -2.0], [0.1, -2e6, 0.0, 0.0], [0.0; 4]]);
    let mut a = vec![[0.0; 2]; xs.len()];
    let mut d = vec![VelDiffusion::default(); xs.len()];
    m.accel_batch(&xs, &mut a);
    m.diffusion_batch(&xs, &mut d);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut worst: f64 = 0.0;
    for (i, x) in xs.iter().enumerate() {
        let (pa, pd) = (m.accel(*x), m.diffusion(*x));
        assert_eq!(bits(&a[i]), bits(&pa), "accel at {x:?}");
        assert_eq!(
            bits(&[d[i].d33, d[i].d34, d[i].d44]),
            bits(&[pd.d33, pd.d34, pd.d44]),
            "D at {x:?}"
        );
        // The same drift on the C library's functions.
        let (th, tk, wh, wk) = (x[0], x[1], x[2], x[3]);
        let (t, s) = (&m.thigh, &m.shank);
        let beta = s.mass * t.length * s.com;
        let m22 = s.inertia + s.mass * s.com * s.com;
        let m11 = t.inertia
            + t.mass * t.com * t.com
            + s.mass * t.length * t.length
            + m22
            + 2.0 * beta * tk.cos();
        let m12 = -(m22 + beta * tk.cos());
        let det = m11 * m22 - m12 * m12;
        let sa = (th - tk).sin();
        let g = [
            m.gravity * ((t.mass * t.com + s.mass * t.length) * th.sin() + s.mass * s.com * sa),
            -m.gravity * s.mass * s.com * sa,
        ];
        let k = &m.knee;
        let cf = k.flexion_damping[0] + k.valve * (k.flexion_damping[1] - k.flexion_damping[0]);
        let ce =
            k.extension_damping[0] + k.valve * (k.extension_damping[1] - k.extension_damping[0]);
        let ck = ce + 0.5 * (1.0 + (wk / k.blend_speed).tanh()) * (cf - ce);
        let bs = beta * tk.sin();
        let r = [
            -m.hip.damping * wh
                - m.hip.stiffness * (th - m.hip.rest_angle)
                - bs * wk * (wk - 2.0 * wh)
                - g[0],
            -ck * wk - bs * wh * wh - g[1],
        ];
        let want = [
            (m22 * r[0] - m12 * r[1]) / det,
            (-m12 * r[0] + m11 * r[1]) / det,
        ];
        for c in 0..2 {
            worst = worst.max((pa[c] - want[c]).abs() / want[c].abs().max(1e-3));
        }
    }
    assert!(
        worst < 3e-14,
        "drift against the C library's functions: {worst:e}"
    );
}

#[test]
fn fast_plane_path_equals_pointwise_definition() {
    let m = TwoLinkModel::preset(Preset::Adult, 75.0, 1.75);
    let grid = Grid::two_dof([6, 7, 9, 11], [-6.0, 9.0], [-10.0, 12.0]).unwrap();
    let mut fast = PlaneCoeffs::new(&grid);
    let mut slow = PlaneCoeffs::new(&grid);
    for ih in 0..6 {
        for ik in 0..7 {
            m.fill_velocity_plane(&grid, ih, ik, &mut fast);
            fill_plane_pointwise(&m, &grid, ih, ik, &mut slow);
            for (name, a, b) in [
                ("bh", &fast.bh, &slow.bh),
                ("dh", &fast.dh, &slow.dh),
                ("bk", &fast.bk, &slow.bk),
                ("dk", &fast.dk, &slow.dk),
                ("d34", &fast.d34, &slow.d34),
            ] {
                let (nwh, nwk) = (grid.n[2], grid.n[3]);
                for (i, (x, y)) in a.iter().zip(b.iter()).enumerate() {
                    // Wall faces are never read and may differ.
                    let wall = match name {
                        "bh" | "dh" => i / nwk == 0 || i / nwk == nwh,
                        "bk" | "dk" => i / nwh == 0 || i / nwh == nwk,
                        _ => false,
                    };
                    if !wall {
                        assert!(
                            (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                            "{name}[{i}] plane ({ih},{ik}): {x} vs {y}"
                        );
                    }
                }
            }
        }
    }
}

fn linear_table_fields(grid: &Grid, lin: &LinearModel) -> Vec<(&'static str, ArrayD<f64>)> {
    let shape = IxDyn(&grid.n);
    let mut a3 = ArrayD::zeros(shape.clone());
    let mut a4 = ArrayD::zeros(shape.clone());
    for (idx, v) in a3.indexed_iter_mut() {
        let x = [
            grid.centre(Axis::ThetaH, idx[0]),
            grid.centre(Axis::ThetaK, idx[1]),
            grid.centre(Axis::OmegaH, idx[2]),
            grid.centre(Axis::OmegaK, idx[3]),
        ];
        *v = lin.accel(x)[0];
    }
    for (idx, v) in a4.indexed_iter_mut() {
        let x = [
            grid.centre(Axis::ThetaH, idx[0]),
            grid.centre(Axis::ThetaK, idx[1]),
            grid.centre(Axis::OmegaH, idx[2]),
            grid.centre(Axis::OmegaK, idx[3]),
        ];
        *v = lin.accel(x)[1];
    }
    let d = lin.diffusion;
    vec![
        ("a3", a3),
        ("a4", a4),
        ("d33", ArrayD::from_elem(shape.clone(), d.d33)),
        ("d34", ArrayD::from_elem(shape.clone(), d.d34)),
        ("d44", ArrayD::from_elem(shape, d.d44)),
    ]
}

#[test]
fn table_of_a_linear_model_reproduces_the_linear_solve() {
    let lin = LinearModel {
        stiffness: [4.0, 2.0],
        damping: [0.5, 0.3],
        diffusion: VelDiffusion {
            d33: 0.3,
            d34: 0.05,
            d44: 0.2,
        },
    };
    let grid = Grid::two_dof([10, 10, 12, 12], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let fields = linear_table_fields(&grid, &lin);
    let dir = std::env::temp_dir().join(format!("fpgait-table-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("fields.npz");
    {
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(&path).unwrap());
        for (name, a) in &fields {
            w.add_array(*name, a).unwrap();
        }
        w.finish().unwrap();
    }
    let table = TableModel::from_npz(&grid, &path).unwrap();
    let run = |m: Arc<dyn Model>| {
        let p0 = gaussian_density(&grid, [0.2, 0.0, 0.5, 0.0], [0.5, 0.5, 0.6, 0.6]);
        let mut s = Solver::new(grid.clone(), m, SchemeParams::default(), 0.02, p0);
        for _ in 0..10 {
            s.step().unwrap();
        }
        s.density()
    };
    let a = run(Arc::new(lin.clone()));
    let b = run(Arc::new(table));
    let peak = a.iter().cloned().fold(0.0, f64::max);
    let diff = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        diff <= 1e-12 * peak,
        "table vs linear differ by {diff} (peak {peak})"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn table_validation_names_field_and_index() {
    let lin = LinearModel {
        stiffness: [1.0, 1.0],
        damping: [0.1, 0.1],
        diffusion: VelDiffusion {
            d33: 0.3,
            d34: 0.1,
            d44: 0.2,
        },
    };
    let grid = Grid::two_dof([4, 4, 5, 5], [-2.0, 2.0], [-2.0, 2.0]).unwrap();
    let build = |edit: &dyn Fn(&str, &mut ArrayD<f64>)| {
        let mut fields = linear_table_fields(&grid, &lin);
        for (n, a) in fields.iter_mut() {
            edit(n, a);
        }
        TableModel::from_fields(&grid, |name| {
            Ok(fields.iter().find(|(n, _)| *n == name).unwrap().1.clone())
        })
    };
    assert!(build(&|_, _| {}).is_ok());
    match build(&|n, a| {
        if n == "a3" {
            a[[1, 2, 3, 4]] = f64::NAN
        }
    }) {
        Err(FpError::NonFiniteCoefficient { field, index, .. }) => {
            assert_eq!((field.as_str(), index), ("a3", vec![1, 2, 3, 4]))
        }
        other => panic!("{other:?}"),
    }
    match build(&|n, a| {
        if n == "d44" {
            a[[0, 1, 2, 3]] = -1e-3
        }
    }) {
        Err(FpError::NegativeDiffusion { field, index, .. }) => {
            assert_eq!((field.as_str(), index), ("d44", vec![0, 1, 2, 3]))
        }
        other => panic!("{other:?}"),
    }
    match build(&|n, a| {
        if n == "d34" {
            a[[3, 3, 0, 0]] = 0.5
        }
    }) {
        Err(FpError::NegativeDiffusion { field, .. }) => assert_eq!(field, "d34"),
        other => panic!("{other:?}"),
    }
    let wrong = TableModel::from_fields(&grid, |_| Ok(ArrayD::zeros(IxDyn(&[4, 4, 5]))));
    assert!(matches!(wrong, Err(FpError::TableFile { .. })), "{wrong:?}");
}

#[test]
fn gaussian_initial_density_has_unit_mass_and_the_right_moments() {
    let grid = Grid::two_dof([40, 40, 40, 40], [-4.0, 4.0], [-4.0, 4.0]).unwrap();
    let mean = [0.3, -0.5, 0.5, -0.25];
    let std = [0.4, 0.3, 0.6, 0.5];
    let p = gaussian_density(&grid, mean, std);
    let obs = fp_core::observables::Observables::compute(
        &grid,
        &fp_core::layout::Blocking::c_order(grid.n),
        &p,
        1.0,
    );
    assert!((obs.mass - 1.0).abs() < 1e-13);
    for i in 0..4 {
        assert!(
            (obs.mean[i] - mean[i]).abs() < 1e-6,
            "mean {i}: {}",
            obs.mean[i]
        );
        // Point sampling of a Gaussian on a grid of width h: variance error ~ h^2/12 at most.
        let h = grid.d[i];
        assert!(
            (obs.cov[i][i] - std[i] * std[i]).abs() < h * h / 12.0 + 1e-6,
            "var {i}: {}",
            obs.cov[i][i]
        );
    }
}

/// Every `[model]` key belongs to some kinds only: a key of another kind is refused with
/// its dotted name (never silently ignored), and the kind's own keys pass.
#[test]
fn model_keys_of_another_kind_are_refused_by_name() {
    let cfg = |model: &str, grid: &str, noise: &str| {
        format!(
            "[grid]\n{grid}\n[model]\n{model}\n[noise]\n{noise}\n[initial]\nkind = \"gaussian\"\n\
             mean = [0.1, 0.1, 0.0, 0.0]\nstd = [0.1, 0.1, 0.3, 0.3]\n[time]\nt_end = 0.01\ndt = 0.01\n"
        )
    };
    let grid4 = "n = [8, 8, 8, 8]\nomega_h = [-2.0, 2.0]\nomega_k = [-2.0, 2.0]";
    let lin = "kind = \"linear\"\nstiffness = [4.0, 4.0]\ndamping = [1.0, 1.0]";
    let lin_noise = "diffusion = [[0.1, 0.0], [0.0, 0.1]]";
    let two = "kind = \"two_link\"\npreset = \"adult\"";
    let two_noise = "torque_std = [0.5, 0.25]";
    let build = |s: &str| {
        fp_core::config::Config::from_toml_str(s)
            .unwrap()
            .build(std::path::Path::new("."))
    };
    assert!(build(&cfg(lin, grid4, lin_noise)).is_ok());
    assert!(build(&cfg(two, grid4, two_noise)).is_ok());
    for (model, noise, key) in [
        (
            format!("{lin}\nbody_mass = 70.0"),
            lin_noise,
            "model.body_mass",
        ),
        (
            format!("{lin}\nhip = {{ damping = 0.5 }}"),
            lin_noise,
            "model.hip",
        ),
        (
            format!("{two}\nstiffness = [1.0, 1.0]"),
            two_noise,
            "model.stiffness",
        ),
        (
            format!("{two}\nfile = \"w.safetensors\""),
            two_noise,
            "model.file",
        ),
    ] {
        match build(&cfg(&model, grid4, noise)) {
            Err(fp_core::FpError::InvalidConfig {
                key: k, expected, ..
            }) => {
                assert_eq!(k, key);
                assert!(expected.contains("does not apply"), "{expected}");
            }
            Err(e) => panic!("{key}: wrong error {e}"),
            Ok(_) => panic!("{key}: accepted"),
        }
    }
    // The linear model's knee valve needs its damping range; the two-link knee refuses
    // the linear model's key.
    for (model, noise, key) in [
        (
            format!("{lin}\nknee = {{ valve = 0.5 }}"),
            lin_noise,
            "model.knee.damping",
        ),
        (
            format!("{two}\nknee = {{ valve = 0.5, damping = [0.1, 1.0] }}"),
            two_noise,
            "model.knee.damping",
        ),
    ] {
        match build(&cfg(&model, grid4, noise)) {
            Err(fp_core::FpError::InvalidConfig { key: k, .. }) => assert_eq!(k, key),
            Err(e) => panic!("{key}: wrong error {e}"),
            Ok(_) => panic!("{key}: accepted"),
        }
    }
    let valved = format!("{lin}\nknee = {{ valve = 0.25, damping = [0.2, 1.0] }}");
    assert!(build(&cfg(&valved, grid4, lin_noise)).is_ok());
}

/// The default plane fill, which asks the model for a plane's values in batches, is
/// bitwise the pointwise definition (drift at each interior face, `D` averaged from the
/// two neighbouring centres with the Itô correction `-(D_+ - D_-)/dw`), for `D` that
/// varies with the velocities and for `D` that does not; planes of more states than one
/// batch.
#[test]
fn default_plane_fill_is_the_pointwise_definition_bitwise() {
    struct Smooth(bool);
    impl Model for Smooth {
        fn name(&self) -> &str {
            "smooth"
        }
        fn accel(&self, x: [f64; 4]) -> [f64; 2] {
            [
                -4.0 * x[0].sin() - 0.3 * x[2] + 0.1 * x[3] * x[2],
                -2.0 * x[1] - 0.5 * x[3] + 0.2 * (x[0] * x[2]).cos(),
            ]
        }
        fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
            let (a, b) = if self.0 {
                (x[2].tanh(), x[3].tanh())
            } else {
                (x[0].sin(), x[1].cos())
            };
            VelDiffusion {
                d33: 0.3 + 0.2 * a * a,
                d34: 0.05 * a * b,
                d44: 0.25 + 0.1 * b * b,
            }
        }
        fn diffusion_varies_with_velocity(&self) -> bool {
            self.0
        }
    }
    // 23 x 17 velocity cells: 391 centres and 742 interior faces, more than one batch.
    let grid = Grid::two_dof([3, 4, 23, 17], [-6.0, 9.0], [-10.0, 12.0]).unwrap();
    let (nwh, nwk) = (grid.n[2], grid.n[3]);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for varies in [true, false] {
        let m = Smooth(varies);
        let mut got = PlaneCoeffs::new(&grid);
        let mut want = PlaneCoeffs::new(&grid);
        for ih in 0..3 {
            for ik in 0..4 {
                fill_plane_pointwise(&m, &grid, ih, ik, &mut got);
                let (th, tk) = (grid.centre(Axis::ThetaH, ih), grid.centre(Axis::ThetaK, ik));
                let wc = |a: Axis, i: usize| grid.centre(a, i);
                let d = |i: usize, j: usize| {
                    let x = if varies {
                        [th, tk, wc(Axis::OmegaH, i), wc(Axis::OmegaK, j)]
                    } else {
                        [th, tk, 0.0, 0.0]
                    };
                    m.diffusion(x)
                };
                for i in 0..nwh {
                    for j in 0..nwk {
                        want.d34[i * nwk + j] = d(i, j).d34;
                    }
                }
                for f in 1..nwh {
                    for l in 0..nwk {
                        let x = [th, tk, grid.face(Axis::OmegaH, f), wc(Axis::OmegaK, l)];
                        let (dm, dp) = (d(f - 1, l).d33, d(f, l).d33);
                        want.bh[f * nwk + l] = m.accel(x)[0] - (dp - dm) / grid.d[2];
                        want.dh[f * nwk + l] = 0.5 * (dm + dp);
                    }
                }
                for f in 1..nwk {
                    for l in 0..nwh {
                        let x = [th, tk, wc(Axis::OmegaH, l), grid.face(Axis::OmegaK, f)];
                        let (dm, dp) = (d(l, f - 1).d44, d(l, f).d44);
                        want.bk[f * nwh + l] = m.accel(x)[1] - (dp - dm) / grid.d[3];
                        want.dk[f * nwh + l] = 0.5 * (dm + dp);
                    }
                }
                // Interior faces only (wall entries are never read).
                let h = (nwh, nwk);
                let k = (nwk, nwh);
                for (name, g, w, (n, nb)) in [
                    ("bh", &got.bh, &want.bh, h),
                    ("dh", &got.dh, &want.dh, h),
                    ("bk", &got.bk, &want.bk, k),
                    ("dk", &got.dk, &want.dk, k),
                ] {
                    assert_eq!(
                        bits(&g[nb..n * nb]),
                        bits(&w[nb..n * nb]),
                        "{name} {varies}"
                    );
                }
                assert_eq!(bits(&got.d34), bits(&want.d34), "d34 {varies}");
            }
        }
    }
}

/// The plane cache computes a plane the first time it is asked for and never again,
/// and nothing before: a Monte Carlo, which never fills a plane, does not pay for it.
#[test]
fn plane_cache_fills_each_plane_once_on_first_use() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    struct Counted(LinearModel, AtomicUsize);
    impl Model for Counted {
        fn name(&self) -> &str {
            "counted"
        }
        fn accel(&self, x: [f64; 4]) -> [f64; 2] {
            self.0.accel(x)
        }
        fn diffusion(&self, x: [f64; 4]) -> VelDiffusion {
            self.0.diffusion(x)
        }
        fn fill_velocity_plane(&self, grid: &Grid, ih: usize, ik: usize, out: &mut PlaneCoeffs) {
            self.1.fetch_add(1, Ordering::Relaxed);
            self.0.fill_velocity_plane(grid, ih, ik, out)
        }
    }
    let grid = Grid::two_dof([4, 5, 6, 7], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let inner = Arc::new(Counted(
        LinearModel::reference_oscillator(),
        AtomicUsize::new(0),
    ));
    let cached = fp_core::model::cached::CachedModel::new(inner.clone(), &grid).unwrap();
    let calls = || inner.1.load(Ordering::Relaxed);
    assert_eq!(calls(), 0);
    let _ = cached.accel([0.1, 0.2, 0.3, 0.4]);
    assert_eq!(calls(), 0);
    let (mut a, mut b) = (PlaneCoeffs::new(&grid), PlaneCoeffs::new(&grid));
    cached.fill_velocity_plane(&grid, 1, 2, &mut a);
    cached.fill_velocity_plane(&grid, 1, 2, &mut a);
    cached.fill_cross_plane(&grid, 1, 2, &mut a);
    assert_eq!(calls(), 1);
    inner.0.fill_velocity_plane(&grid, 1, 2, &mut b);
    assert_eq!(
        (&a.bh, &a.dh, &a.bk, &a.dk, &a.d34),
        (&b.bh, &b.dh, &b.bk, &b.dk, &b.d34)
    );
    cached.fill_cross_plane(&grid, 3, 4, &mut a);
    assert_eq!(calls(), 2);
}
