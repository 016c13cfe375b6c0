//! Small conversions shared by the bindings.

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyList;

use crate::errors::ConfigError;

/// The store's 1D variables ([`fp_io::Series`]) as `(name, dim, values, units, long_name)`
/// tuples, so Python builds them with the writer's own names and attributes.
pub(crate) fn series_list(
    py: Python<'_>,
    series: Vec<fp_io::Series>,
) -> PyResult<Bound<'_, PyList>> {
    let items = series
        .into_iter()
        .map(|s| {
            (
                s.name,
                s.dim,
                s.values.into_pyarray(py),
                s.units,
                s.long_name,
            )
        })
        .collect::<Vec<_>>();
    PyList::new(py, items)
}

pub(crate) fn threads_or_default(threads: Option<usize>) -> PyResult<usize> {
    let env = std::env::var("FPGAIT_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok());
    let n = threads.or(env).unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    if n == 0 {
        return Err(ConfigError::new_err(
            "`threads` = 0: expected a thread count >= 1",
        ));
    }
    Ok(n)
}

pub(crate) fn json_to_py(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    let json = py.import("json")?;
    Ok(json
        .call_method1("loads", (serde_json::to_string(v).unwrap(),))?
        .unbind())
}
