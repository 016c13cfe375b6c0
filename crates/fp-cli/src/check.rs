//! `fpgait check CONFIG`: validate and report, allocating nothing large.

use std::path::Path;

use fp_core::error::human_bytes;
use fp_core::grid::{available_memory_bytes, Axis, Dofs};
use fp_core::preflight::preflight;

use fp_io::load_config;

use crate::init_threads;

pub fn run(path: &Path, threads: Option<usize>) -> miette::Result<()> {
    let threads = init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    let g = &p.grid;
    p.check_memory(threads)
        .map_err(|e| miette::miette!("{e}"))?;
    let pf = preflight(p, threads);
    let axes: Vec<(Axis, &str)> = match g.dofs {
        Dofs::Two => vec![
            (Axis::ThetaH, "theta_h"),
            (Axis::ThetaK, "theta_k"),
            (Axis::OmegaH, "omega_h"),
            (Axis::OmegaK, "omega_k"),
        ],
        Dofs::One => vec![(Axis::ThetaH, "theta"), (Axis::OmegaH, "omega")],
    };
    println!(
        "config   {} (model {}, {} DOF)",
        path.display(),
        p.model.name(),
        if g.dofs == Dofs::Two { 2 } else { 1 }
    );
    let ns: Vec<String> = axes
        .iter()
        .map(|(a, _)| g.n[*a as usize].to_string())
        .collect();
    match p.frame {
        None => println!("grid     {} = {} cells", ns.join(" x "), pf.cells),
        Some(f) => {
            let fa: Vec<String> = axes
                .iter()
                .map(|(a, _)| f.n[*a as usize].to_string())
                .collect();
            println!(
                "grid     moving frame of {} = {} cells; lab domain below, its axes of {} cells \
                 carry the written marginals",
                fa.join(" x "),
                pf.cells,
                ns.join(" x ")
            );
        }
    }
    for (a, name) in &axes {
        let i = *a as usize;
        let unit = if name.starts_with("theta") {
            "deg"
        } else {
            "rad/s"
        };
        let dd = if unit == "deg" {
            g.d[i].to_degrees()
        } else {
            g.d[i]
        };
        let kind = if i < 2 {
            if g.periodic[i] {
                "  periodic circle"
            } else {
                "  window, outflow edges (exits counted)"
            }
        } else {
            "  zero-flux walls"
        };
        println!(
            "  {name:<8} [{:.4}, {:.4}]  d = {dd:.4} {unit}{kind}",
            g.lo[i],
            g.hi(*a)
        );
    }
    let cps = fp_core::frame::cells_per_std(p);
    let per_axis: Vec<String> = axes
        .iter()
        .map(|(a, name)| format!("{name} {:.2}", cps[*a as usize]))
        .collect();
    match p.frame {
        None => println!("frame    fixed; cells per std at t = 0: {}", per_axis.join(", ")),
        Some(f) => println!(
            "frame    moving (span {} std, update every {} step(s), decorrelate {}); the box above is \
             the lab domain; cells per std at t = 0: {}",
            f.span,
            f.update_every,
            f.decorrelate,
            per_axis.join(", ")
        ),
    }
    let avail = available_memory_bytes()
        .map(human_bytes)
        .unwrap_or_else(|| "unknown".into());
    println!(
        "memory   {} needed on {threads} threads ({avail} available)",
        human_bytes(pf.memory_bytes)
    );
    if pf.factor_bytes > 0 {
        println!(
            "         and up to {} more to keep the Chang–Cooper factorizations between \
             steps, used when that fits in a quarter of the available memory (same \
             results, faster steps; less where a plane's lines share one matrix)",
            human_bytes(pf.factor_bytes)
        );
    }
    println!(
        "time     dt = {} s, {} steps to t = {} s, a frame every {} steps, {:?} splitting, scheme {:?}",
        p.dt,
        p.n_steps,
        p.dt * p.n_steps as f64,
        p.save_every_steps,
        p.scheme.splitting,
        p.scheme.scheme
    );
    if p.scheme.scheme == fp_core::scheme::Scheme::HighOrder {
        println!(
            "advect   remap (no sub-steps) along the angles, largest Courant number {:.3}",
            pf.max_courant
        );
    } else {
        println!(
            "advect   largest sub-step Courant number {:.3} (limit {}), up to {} sub-steps per line",
            pf.max_courant, p.scheme.cfl_max, pf.max_advection_substeps
        );
    }
    if pf.max_cross_substeps > 0 {
        println!(
            "cross    max |D34| = {:.4e} rad^2/s^3, {} explicit sub-steps",
            pf.max_abs_d34, pf.max_cross_substeps
        );
        if p.scheme.scheme == fp_core::scheme::Scheme::HighOrder && p.frame.is_some() {
            println!(
                "cross    moving frame: Selling's lattice stencil (positive for any noise correlation)"
            );
        } else if p.scheme.scheme == fp_core::scheme::Scheme::HighOrder {
            let [a, b] = pf.positive_aspect_range;
            let ok = pf.aspect >= a && pf.aspect <= b;
            println!(
                "cross    positive splitting needs dwk/dwh in [{a:.3}, {b:.3}]; the grid has {:.3}{}",
                pf.aspect,
                if ok {
                    " (positive)"
                } else {
                    " -- NOT positive: change grid.omega_h/omega_k ranges or cell counts"
                }
            );
        }
    } else {
        println!("cross    D34 = 0: no cross-diffusion stage");
    }
    println!(
        "peclet   |w| = |b| dw / D in [{:.3e}, {:.3e}]; {:.1} % of velocity faces have |w| > 1 (drift dominated)",
        pf.peclet_min,
        pf.peclet_max,
        100.0 * pf.peclet_fraction_above_1
    );
    if p.frame.is_some() {
        println!(
            "note     Courant, sub-step and Peclet figures above are for the lab grid; the moving \
             frame's cells are finer"
        );
    }
    if pf.peclet_fraction_above_2 > 0.25 && p.scheme.scheme == fp_core::scheme::Scheme::Paper {
        println!(
            "warning: on {:.0} % of the velocity faces |w| > 2, where the Chang-Cooper stage's numerical \
             diffusion (about |b| dw / 2) exceeds the physical diffusion: the paper scheme will over-spread \
             the density; refine the velocity grid (or narrow grid.omega_h / grid.omega_k), or use \
             time.scheme = \"high_order\"",
            100.0 * pf.peclet_fraction_above_2
        );
    }
    println!("ok");
    Ok(())
}
