//! Small conversions shared by the bindings.

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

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

/// `d["coords"]` (cell centres per axis of `g` and `time`) and `d["dims"]` (the axis names
/// of the stores, [`fp_io::dims`]): the coordinates of the dataset Python builds.
pub(crate) fn set_grid_coords(
    py: Python<'_>,
    d: &Bound<'_, PyDict>,
    g: &fp_core::Grid,
    times: Vec<f64>,
) -> PyResult<()> {
    use fp_core::Axis;
    let axes: &[Axis] = match g.dofs {
        fp_core::Dofs::Two => &[Axis::ThetaH, Axis::ThetaK, Axis::OmegaH, Axis::OmegaK],
        fp_core::Dofs::One => &[Axis::ThetaH, Axis::OmegaH],
    };
    let dims = fp_io::dims(g);
    let coords = PyDict::new(py);
    for (name, &ax) in dims.iter().zip(axes) {
        coords.set_item(*name, g.centres(ax).into_pyarray(py))?;
    }
    coords.set_item("time", times.into_pyarray(py))?;
    d.set_item("coords", coords)?;
    d.set_item("dims", PyList::new(py, &dims)?)?;
    Ok(())
}

/// `cells` of a backward grid (`risk`, `control`): four counts >= 3, or none.
pub(crate) fn check_cells(cells: Option<[usize; 4]>) -> PyResult<()> {
    if let Some(n) = cells.filter(|n| n.iter().any(|&v| v < 3)) {
        return Err(ConfigError::new_err(format!(
            "cells = {n:?}: expected four cell counts >= 3 (theta_h, theta_k, omega_h, omega_k)"
        )));
    }
    Ok(())
}

/// A thread pool of `threads` (default [`threads_or_default`]) and its size.
pub(crate) fn pool(threads: Option<usize>) -> PyResult<(rayon::ThreadPool, usize)> {
    let threads = threads_or_default(threads)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| crate::errors::FpErrorPy::new_err(e.to_string()))?;
    Ok((pool, threads))
}
