//! `Problem.control`: the risk-optimal valve, written as `policy.zarr` + `control.json`
//! ([`fp_io::policy`]).

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::errors::{to_py, FpErrorPy};
use crate::util::{check_cells, pool};
use crate::Problem_;

pub(crate) fn control(
    this: &Problem_,
    py: Python<'_>,
    out: PathBuf,
    cells: Option<[usize; 4]>,
    threads: Option<usize>,
) -> PyResult<String> {
    check_cells(cells)?;
    let (pool, _) = pool(threads)?;
    let p = &this.problem;
    let base = &this.base;
    let sol = py
        .detach(|| pool.install(|| fp_core::control::solve(p, base, cells)))
        .map_err(|e| to_py(e, None))?;
    fp_io::policy::write_outputs(&out, &this.source, &p.config, p, &sol)
        .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", out.display())))?;
    serde_json::to_string(&sol.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
}
