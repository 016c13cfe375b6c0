//! Quick per-pass timings (the criterion bench is the reference):
//! `cargo run --release --example pass_timing -- 64`
use fp_core::model::{
    linear::LinearModel,
    two_link::{Preset, TwoLinkModel},
    Model, VelDiffusion,
};
use fp_core::scheme::{angle_pass, velocity_pass, AngleOrder, SchemeParams};
use fp_core::scheme::{Scheme, Splitting};
use fp_core::solver::{gaussian_density, Solver};
use fp_core::Grid;
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(64);
    let lin: Arc<dyn Model> = Arc::new(LinearModel::reference_oscillator());
    let tl: Arc<dyn Model> = Arc::new(TwoLinkModel::preset(Preset::Adult, 75.0, 1.75));
    // PASS_TIMING_SOLVER_ONLY=1: only the whole solver steps at the end.
    let only_solver = std::env::var_os("PASS_TIMING_SOLVER_ONLY").is_some();
    if !only_solver {
        use rayon::prelude::*;
        let len = n.pow(4);
        let mut a = fp_core::grid::alloc_density(len);
        let b = vec![1.0f64; len];
        let c = vec![2.0f64; len];
        a.par_iter_mut().for_each(|v| *v = 1.0);
        for _ in 0..3 {
            let t0 = Instant::now();
            a.par_chunks_mut(1 << 15)
                .zip(b.par_chunks(1 << 15))
                .zip(c.par_chunks(1 << 15))
                .for_each(|((a, b), c)| {
                    for i in 0..a.len() {
                        a[i] = b[i] + 3.0 * c[i];
                    }
                });
            let t = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            a.par_chunks_mut(1 << 15).for_each(|a| {
                for v in a.iter_mut() {
                    *v *= 1.0000001;
                }
            });
            let t2 = t1.elapsed().as_secs_f64();
            println!(
                "triad {:.1} GB/s; in-place scale (16 B/cell) {:.4} s = {:.1} GB/s",
                24.0 * len as f64 / t / 1e9,
                t2,
                16.0 * len as f64 / t2 / 1e9
            );
        }
    }
    for (name, m, g, dt) in if only_solver {
        vec![]
    } else {
        vec![
            (
                "linear",
                lin,
                Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap(),
                0.01,
            ),
            (
                "two_link",
                tl,
                Grid::two_dof([n; 4], [-6.0, 10.0], [-12.0, 12.0]).unwrap(),
                0.005,
            ),
        ]
    } {
        let blk = fp_core::layout::Blocking::new(g.n);
        let mut p = gaussian_density(&g, [0.0, 0.5, 0.0, 0.0], [0.5, 0.5, 1.0, 1.0]);
        let params = SchemeParams::default();
        let mut ta = f64::INFINITY;
        let mut tv = f64::INFINITY;
        for _ in 0..4 {
            let t0 = Instant::now();
            angle_pass(&g, &blk, &mut p, dt, AngleOrder::Forward, 1.0, &params);
            ta = ta.min(t0.elapsed().as_secs_f64());
            let t0 = Instant::now();
            velocity_pass(
                &g,
                &blk,
                &*m,
                &mut p,
                dt,
                dt,
                false,
                &SchemeParams::default(),
            );
            tv = tv.min(t0.elapsed().as_secs_f64());
        }
        let hash = checksum(&p);
        let tiny = p
            .iter()
            .filter(|v| v.abs() < f64::MIN_POSITIVE && **v != 0.0)
            .count();
        println!("  density checksum {hash:016x}, subnormal values {tiny}");
        let mut tg = f64::INFINITY;
        let mut tv0 = f64::INFINITY;
        let zero: Arc<dyn Model> = Arc::new(LinearModel {
            stiffness: [0.0, 0.0],
            damping: [0.0, 0.0],
            diffusion: VelDiffusion {
                d33: 0.0,
                d34: 0.0,
                d44: 0.0,
            },
        });
        for _ in 0..3 {
            let t0 = Instant::now();
            angle_pass(&g, &blk, &mut p, 0.0, AngleOrder::Forward, 1.0, &params);
            tg = tg.min(t0.elapsed().as_secs_f64());
            let t0 = Instant::now();
            velocity_pass(
                &g,
                &blk,
                &*zero,
                &mut p,
                0.0,
                0.0,
                false,
                &SchemeParams::default(),
            );
            tv0 = tv0.min(t0.elapsed().as_secs_f64());
        }
        println!("  gather/scatter only {tg:.4} s; velocity pass with dt = 0: {tv0:.4} s");
        let cells = g.cells() as f64;
        println!("{name} {n}^4: angle {ta:.4} s ({:.1} GB/s eff), velocity {tv:.4} s ({:.1} GB/s eff), step {:.4} s", 16.0 * cells / ta / 1e9, 16.0 * cells / tv / 1e9, ta + tv);
    }
    // Whole solver steps (renormalization and diagnostics included) on the linear case.
    let g = Grid::two_dof([n; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    for (name, scheme, splitting) in [
        ("paper lie", Scheme::Paper, Splitting::Lie),
        ("high_order strang", Scheme::HighOrder, Splitting::Strang),
    ] {
        let params = SchemeParams {
            scheme,
            splitting,
            ..SchemeParams::default()
        };
        let p0 = gaussian_density(&g, [0.3, -0.2, 0.0, 0.5], [0.3, 0.3, 0.6, 0.6]);
        let m: Arc<dyn Model> = Arc::new(LinearModel::reference_oscillator());
        let mut s = Solver::new(g.clone(), m, params, 0.01, p0);
        let t = best_step(&mut s);
        let hash = checksum(&s.density());
        println!("solver step {name} {n}^4 linear: {t:.4} s (density checksum {hash:016x})");
    }
    // The NumPy peer's linear problem (k = 9, 6; gamma = 0.5, 0.8; D = 0.7, 0.1, 0.9;
    // omega in [-8, 8]; theta on the circle; dt = 0.01; its initial Gaussian), for a
    // like-for-like ratio against it.
    let peer = Grid::two_dof([n; 4], [-8.0, 8.0], [-8.0, 8.0]).unwrap();
    let pm: Arc<dyn Model> = Arc::new(LinearModel {
        stiffness: [9.0, 6.0],
        damping: [0.5, 0.8],
        diffusion: VelDiffusion {
            d33: 0.7,
            d34: 0.1,
            d44: 0.9,
        },
    });
    let p0 = gaussian_density(&peer, [0.6, -0.4, 0.0, 1.0], [0.25, 0.25, 0.8, 0.8]);
    let mut s = Solver::new(peer, pm, SchemeParams::default(), 0.01, p0);
    let t = best_step(&mut s);
    let hash = checksum(&s.density());
    println!("solver step paper lie {n}^4 peer problem: {t:.4} s (density checksum {hash:016x})");
}

/// The fastest of four solver steps after one warm-up step (seconds).
fn best_step(s: &mut Solver) -> f64 {
    s.step().unwrap();
    (0..4)
        .map(|_| {
            let t0 = Instant::now();
            s.step().unwrap();
            t0.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// A hash of the values' bits: equal across builds exactly when the densities are
/// bitwise the same.
fn checksum(p: &[f64]) -> u64 {
    p.iter()
        .fold(0u64, |h, v| (h ^ v.to_bits()).wrapping_mul(0x100000001b3))
}
