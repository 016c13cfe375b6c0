//! The stationary measure of the two-link leg hanging with noise and damping
//! (examples/hanging_leg.toml) on an N^4 grid by the propagator's power iteration (a
//! benchmark, not a test): `cargo run --release -p fp-core --example stationary_measure --
//! N DT` (DT the propagator step). Prints wall time, iterations, negative mass and the
//! process's peak memory.
use fp_core::config::Config;
use fp_core::spectral::propagator::Propagator;
fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = a.first().and_then(|v| v.parse().ok()).unwrap_or(24);
    let dt: f64 = a.get(1).and_then(|v| v.parse().ok()).unwrap_or(0.05);
    let mut cfg =
        Config::from_toml_str(include_str!("../../../examples/hanging_leg.toml")).unwrap();
    cfg.grid.n = vec![n, n, n, n];
    let p = cfg.build(std::path::Path::new(".")).unwrap();
    let t0 = std::time::Instant::now();
    let prop = Propagator::new(&p, dt);
    let p0 = fp_core::solver::gaussian_density(&p.grid, p.initial_mean, p.initial_std);
    let (st, it, ch) = prop.stationary(p0, 1e-10, 20000);
    let rss = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .map(str::to_string)
        })
        .unwrap_or_default();
    let neg: f64 = st.iter().map(|v| (-v).max(0.0)).sum::<f64>() * p.grid.dv();
    println!("{n}^4 ({} cells) dt {dt}: {:.1} s, {it} iterations, last change {ch:.1e}, negative mass {neg:.1e}, {rss}", p.grid.cells(), t0.elapsed().as_secs_f64());
}
