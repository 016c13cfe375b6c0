//! Timings and memory of the spectral routes on this machine (a benchmark, not a test):
//! `cargo run --release -p fp-core --example spectral_scaling -- [lu|propagator] N...`.
//! Two-link leg hanging under gravity with noise and damping (the config of
//! tests/spectral.rs), N cells per angle and 2N/3 per velocity.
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
        let cfg = Config::from_toml_str(&format!(
            r#"
[grid]
n = [{n}, {n}, {nv}, {nv}]
omega_h = [-2.0, 2.0]
omega_k = [-3.0, 3.0]
[model]
kind = "two_link"
preset = "adult"
hip = {{ damping = 2.0 }}
knee = {{ valve = 0.5, flexion_damping = [1.0, 3.0], extension_damping = [1.0, 3.0] }}
[noise]
kind = "white"
torque_std = [0.3, 0.1]
[initial]
kind = "gaussian"
mean = [0.0, 0.0, 0.0, 0.0]
std = [0.2, 0.2, 0.5, 0.5]
[time]
t_end = 1.0
dt = 0.02
"#
        ))
        .unwrap();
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
