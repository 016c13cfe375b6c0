//! `Problem.risk`: the backward Kolmogorov risk map, written as `risk.zarr` +
//! `risk.json` ([`fp_io::risk`]).

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::errors::{to_py, ConfigError, FpErrorPy};
use crate::util::threads_or_default;
use crate::Problem_;

pub(crate) fn risk(
    this: &Problem_,
    py: Python<'_>,
    out: PathBuf,
    cells: Option<[usize; 4]>,
    hips: Vec<[f64; 2]>,
    threads: Option<usize>,
) -> PyResult<String> {
    if let Some(n) = cells.filter(|n| n.iter().any(|&v| v < 3)) {
        return Err(ConfigError::new_err(format!(
            "cells = {n:?}: expected four cell counts >= 3 (theta_h, theta_k, omega_h, omega_k)"
        )));
    }
    let threads = threads_or_default(threads)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
    let p = fp_core::risk::risk_problem(&this.problem, cells);
    p.grid.check_memory(threads).map_err(|e| to_py(e, None))?;
    let map = py
        .detach(|| pool.install(|| fp_core::risk::risk_map(&p)))
        .map_err(|e| to_py(e, None))?;
    fp_io::risk::write_outputs(&out, &this.source, &p.config, &p, &map, &hips)
        .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", out.display())))?;
    serde_json::to_string(&map.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
}
