//! `fpgait spectrum CONFIG --modes K --out DIR`: the spectral analysis of
//! [`fp_core::spectral`]; writes `DIR/spectrum.json` and `DIR/modes.zarr`
//! ([`fp_io::spectrum`]).

use std::path::Path;

use fp_core::spectral::{analyze, SpectrumOptions};
use fp_io::load_config;
use miette::{miette, IntoDiagnostic};

use crate::init_threads;

#[allow(clippy::too_many_arguments)]
pub fn run(
    path: &Path,
    out: &Path,
    modes: usize,
    route: Option<&str>,
    generator: Option<&str>,
    propagator_dt: Option<f64>,
    krylov_span: Option<f64>,
    shift: f64,
    epsilon: f64,
    threads: Option<usize>,
    quiet: bool,
) -> miette::Result<()> {
    init_threads(threads)?;
    let lc = load_config(path)?;
    let p = &lc.problem;
    let opts = SpectrumOptions::from_user(
        modes,
        route,
        generator,
        shift,
        epsilon,
        propagator_dt,
        krylov_span,
        "--",
    )
    .map_err(|e| miette!("{e}"))?;
    let res = analyze(p, &opts).map_err(|e| match e {
        fp_core::FpError::GridTooLarge { cells, bytes, available } => miette!(
            "the sparse LU of {cells} cells needs about {:.1} GiB, more than the {:.1} GiB available; \
             use `--route propagator` (matrix-free, two densities of memory)",
            bytes as f64 / (1u64 << 30) as f64,
            available as f64 / (1u64 << 30) as f64
        ),
        other => miette!("{other}"),
    })?;
    fp_io::spectrum::write_outputs(out, &lc.source, &lc.config, p, &res).into_diagnostic()?;
    if !quiet {
        let r = &res.report;
        eprintln!(
            "route {:?}: {} cells, {} of {} eigenpairs converged (assemble {:.2} s, stationary {:.2} s, eigen {:.2} s)",
            r.route, r.cells, r.converged, r.requested, r.timing.assemble_s, r.timing.stationary_s, r.timing.eigen_s
        );
        if let Some(m) = r.krylov_steps {
            eprintln!("  Krylov-Schur on {m} propagator steps per application");
        }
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
