//! `Problem.solve`: the forward solve, frames streamed to NumPy arrays (and to
//! `solution.zarr` through [`fp_io::solution::SolutionWriter`] when asked).

use std::ops::ControlFlow;
use std::path::PathBuf;

use fp_core::run::Frame;
use fp_core::FpError;
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{to_py, FpErrorPy};
use crate::util::{series_list, set_grid_coords, threads_or_default};
use crate::Problem_;

/// One saved frame as arrays: `p_theta`, `p_theta_h`, `p_theta_k`, `p_omega`, and the full
/// density when kept.
type FrameArrays = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Option<Vec<f64>>);

pub(crate) fn solve(
    this: &Problem_,
    py: Python<'_>,
    threads: Option<usize>,
    progress: Option<Py<PyAny>>,
    out: Option<PathBuf>,
    full_density: Option<bool>,
) -> PyResult<Py<PyAny>> {
    let threads = threads_or_default(threads)?;
    let mut problem = this.problem.clone();
    if let Some(f) = full_density {
        problem.full_density = f;
    }
    if problem.grid.dofs == fp_core::Dofs::One {
        problem.full_density = true;
    }
    problem.check_memory(threads).map_err(|e| to_py(e, None))?;
    let times = problem.schedule().times();
    let attrs = fp_io::store_attrs(&this.source, &problem.config, &problem);
    let mut writer = match &out {
        None => None,
        Some(dir) => Some(
            fp_io::solution::SolutionWriter::create(dir, &this.source, &problem)
                .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", dir.display())))?,
        ),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
    let n_steps = problem.total_steps();
    let mut frames: Vec<FrameArrays> = Vec::new();
    let mut callback_error: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut on_frame = |f: &Frame| -> fp_core::Result<()> {
            if let Some(w) = writer.as_mut() {
                w.write_frame(f).map_err(|e| FpError::TableFile {
                    path: "solution.zarr".into(),
                    detail: e.to_string(),
                })?;
            }
            frames.push((
                f.obs.p_theta.clone(),
                f.obs.p_theta_h.clone(),
                f.obs.p_theta_k.clone(),
                f.obs.p_omega.clone(),
                f.density.map(|d| d.to_vec()),
            ));
            Ok(())
        };
        let mut on_step = |s: &fp_core::solver::StepInfo| -> ControlFlow<()> {
            Python::attach(|py| {
                if let Err(e) = py.check_signals() {
                    callback_error = Some(e);
                    return ControlFlow::Break(());
                }
                if let Some(cb) = &progress {
                    if let Err(e) = cb.call1(py, (s.step as f64 / n_steps as f64,)) {
                        callback_error = Some(e);
                        return ControlFlow::Break(());
                    }
                }
                ControlFlow::Continue(())
            })
        };
        fp_core::run::solve_in(&problem, Some(&pool), &mut on_frame, &mut on_step)
    });
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            if let Some(w) = writer {
                w.abandon();
            }
            return Err(callback_error.unwrap_or_else(|| to_py(e, None)));
        }
    };
    let summary_json = match writer {
        Some(w) => w
            .finish(&summary)
            .map_err(|e| FpErrorPy::new_err(e.to_string()))?,
        None => serde_json::to_value(&summary).unwrap(),
    };
    // Arrays out: stack frames along time (C order), moved into NumPy without copies.
    let g = &problem.grid;
    let nt = frames.len();
    let stack = |sel: &dyn Fn(&FrameArrays) -> Option<&Vec<f64>>,
                 shape: Vec<usize>|
     -> Option<ArrayD<f64>> {
        let mut data = Vec::with_capacity(nt * shape.iter().product::<usize>());
        for fr in &frames {
            data.extend_from_slice(sel(fr)?);
        }
        let mut full = vec![nt];
        full.extend(shape);
        ArrayD::from_shape_vec(IxDyn(&full), data).ok()
    };
    let d = PyDict::new(py);
    let (nh, nk, nwh, nwk) = (g.n[0], g.n[1], g.n[2], g.n[3]);
    let vars: Vec<(&str, Option<ArrayD<f64>>)> = match g.dofs {
        fp_core::Dofs::Two => vec![
            ("p_theta", stack(&|f| Some(&f.0), vec![nh, nk])),
            ("p_theta_h", stack(&|f| Some(&f.1), vec![nh])),
            ("p_theta_k", stack(&|f| Some(&f.2), vec![nk])),
            ("p_omega", stack(&|f| Some(&f.3), vec![nwh, nwk])),
            (
                "p",
                if problem.full_density {
                    stack(&|f| f.4.as_ref(), vec![nh, nk, nwh, nwk])
                } else {
                    None
                },
            ),
        ],
        fp_core::Dofs::One => vec![
            ("p_theta", stack(&|f| Some(&f.1), vec![nh])),
            ("p_omega", stack(&|f| Some(&f.3), vec![nwh])),
            ("p", stack(&|f| f.4.as_ref(), vec![nh, nwh])),
        ],
    };
    let data = PyDict::new(py);
    for (name, arr) in vars {
        if let Some(a) = arr {
            data.set_item(name, a.into_pyarray(py))?;
        }
    }
    d.set_item("data", data)?;
    let series = match &summary.frame {
        Some(fr) => fp_io::solution::frame_path_series(fr, g.dofs),
        None => Vec::new(),
    };
    d.set_item("series", series_list(py, series)?)?;
    set_grid_coords(py, &d, g, times)?;
    d.set_item("summary", serde_json::to_string(&summary_json).unwrap())?;
    d.set_item("attrs", serde_json::to_string(&attrs).unwrap())?;
    Ok(d.into_any().unbind())
}
