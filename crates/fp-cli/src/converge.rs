//! `fpgait converge`: the convergence study of [`fp_core::convergence`].

use std::path::Path;

use fp_core::convergence::{convergence_study, markdown_table};
use fp_core::scheme::Scheme;

use fp_io::{diagnostics, load_config};

use crate::init_threads;

pub fn run(
    path: &Path,
    cells: &[usize],
    dts: &[f64],
    schemes: &[String],
    json: Option<&Path>,
    threads: Option<usize>,
) -> miette::Result<()> {
    let loaded = load_config(path)?;
    init_threads(threads)?;
    let mut sch = Vec::new();
    for s in schemes {
        sch.push(match s.as_str() {
            "paper" => Scheme::Paper,
            "high_order" => Scheme::HighOrder,
            other => {
                return Err(miette::miette!(
                    "`--scheme` = {other:?}: expected `paper` or `high_order` (comma separated)"
                ))
            }
        });
    }
    let dts: Vec<f64> = if dts.is_empty() {
        vec![loaded.config.time.dt]
    } else {
        dts.to_vec()
    };
    if let Some(bad) = dts.iter().find(|d| !(d.is_finite() && **d > 0.0)) {
        return Err(miette::miette!(
            "`--dt` = {bad}: expected time steps > 0 in s"
        ));
    }
    if let Some(bad) = cells.iter().find(|n| **n < 3) {
        return Err(miette::miette!(
            "`--cells` = {bad}: expected at least 3 cells per axis"
        ));
    }
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let report = convergence_study(
        &loaded.config,
        &base,
        &sch,
        cells,
        &dts,
        None,
        &mut |s, n, dt| eprintln!("converge: {s:?}, {n} cells/axis, dt = {dt} s"),
    )
    .map_err(|e| diagnostics::config_diagnostic(path, &loaded.source, &e))?;
    println!("{}", markdown_table(&report));
    if let Some(j) = json {
        let text = serde_json::to_string_pretty(&report).expect("report serializes");
        std::fs::write(j, text)
            .map_err(|e| miette::miette!("cannot write `{}`: {e}", j.display()))?;
    }
    Ok(())
}
