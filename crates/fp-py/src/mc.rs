//! `Problem.monte_carlo`: the ensemble (weak2 or Euler–Maruyama, fixed step or step
//! control), histograms and per-path variables as NumPy arrays (and `mc.zarr` when asked).

use std::path::PathBuf;

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{to_py, FpErrorPy};
use crate::util::{series_list, set_grid_coords, threads_or_default};
use crate::Problem_;

/// The stepping options of `Problem.monte_carlo`.
pub(crate) struct Stepping<'a> {
    pub(crate) scheme: &'a str,
    /// `None`: automatic step control.
    pub(crate) substeps: Option<usize>,
    pub(crate) crossing: bool,
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn monte_carlo(
    this: &Problem_,
    py: Python<'_>,
    paths: usize,
    seed: u64,
    threads: Option<usize>,
    out: Option<PathBuf>,
    stepping: &Stepping,
    policy: Option<PathBuf>,
) -> PyResult<Py<PyAny>> {
    let threads = threads_or_default(threads)?;
    let scheme: fp_core::mc::McScheme = stepping.scheme.parse().map_err(|_| {
        crate::errors::ConfigError::new_err(format!(
            "scheme = {:?}: expected one of \"em\", \"weak2\"",
            stepping.scheme
        ))
    })?;
    if stepping.substeps == Some(0) {
        return Err(crate::errors::ConfigError::new_err(
            "substeps = 0: expected at least 1 Monte Carlo step per solver step, or None for \
             the automatic step control",
        ));
    }
    let opts = fp_core::mc::McOptions {
        scheme,
        substeps: 1,
        crossing: stepping.crossing,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
    let problem = &this.problem;
    let loaded = match &policy {
        None => None,
        Some(dir) => {
            let lp = fp_io::policy::read_policy(dir)
                .map_err(|e| crate::errors::ConfigError::new_err(format!("policy: {e}")))?;
            let models = fp_core::control::valve_models(problem, &this.base, lp.values())
                .map_err(|e| to_py(e, None))?;
            Some((lp, models))
        }
    };
    let (r, mut summary, _control) = py
        .detach(|| {
            let closed = loaded.as_ref().map(|(lp, models)| fp_core::mc::ClosedLoop {
                models,
                policy: lp.as_policy(),
            });
            fp_core::mc::ensemble(
                problem,
                closed.as_ref(),
                paths,
                seed,
                &opts,
                stepping.substeps,
                Some(&pool),
            )
        })
        .map_err(|e| to_py(e, None))?;
    summary.policy = policy.as_ref().map(|d| d.display().to_string());
    if let Some(dir) = &out {
        fp_io::mc::write_outputs(dir, &this.source, &problem.config, problem, &r, &summary)
            .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", dir.display())))?;
    }
    let g = &problem.grid;
    let nt = r.frames.len();
    let one = g.dofs == fp_core::Dofs::One;
    let (nh, nk, nwh, nwk) = (g.n[0], g.n[1], g.n[2], g.n[3]);
    let mut st: [Vec<f64>; 5] = Default::default();
    for k in 0..nt {
        let m = r.marginals(g, k);
        for (a, b) in st.iter_mut().zip(m.iter()) {
            a.extend_from_slice(b);
        }
        if one {
            st[4].extend(r.joint(g, k));
        }
    }
    let arr = |v: Vec<f64>, shape: Vec<usize>| -> PyResult<ArrayD<f64>> {
        ArrayD::from_shape_vec(IxDyn(&shape), v).map_err(|e| FpErrorPy::new_err(e.to_string()))
    };
    let data = PyDict::new(py);
    let [pt, ph, pk, pw, pj] = st;
    if one {
        data.set_item("p_theta", arr(ph, vec![nt, nh])?.into_pyarray(py))?;
        data.set_item("p_omega", arr(pw, vec![nt, nwh])?.into_pyarray(py))?;
        data.set_item("p", arr(pj, vec![nt, nh, nwh])?.into_pyarray(py))?;
    } else {
        data.set_item("p_theta", arr(pt, vec![nt, nh, nk])?.into_pyarray(py))?;
        data.set_item("p_theta_h", arr(ph, vec![nt, nh])?.into_pyarray(py))?;
        data.set_item("p_theta_k", arr(pk, vec![nt, nk])?.into_pyarray(py))?;
        data.set_item("p_omega", arr(pw, vec![nt, nwh, nwk])?.into_pyarray(py))?;
    }
    let d = PyDict::new(py);
    d.set_item("data", data)?;
    d.set_item("series", series_list(py, fp_io::mc::path_series(&r, one))?)?;
    set_grid_coords(py, &d, g, r.frames.iter().map(|f| f.t).collect())?;
    d.set_item(
        "summary",
        serde_json::to_string(&summary).map_err(|e| FpErrorPy::new_err(e.to_string()))?,
    )?;
    Ok(d.into_any().unbind())
}
