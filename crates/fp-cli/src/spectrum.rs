//! `fpgait spectrum CONFIG --modes K --out DIR`: the spectral analysis of
//! [`fp_core::spectral`]; writes `DIR/spectrum.json` and `DIR/modes.zarr` (the stationary
//! measure and the leading eigenmodes as marginals over a `mode` dimension: mode 0 is
//! the stationary measure, mode k the real part of eigenvector k scaled to max |v| = 1).

use std::path::Path;

use fp_core::layout::Blocking;
use fp_core::observables::Observables;
use fp_core::run::Frame;
use fp_core::spectral::{analyze, Route, SpectrumOptions};
use miette::{miette, IntoDiagnostic};
use serde_json::json;

use crate::output::{store_attrs, write_json_atomic, ZarrWriter};
use crate::{init_threads, load_config};

#[allow(clippy::too_many_arguments)]
pub fn run(
    path: &Path,
    out: &Path,
    modes: usize,
    route: Option<&str>,
    shift: f64,
    epsilon: f64,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    let route = match route {
        None | Some("auto") => None,
        Some("lu") => Some(Route::Lu),
        Some("propagator") => Some(Route::Propagator),
        Some(o) => {
            return Err(miette!(
                "`--route` = {o:?}: expected `lu`, `propagator` or `auto`"
            ))
        }
    };
    if modes == 0 {
        return Err(miette!("`--modes` = 0: expected at least 1 eigenpair"));
    }
    if !(shift.is_finite() && shift > 0.0) {
        return Err(miette!("`--shift` = {shift}: expected a number > 0 (1/s)"));
    }
    if !(epsilon > 0.0 && epsilon < 1.0) {
        return Err(miette!(
            "`--epsilon` = {epsilon}: expected a number in (0, 1)"
        ));
    }
    let opts = SpectrumOptions {
        route,
        modes,
        shift,
        epsilon,
        ..Default::default()
    };
    let res = analyze(p, &opts).map_err(|e| match e {
        fp_core::FpError::GridTooLarge { cells, bytes, available } => miette!(
            "the sparse LU of {cells} cells needs about {:.1} GiB, more than the {:.1} GiB available; \
             use `--route propagator` (matrix-free, two densities of memory)",
            bytes as f64 / (1u64 << 30) as f64,
            available as f64 / (1u64 << 30) as f64
        ),
        other => miette!("{other}"),
    })?;
    std::fs::create_dir_all(out).into_diagnostic()?;
    write_modes(out, &lc.source, &lc.config, p, &res).into_diagnostic()?;
    let rj = serde_json::to_value(&res.report).into_diagnostic()?;
    write_json_atomic(&out.join("spectrum.json"), &rj).into_diagnostic()?;
    if !quiet {
        let r = &res.report;
        eprintln!(
            "route {:?}: {} cells, {} of {} eigenpairs converged (assemble {:.2} s, stationary {:.2} s, eigen {:.2} s)",
            r.route, r.cells, r.converged, r.requested, r.timing.assemble_s, r.timing.stationary_s, r.timing.eigen_s
        );
        for (k, (e, res)) in r.eigenvalues.iter().zip(&r.residuals).take(8).enumerate() {
            eprintln!(
                "  lambda_{k} = {:+.5} {:+.5} i   (residual {res:.1e})",
                e[0], e[1]
            );
        }
        eprintln!(
            "spectral gap {:.4} 1/s, relaxation time {:.3} s; Weyl exponent fit {:.2} (OU lattice: {})",
            r.spectral_gap, r.relaxation_time_s, r.weyl.exponent_fit, r.weyl.exponent_predicted
        );
        eprintln!(
            "mode budget (eps = {}, from t = {} s): {} modes{}, {:.3e} bytes as float64 tables",
            r.mode_budget.epsilon,
            r.mode_budget.t_min,
            r.mode_budget.modes_estimated.round(),
            if r.mode_budget.extrapolated {
                " (extrapolated by the fit)"
            } else {
                ""
            },
            r.mode_budget.table_bytes
        );
        for w in &r.warnings {
            eprintln!("warning: {w}");
        }
        eprintln!(
            "wrote {} and {}",
            out.join("spectrum.json").display(),
            out.join("modes.zarr").display()
        );
    }
    Ok(())
}

/// `modes.zarr`: stationary measure and the real parts of the eigenvectors as marginals.
pub fn write_modes(
    out: &Path,
    source: &str,
    config: &fp_core::config::Config,
    p: &fp_core::config::Problem,
    res: &fp_core::spectral::SpectrumResult,
) -> std::io::Result<()> {
    let g = &p.grid;
    let blk = Blocking::new(g.n);
    let mut fields: Vec<Vec<f64>> = Vec::new();
    if !res.stationary.is_empty() {
        fields.push(res.stationary.clone());
    } else {
        fields.push(vec![f64::NAN; g.cells()]);
    }
    for pair in &res.pairs {
        let m = pair
            .vec_re
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()))
            .max(1e-300);
        fields.push(pair.vec_re.iter().map(|v| v / m).collect());
    }
    let idx: Vec<f64> = (0..fields.len()).map(|i| i as f64).collect();
    let mut attrs = store_attrs(source, config, p);
    attrs.insert("eigenvalues".into(), json!(res.report.eigenvalues));
    attrs.insert(
        "modes".into(),
        json!("mode 0: stationary measure; mode k >= 1: Re(eigenvector k) / max|Re|, eigenvalue eigenvalues[k-1]"),
    );
    let mut w = ZarrWriter::create_with_lead(
        &out.join("modes.zarr"),
        g,
        ("mode", "1", "mode index"),
        &idx,
        false,
        attrs,
    )?;
    let mut tiled = vec![0.0; g.cells()];
    for (k, f) in fields.iter().enumerate() {
        blk.to_blocked(f, &mut tiled);
        let obs = Observables::compute(g, &blk, &tiled, 1.0);
        w.write_frame(&Frame {
            index: k,
            t: k as f64,
            obs: &obs,
            density: if g.dofs == fp_core::Dofs::One {
                Some(f)
            } else {
                None
            },
        })?;
    }
    w.finish()
}
