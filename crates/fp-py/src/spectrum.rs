//! `Problem.spectrum`: the spectral analysis (and `spectrum.json` + `modes.zarr` when
//! asked).

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::errors::{to_py, ConfigError, FpErrorPy};
use crate::util::threads_or_default;
use crate::Problem_;

pub(crate) fn spectrum(
    this: &Problem_,
    py: Python<'_>,
    modes: usize,
    route: Option<String>,
    generator: Option<String>,
    propagator_dt: Option<f64>,
    krylov_span: Option<f64>,
    shift: f64,
    epsilon: f64,
    threads: Option<usize>,
    out: Option<PathBuf>,
) -> PyResult<String> {
    let threads = threads_or_default(threads)?;
    let opts = fp_core::spectral::SpectrumOptions::from_user(
        modes,
        route.as_deref(),
        generator.as_deref(),
        shift,
        epsilon,
        propagator_dt,
        krylov_span,
        "",
    )
    .map_err(ConfigError::new_err)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
    let problem = &this.problem;
    let res = py
        .detach(|| pool.install(|| fp_core::spectral::analyze(problem, &opts)))
        .map_err(|e| to_py(e, None))?;
    if let Some(dir) = &out {
        fp_io::spectrum::write_outputs(dir, &this.source, &problem.config, problem, &res)
            .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", dir.display())))?;
    }
    serde_json::to_string(&res.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
}
