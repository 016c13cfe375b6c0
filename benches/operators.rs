//! Criterion benchmarks: each operator pass and a full step at 32^4, 48^4, 64^4 (f64),
//! and a swing-leg `high_order` step at 32^4 on the fixed grid and on the moving frame
//! (`swing_step`), on 1 and N threads, and the per-plane kernels of the velocity stages on
//! one 64 x 64 plane, one thread (`plane_kernel`), a Neural SDE's drift and diffusion at
//! 64 states, exact and tabulated (`mlp_eval`), with cell updates per second (Throughput::Elements) and effective
//! GB/s (bytes the pass must move: 16 per cell for one read and one write of the density).
//! In the same run: a STREAM-style triad for this machine's memory bandwidth, and the
//! NumPy implementation of the same scheme (`benches/numpy_scheme.py`), reported as a
//! ratio in `target/bench-report.md`.
//!
//! Sizes: `FPGAIT_BENCH_SIZES=32,48,64` (default). NumPy: `FPGAIT_PYTHON` (default
//! `.venv/bin/python`, then `python3`); set `FPGAIT_BENCH_NUMPY=0` to skip it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fp_core::model::linear::LinearModel;
use fp_core::model::two_link::{Preset, TwoLinkModel};
use fp_core::model::Model;
use fp_core::scheme::{angle_pass, velocity_pass, AngleOrder, Scheme, SchemeParams};
use fp_core::solver::{gaussian_density, Solver};
use fp_core::Grid;

fn sizes() -> Vec<usize> {
    std::env::var("FPGAIT_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![32, 48, 64])
}

fn linear() -> LinearModel {
    LinearModel::reference_oscillator()
}

fn grid(n: usize) -> Grid {
    Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap()
}

fn thread_counts() -> Vec<usize> {
    let n = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    if n > 1 {
        vec![1, n]
    } else {
        vec![1]
    }
}

fn pool(t: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(t)
        .build()
        .unwrap()
}

const DT: f64 = 0.01;

fn bench_passes(c: &mut Criterion) {
    let params = SchemeParams::default();
    for n in sizes() {
        let g = grid(n);
        let cells = g.cells() as u64;
        let model: Arc<dyn Model> = Arc::new(linear());
        let blk = fp_core::layout::Blocking::new(g.n);
        let mut p = gaussian_density(&g, [0.3, -0.2, 0.0, 0.5], [0.45, 0.4, 0.6, 0.5]);
        let mut group = c.benchmark_group(format!("pass/{n}^4"));
        group
            .throughput(Throughput::Elements(cells))
            .sample_size(10)
            .measurement_time(Duration::from_secs(4))
            .warm_up_time(Duration::from_millis(500));
        for t in thread_counts() {
            let pl = pool(t);
            group.bench_function(
                BenchmarkId::new("advection_theta_h_theta_k", format!("{t}t")),
                |b| {
                    b.iter(|| {
                        pl.install(|| {
                            angle_pass(&g, &blk, &mut p, DT, AngleOrder::Forward, 1.0, &params)
                        })
                    })
                },
            );
            group.bench_function(
                BenchmarkId::new("chang_cooper_and_cross", format!("{t}t")),
                |b| {
                    b.iter(|| {
                        pl.install(|| {
                            velocity_pass(
                                &g,
                                &blk,
                                &*model,
                                &mut p,
                                DT,
                                DT,
                                false,
                                &SchemeParams::default(),
                            )
                        })
                    })
                },
            );
        }
        group.finish();
    }
}

fn bench_full_step(c: &mut Criterion) {
    for n in sizes() {
        let g = grid(n);
        let cells = g.cells() as u64;
        let mut group = c.benchmark_group(format!("full_step/{n}^4"));
        group
            .throughput(Throughput::Elements(cells))
            .sample_size(10)
            .measurement_time(Duration::from_secs(5))
            .warm_up_time(Duration::from_millis(500));
        for (name, model) in [
            ("linear", Arc::new(linear()) as Arc<dyn Model>),
            (
                "two_link",
                Arc::new(TwoLinkModel::preset(Preset::Adult, 75.0, 1.75)) as Arc<dyn Model>,
            ),
        ] {
            for t in thread_counts() {
                let pl = pool(t);
                let g2 = if name == "two_link" {
                    Grid::two_dof([n; 4], [-6.0, 10.0], [-12.0, 12.0]).unwrap()
                } else {
                    g.clone()
                };
                let mean = if name == "two_link" {
                    [-0.17, 0.7, 3.5, 6.0]
                } else {
                    [0.3, -0.2, 0.0, 0.5]
                };
                let p0 = gaussian_density(&g2, mean, [0.3, 0.3, 0.6, 0.6]);
                let mut s = Solver::new(
                    g2,
                    model.clone(),
                    SchemeParams::default(),
                    if name == "two_link" { 0.005 } else { DT },
                    p0,
                );
                group.bench_function(
                    BenchmarkId::new(format!("lie_{name}"), format!("{t}t")),
                    |b| b.iter(|| pl.install(|| s.step().unwrap())),
                );
                s.keep_factorizations(false);
                group.bench_function(
                    BenchmarkId::new(format!("lie_{name}_recomputed"), format!("{t}t")),
                    |b| b.iter(|| pl.install(|| s.step().unwrap())),
                );
            }
        }
        group.finish();
    }
}

/// STREAM triad `a = b + s c` over three arrays of `len` f64 (24 bytes per element).
fn triad_gbs(len: usize, threads: usize) -> f64 {
    use rayon::prelude::*;
    let pl = pool(threads);
    let mut a = vec![0.0f64; len];
    let b = vec![1.0f64; len];
    let c2 = vec![2.0f64; len];
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t0 = Instant::now();
        pl.install(|| {
            a.par_chunks_mut(1 << 16)
                .zip(b.par_chunks(1 << 16))
                .zip(c2.par_chunks(1 << 16))
                .for_each(|((a, b), c)| {
                    for i in 0..a.len() {
                        a[i] = b[i] + 3.0 * c[i];
                    }
                })
        });
        best = best.min(t0.elapsed().as_secs_f64());
    }
    std::hint::black_box(&a);
    24.0 * len as f64 / best / 1e9
}

fn time_step(
    n: usize,
    threads: usize,
    model: Arc<dyn Model>,
    g: Grid,
    mean: [f64; 4],
    dt: f64,
    keep_factorizations: bool,
) -> f64 {
    let pl = pool(threads);
    let p0 = gaussian_density(&g, mean, [0.3, 0.3, 0.6, 0.6]);
    let mut s = Solver::new(g, model, SchemeParams::default(), dt, p0);
    s.keep_factorizations(keep_factorizations);
    pl.install(|| s.step().unwrap());
    let reps = if n >= 64 { 5 } else { 10 };
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t0 = Instant::now();
        pl.install(|| s.step().unwrap());
        best = best.min(t0.elapsed().as_secs_f64());
    }
    best
}

/// Seconds per `high_order` Strang step of the linear model at `n^4` (best of a few
/// 10-step stretches): whole steps ([`Solver::step`]: three passes over the density
/// each), or the steps of a run that saves after 10 ([`Solver::run`]: the angle half
/// steps between saves joined, two passes a step and one half angle pass at the save).
fn time_strang(n: usize, threads: usize, joined: bool) -> f64 {
    use fp_core::problem::SaveSchedule;
    use fp_core::scheme::Splitting;
    const RUN: usize = 10;
    let pl = pool(threads);
    let g = grid(n);
    let params = SchemeParams {
        scheme: Scheme::HighOrder,
        splitting: Splitting::Strang,
        ..Default::default()
    };
    let p0 = gaussian_density(&g, [0.3, -0.2, 0.0, 0.5], [0.3, 0.3, 0.6, 0.6]);
    let mut s = Solver::new(g, Arc::new(linear()), params, DT, p0);
    pl.install(|| s.step().unwrap());
    let reps = if n >= 64 { 2 } else { 4 };
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t0 = Instant::now();
        if joined {
            let schedule = SaveSchedule {
                n_steps: s.steps() + RUN,
                every: usize::MAX,
                dt: DT,
            };
            let mut on_step = |_: &fp_core::solver::StepInfo| std::ops::ControlFlow::Continue(());
            s.run(schedule, Some(&pl), &mut |_| Ok(()), &mut on_step)
                .unwrap();
        } else {
            for _ in 0..RUN {
                pl.install(|| s.step().unwrap());
            }
        }
        best = best.min(t0.elapsed().as_secs_f64() / RUN as f64);
    }
    best
}

fn numpy_times(ns: &[usize]) -> Option<(String, Vec<f64>)> {
    if std::env::var("FPGAIT_BENCH_NUMPY").as_deref() == Ok("0") {
        return None;
    }
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let venv = format!("{root}/.venv/bin/python");
    let py = std::env::var("FPGAIT_PYTHON").unwrap_or_else(|_| {
        if std::path::Path::new(&venv).exists() {
            venv
        } else {
            "python3".into()
        }
    });
    let mut cmd = std::process::Command::new(py);
    cmd.arg(format!("{root}/benches/numpy_scheme.py"))
        .arg("--json")
        .arg("--steps")
        .arg("2");
    for n in ns {
        cmd.arg(n.to_string());
    }
    let out = cmd.output().ok()?;
    if !out.status.success() {
        eprintln!(
            "numpy reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    let t = v["results"]
        .as_array()?
        .iter()
        .map(|r| r["seconds_per_step"].as_f64().unwrap())
        .collect();
    Some((v["numpy"].as_str().unwrap_or("?").to_string(), t))
}

/// The side-by-side table: Rust full Lie step vs the NumPy scheme, the triad, the floor.
fn report(_c: &mut Criterion) {
    let ns = sizes();
    let tmax = *thread_counts().last().unwrap();
    let big = ns.iter().copied().max().unwrap_or(64);
    let gbs = triad_gbs(big.pow(4), tmax);
    let np = numpy_times(&ns);
    let mut md = String::new();
    md.push_str(&format!(
        "# fpgait benchmark report\n\nMachine: {} threads available; STREAM triad {:.1} GB/s ({} threads, {}^4 f64 arrays).\n\
         Floor of a Lie step: two passes over the density, 32 bytes per cell at the triad bandwidth.\n\n\
         Rust s/step keeps the Chang–Cooper factorizations between steps (the solver's default where they fit); \
         the next column recomputes them every step.\n\n\
         | grid | model | threads | Rust s/step | recomputed s/step | cell updates/s | effective GB/s | floor s/step | x floor | NumPy s/step | NumPy / Rust |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        tmax, gbs, tmax, big
    ));
    for (i, &n) in ns.iter().enumerate() {
        for (name, model, g, mean, dt) in [
            (
                "linear",
                Arc::new(linear()) as Arc<dyn Model>,
                grid(n),
                [0.3, -0.2, 0.0, 0.5],
                DT,
            ),
            (
                "two_link",
                Arc::new(TwoLinkModel::preset(Preset::Adult, 75.0, 1.75)) as Arc<dyn Model>,
                Grid::two_dof([n; 4], [-6.0, 10.0], [-12.0, 12.0]).unwrap(),
                [-0.17, 0.7, 3.5, 6.0],
                0.005,
            ),
        ] {
            for t in thread_counts() {
                let s = time_step(n, t, model.clone(), g.clone(), mean, dt, true);
                let fresh = time_step(n, t, model.clone(), g.clone(), mean, dt, false);
                let cells = (n as f64).powi(4);
                let floor = 32.0 * cells / (gbs * 1e9);
                let (nps, ratio) = match (&np, name) {
                    (Some((_, v)), "linear") => {
                        (format!("{:.3}", v[i]), format!("{:.1}", v[i] / s))
                    }
                    _ => ("".into(), "".into()),
                };
                md.push_str(&format!(
                    "| {n}^4 | {name} | {t} | {s:.4} | {fresh:.4} | {:.3e} | {:.1} | {floor:.4} | {:.1} | {nps} | {ratio} |\n",
                    cells / s,
                    32.0 * cells / s / 1e9,
                    s / floor
                ));
            }
        }
    }
    if let Some((ver, _)) = &np {
        md.push_str(&format!("\nNumPy {ver}, same scheme and linear model, all lines batched (`benches/numpy_scheme.py`), run in this same benchmark run.\n"));
    }
    md.push_str(
        "\n`high_order` Strang steps of the linear model against the paper's Lie step (kept factorizations), \
         in this same run: whole steps (three passes over the density) and the steps of a run saving every 10 \
         (angle half steps joined between saves).\n\n\
         | grid | threads | paper Lie s/step | high_order whole s/step | high_order joined s/step | joined / Lie |\n|---|---|---|---|---|---|\n",
    );
    for &n in &ns {
        for t in thread_counts() {
            let lie = time_step(
                n,
                t,
                Arc::new(linear()),
                grid(n),
                [0.3, -0.2, 0.0, 0.5],
                DT,
                true,
            );
            let whole = time_strang(n, t, false);
            let joined = time_strang(n, t, true);
            md.push_str(&format!(
                "| {n}^4 | {t} | {lie:.4} | {whole:.4} | {joined:.4} | {:.2} |\n",
                joined / lie
            ));
        }
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/bench-report.md");
    let _ = std::fs::write(path, &md);
    println!("\n{md}");
}

/// A `high_order` Strang step of the swing leg at 32^4 on the fixed grid and on the
/// moving frame (frame update and remap every step included), 1 and N threads. Each
/// measurement restarts the solve every 60 steps (0.3 s of swing) outside the timing.
fn bench_moving_frame(c: &mut Criterion) {
    use fp_core::frame::FrameParams;
    use fp_core::scheme::Splitting;
    let n = 32;
    let mut group = c.benchmark_group(format!("swing_step/{n}^4"));
    group
        .throughput(Throughput::Elements((n * n * n * n) as u64))
        .sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_millis(500));
    let model: Arc<dyn Model> = Arc::new(TwoLinkModel::preset(Preset::Adult, 75.0, 1.75));
    let lab = Grid::two_dof([n; 4], [-1.5, 5.5], [-6.5, 8.0])
        .unwrap()
        .with_angle_window(fp_core::Axis::ThetaH, [-0.5, 0.8], "grid.theta_h")
        .unwrap()
        .with_angle_window(fp_core::Axis::ThetaK, [-0.3, 1.5], "grid.theta_k")
        .unwrap();
    let params = SchemeParams {
        scheme: Scheme::HighOrder,
        splitting: Splitting::Strang,
        ..Default::default()
    };
    let (mean, std) = ([-0.17, 0.70, 3.5, 6.0], [0.06, 0.06, 0.3, 0.3]);
    for kind in ["fixed", "moving"] {
        for t in thread_counts() {
            let pl = pool(t);
            let fresh = || -> Solver {
                pl.install(|| match kind {
                    "fixed" => Solver::new(
                        lab.clone(),
                        model.clone(),
                        params,
                        0.005,
                        fp_core::solver::gaussian_cell_averages(&lab, mean, std),
                    ),
                    _ => Solver::moving(
                        lab.clone(),
                        model.clone(),
                        params,
                        0.005,
                        mean,
                        std,
                        FrameParams::defaults(&lab),
                    ),
                })
            };
            group.bench_function(
                BenchmarkId::new(format!("high_order_{kind}"), format!("{t}t")),
                |b| {
                    b.iter_custom(|iters| {
                        let mut s = fresh();
                        let mut total = Duration::ZERO;
                        for _ in 0..iters {
                            if s.steps() >= 60 {
                                s = fresh();
                            }
                            let t0 = Instant::now();
                            pl.install(|| s.step().unwrap());
                            total += t0.elapsed();
                        }
                        total
                    })
                },
            );
        }
    }
    group.finish();
}

/// The per-plane kernels of the velocity stages on one 64 x 64 plane (one thread, data in
/// cache): what each costs per cell, apart from the passes' copies and the memory.
fn bench_plane_kernels(c: &mut Criterion) {
    use fp_core::operator::cross_diffusion::{
        cross_diffusion_diagonal, cross_diffusion_explicit, split_cross_diffusion, CrossSplit,
    };
    use fp_core::operator::diffusion::{diffuse_implicit, DiffusionWork};
    use fp_core::operator::drift_advection::{advect_drift, DriftWork};
    let n = 64;
    let dw = 10.0 / n as f64;
    let centre = |i: usize| -5.0 + (i as f64 + 0.5) * dw;
    // A Gaussian plane with a tail down to zero; the linear oscillator's kind of drift
    // (sign changes inside the plane) and a velocity-dependent diffusion.
    let p0: Vec<f64> = (0..n * n)
        .map(|c| {
            let (x, y) = (centre(c / n), centre(c % n));
            (-(x * x + y * y) / 0.5).exp()
        })
        .collect();
    let b: Vec<f64> = (0..(n + 1) * n)
        .map(|f| -0.8 * (-5.0 + (f / n) as f64 * dw) - 6.0 * centre(f % n).sin())
        .collect();
    let d: Vec<f64> = (0..(n + 1) * n)
        .map(|f| 0.2 + 0.05 * centre(f % n).cos())
        .collect();
    let d34: Vec<f64> = (0..n * n).map(|c| 0.1 + 0.002 * (c % 13) as f64).collect();
    let mut group = c.benchmark_group("plane_kernel/64x64");
    group
        .sample_size(20)
        .throughput(Throughput::Elements((n * n) as u64));
    let mut p = p0.clone();
    let mut dwork = DriftWork::default();
    group.bench_function("drift_advection", |bch| {
        bch.iter(|| {
            p.copy_from_slice(&p0);
            advect_drift(&mut p, n, n, &b, dw, 0.005, &mut dwork)
        })
    });
    let mut fwork = DiffusionWork::default();
    group.bench_function("diffusion", |bch| {
        bch.iter(|| {
            p.copy_from_slice(&p0);
            diffuse_implicit(&mut p, n, n, &d, dw, 0.005, &mut fwork)
        })
    });
    let mut split = CrossSplit::default();
    let (mut bh, mut dh, mut bk, mut dk) = (b.clone(), d.clone(), b.clone(), d.clone());
    group.bench_function("cross_split", |bch| {
        bch.iter(|| {
            for (x, y) in [(&mut bh, &b), (&mut dh, &d), (&mut bk, &b), (&mut dk, &d)] {
                x.copy_from_slice(y);
            }
            split_cross_diffusion(
                n, n, &d34, &mut bh, &mut dh, &mut bk, &mut dk, dw, dw, &mut split,
            );
        })
    });
    let mut q = Vec::new();
    group.bench_function("cross_diagonal", |bch| {
        bch.iter(|| {
            p.copy_from_slice(&p0);
            cross_diffusion_diagonal(&mut p, n, n, &split, dw, dw, 0.01, &mut q)
        })
    });
    group.bench_function("cross_explicit", |bch| {
        bch.iter(|| {
            p.copy_from_slice(&p0);
            cross_diffusion_explicit(&mut p, n, n, &d34, dw, dw, 0.01, &mut q)
        })
    });
    group.finish();
}

/// A Neural SDE of the trainer's default sizes (5-48-48-2 drift, 5-24-3 diffusion) on
/// the adult prior, weights from a fixed linear congruential sequence, and the batched
/// calls the Monte Carlo makes for a group of 64 paths: exact, and tabulated on 24^4
/// nodes over the swing example's box (`model.tabulate`).
fn bench_mlp_eval(c: &mut Criterion) {
    use fp_core::model::mlp::{Mlp, NeuralSdeModel};
    use fp_core::model::tabulated::TabulatedNeuralSde;
    use fp_core::model::VelDiffusion;
    let net = NeuralSdeModel {
        prior: TwoLinkModel::preset(Preset::Adult, 75.0, 1.75),
        valve: 0.5,
        mean: [-0.1, 0.7, 2.0, 0.0, 0.5],
        std: [0.2, 0.4, 2.0, 4.0, 0.3],
        drift: Mlp::pseudo_random(&[5, 48, 48, 2], 1, 0.6),
        diffusion: Mlp::pseudo_random(&[5, 24, 3], 2, 0.6),
        drift_scale: [5.0, 10.0],
        diffusion_scale: 0.5,
        diffusion_gain: [1.0, 1.0],
        gate_radius: 3.0,
    };
    let (lo, hi) = ([-0.5, -0.3, -1.5, -6.5], [0.8, 1.5, 5.5, 8.0]);
    let tab = TabulatedNeuralSde::on_box(net.clone(), lo, hi, [24; 4]).unwrap();
    let xs: Vec<[f64; 4]> = tab.error_points()[..64].to_vec();
    let mut a = vec![[0.0; 2]; 64];
    let mut d = vec![VelDiffusion::default(); 64];
    let mut group = c.benchmark_group("mlp_eval/64_states");
    group.throughput(Throughput::Elements(64));
    for (name, m) in [("exact", &net as &dyn Model), ("tabulated_24", &tab)] {
        group.bench_function(format!("{name}/accel"), |b| {
            b.iter(|| m.accel_batch(std::hint::black_box(&xs), &mut a))
        });
        group.bench_function(format!("{name}/diffusion"), |b| {
            b.iter(|| m.diffusion_batch(std::hint::black_box(&xs), &mut d))
        });
    }
    group.finish();
}

criterion_group!(
    benches,
    report,
    bench_passes,
    bench_full_step,
    bench_moving_frame,
    bench_plane_kernels,
    bench_mlp_eval
);
criterion_main!(benches);
