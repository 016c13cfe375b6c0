//! Timings and memory of the spectral routes on this machine (a benchmark, not a test):
//! `cargo run --release -p fp-core --example spectral_scaling -- [lu|propagator] N...`.
//! Two-link leg hanging under gravity with noise and damping (examples/hanging_leg.toml),
//! N cells per angle and 2N/3 per velocity.
use fp_core::config::Config;
use fp_core::spectral::{analyze, Route, SpectrumOptions};

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let route = match args.first().map(|s| s.as_str()) {
        Some("propagator") => Route::Propagator,
        _ => Route::Lu,
    };
    println!("| route | grid | cells | nnz | stationary (s) | eigen (s) | modes | gap (1/s) | peak RSS (MiB) |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for n in args.iter().skip(1).filter_map(|a| a.parse::<usize>().ok()) {
        let nv = (2 * n / 3).max(4);
        // The shipped hanging-leg example (model, noise, initial state), resized, with the
        // velocity box the timings in the README were measured on.
        let mut cfg =
            Config::from_toml_str(include_str!("../../../examples/hanging_leg.toml")).unwrap();
        cfg.grid.n = vec![n, n, nv, nv];
        cfg.grid.omega_h = Some([-2.0, 2.0]);
        cfg.grid.omega_k = Some([-3.0, 3.0]);
        cfg.time.t_end = 1.0;
        cfg.time.dt = 0.02;
        cfg.time.save_every = None;
        let p = cfg.build(std::path::Path::new(".")).unwrap();
        let opts = SpectrumOptions {
            route: Some(route),
            modes: 6,
            ..Default::default()
        };
        match analyze(&p, &opts) {
            Ok(r) => {
                let r = r.report;
                println!(
                    "| {:?} | {n}x{n}x{nv}x{nv} | {} | {} | {:.2} | {:.2} | {} | {:.4} | {:.0} |",
                    r.route,
                    r.cells,
                    r.nnz,
                    r.timing.stationary_s,
                    r.timing.eigen_s,
                    r.converged,
                    r.spectral_gap,
                    peak_rss_mib()
                );
            }
            Err(e) => println!(
                "| {route:?} | {n}x{n}x{nv}x{nv} | {} | | failed: {e} | | | | |",
                p.grid.cells()
            ),
        }
    }
}
