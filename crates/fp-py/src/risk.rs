//! `Problem.risk`: the backward Kolmogorov risk map, written as `risk.zarr` +
//! `risk.json` ([`fp_io::risk`]).

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::errors::{to_py, FpErrorPy};
use crate::util::{check_cells, pool};
use crate::Problem_;

pub(crate) fn risk(
    this: &Problem_,
    py: Python<'_>,
    out: PathBuf,
    cells: Option<[usize; 4]>,
    hips: Vec<[f64; 2]>,
    threads: Option<usize>,
) -> PyResult<String> {
    check_cells(cells)?;
    let (pool, threads) = pool(threads)?;
    let p = fp_core::risk::risk_problem(&this.problem, cells);
    p.grid.check_memory(threads).map_err(|e| to_py(e, None))?;
    let map = py
        .detach(|| pool.install(|| fp_core::risk::risk_map(&p)))
        .map_err(|e| to_py(e, None))?;
    fp_io::risk::write_outputs(&out, &this.source, &p.config, &p, &map, &hips)
        .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", out.display())))?;
    serde_json::to_string(&map.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
}
