//! `Problem.control`: the risk-optimal valve, written as `policy.zarr` + `control.json`
//! ([`fp_io::policy`]).

use std::path::PathBuf;
use std::sync::Mutex;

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
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    check_cells(cells)?;
    let (pool, _) = pool(threads)?;
    let p = &this.problem;
    let base = &this.base;
    // `progress(fraction)` after every backward step where the total is known (a
    // feedback valve, whose last step is 1.0), else once with 1.0 at the end (a
    // schedule); the first error it raises is kept (it is not called again) and raised
    // after the solve.
    let failed: Mutex<Option<PyErr>> = Mutex::new(None);
    let tell = |fraction: f64| {
        let Some(cb) = &progress else {
            return;
        };
        let Ok(mut f) = failed.lock() else {
            return;
        };
        if f.is_none() {
            Python::attach(|py| {
                if let Err(e) = cb.call1(py, (fraction,)) {
                    *f = Some(e);
                }
            });
        }
    };
    let on_progress = |c: fp_core::control::ControlProgress| {
        if let Some(t) = c.total {
            tell(c.done as f64 / t as f64);
        }
    };
    let sol = py
        .detach(|| {
            pool.install(|| fp_core::control::solve_with_progress(p, base, cells, &on_progress))
        })
        .map_err(|e| to_py(e, None))?;
    if sol.report.kind == fp_core::control::ControlKind::Schedule {
        tell(1.0);
    }
    if let Some(e) = failed.into_inner().ok().flatten() {
        return Err(e);
    }
    fp_io::policy::write_outputs(&out, &this.source, &p.config, p, &sol)
        .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", out.display())))?;
    serde_json::to_string(&sol.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
}
