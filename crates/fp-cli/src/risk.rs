//! `fpgait risk CONFIG --out DIR`: the backward Kolmogorov risk map of
//! [`fp_core::risk`]; writes `DIR/risk.zarr` and `DIR/risk.json` ([`fp_io::risk`]).

use std::path::Path;

use fp_io::load_config;
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

pub fn run(
    path: &Path,
    out: &Path,
    cells: Option<&[usize]>,
    hip: &[String],
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    init_threads(threads)?;
    let hips = hip
        .iter()
        .map(|h| {
            let v: Vec<f64> = h
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| {
                    miette!(
                        "`--hip` = {h:?}: expected THETA_H,OMEGA_H (two numbers, rad and rad/s)"
                    )
                })?;
            match v[..] {
                [a, b] if a.is_finite() && b.is_finite() => Ok([a, b]),
                _ => Err(miette!(
                    "`--hip` = {h:?}: expected THETA_H,OMEGA_H (two numbers, rad and rad/s)"
                )),
            }
        })
        .collect::<miette::Result<Vec<[f64; 2]>>>()?;
    let lc = load_config(path)?;
    let cells = parse_cells(cells)?;
    let p = fp_core::risk::risk_problem(&lc.problem, cells);
    p.grid
        .check_memory(rayon::current_num_threads())
        .map_err(|e| miette!("{e}"))?;
    let map = fp_core::risk::risk_map(&p).map_err(|e| miette!("{e}"))?;
    fp_io::risk::write_outputs(out, &lc.source, &lc.config, &p, &map, &hips).into_diagnostic()?;
    if !quiet {
        let r = &map.report;
        eprintln!(
            "backward Kolmogorov on {} cells: {} + {} explicit steps in {:.2} s",
            r.cells, r.steps[0], r.steps[1], r.wall_s
        );
        eprintln!(
            "initial Gaussian: P(above {} deg) = {:.4}, P(never reaches {} deg) = {:.4}; risk over the grid in [{:.3}, {:.3}]",
            r.band_deg[1], r.p_above, r.band_deg[0], r.p_below, r.risk_range[0], r.risk_range[1]
        );
        let cps = r.cells_per_initial_std;
        let worst = coarsest(cps);
        if worst < 2.0 {
            eprintln!(
                "warning: the risk grid has {:.1}-{:.1} cells per initial standard deviation \
                 (theta_h, theta_k, omega_h, omega_k: {:.1}, {:.1}, {:.1}, {:.1}); at this resolution \
                 the map ranks toe-off states but its probabilities are too high; for the \
                 probability of the initial density use `fpgait solve` with \
                 analysis.limit_state.definition = \"over_swing\", or refine with --cells",
                worst,
                cps.iter().cloned().fold(0.0, f64::max),
                cps[0], cps[1], cps[2], cps[3]
            );
        }
        if worst >= 2.0 {
            eprintln!(
                "{}",
                fp_core::problem::verdict_line(
                    r.probability_outside > r.threshold,
                    &format!(
                        "max knee outside {}-{} deg over the swing",
                        r.band_deg[0], r.band_deg[1]
                    ),
                    &format!("{:.4}", r.probability_outside),
                    r.threshold,
                )
            );
        }
        eprintln!(
            "wrote {} and {}",
            out.join("risk.zarr").display(),
            out.join("risk.json").display()
        );
    }
    Ok(())
}

/// `--cells a,b,c,d`: four cell counts >= 3.
pub fn parse_cells(cells: Option<&[usize]>) -> miette::Result<Option<[usize; 4]>> {
    match cells {
        None => Ok(None),
        Some(&[a, b, c, d]) if a >= 3 && b >= 3 && c >= 3 && d >= 3 => Ok(Some([a, b, c, d])),
        Some(v) => Err(miette!(
            "`--cells` = {v:?}: expected four comma-separated cell counts >= 3 (theta_h, theta_k, omega_h, omega_k)"
        )),
    }
}

/// The fewest cells per initial standard deviation over the active axes.
pub fn coarsest(cells_per_std: [f64; 4]) -> f64 {
    cells_per_std
        .iter()
        .cloned()
        .filter(|v| *v > 0.0)
        .fold(f64::MAX, f64::min)
}
