//! `fpgait._core`: thin PyO3 wrappers over `fp-core` and the `fpgait` CLI. Nothing
//! numerical lives here; the Python package `fpgait` (python/fpgait) builds the public
//! API (xarray datasets, progress meters) on top.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use fp_core::config::Config;
use fp_core::problem::Problem;
use fp_core::run::Frame;
use fp_core::FpError;
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyReadonlyArrayDyn};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

create_exception!(
    _core,
    FpErrorPy,
    PyException,
    "Base class of every fpgait error."
);
create_exception!(
    _core,
    ConfigError,
    FpErrorPy,
    "A config value, key, table file or table array is invalid."
);
create_exception!(
    _core,
    GridError,
    FpErrorPy,
    "The grid cannot be solved here (too large for memory)."
);
create_exception!(
    _core,
    NumericalError,
    FpErrorPy,
    "The solution stopped being finite."
);

/// Map a core error (with the config source, when there is one) to the Python hierarchy,
/// with the same message as the CLI.
fn to_py(err: FpError, source: Option<(&Path, &str)>) -> PyErr {
    let msg = match (&err, source) {
        (FpError::ConfigSyntax { .. } | FpError::InvalidConfig { .. }, Some((path, src))) => {
            let report = fp_io::diagnostics::config_diagnostic(path, src, &err);
            let help = report.help().map(|h| h.to_string());
            match help {
                Some(h) => format!("{report}; {h}"),
                None => report.to_string(),
            }
        }
        _ => err.to_string(),
    };
    match err {
        FpError::ConfigSyntax { .. }
        | FpError::InvalidConfig { .. }
        | FpError::TableFile { .. }
        | FpError::NonFiniteCoefficient { .. }
        | FpError::NegativeDiffusion { .. } => ConfigError::new_err(msg),
        FpError::GridTooLarge { .. } => GridError::new_err(msg),
        FpError::Spectral { .. } => GridError::new_err(msg),
        FpError::Interrupted { .. } => PyKeyboardInterrupt::new_err(msg),
        _ => NumericalError::new_err(msg),
    }
}

/// One saved frame as arrays: `p_theta`, `p_theta_h`, `p_theta_k`, `p_omega`, and the full
/// density when kept.
type FrameArrays = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Option<Vec<f64>>);

/// The store's 1D variables ([`fp_io::Series`]) as `(name, dim, values, units, long_name)`
/// tuples, so Python builds them with the writer's own names and attributes.
fn series_list(py: Python<'_>, series: Vec<fp_io::Series>) -> PyResult<Bound<'_, PyList>> {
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

/// A validated problem: grid, model, initial condition, time stepping.
#[pyclass(name = "Problem", module = "fpgait._core", frozen)]
struct Problem_ {
    problem: Problem,
    source: String,
}

fn build(
    config: Config,
    source: String,
    path: PathBuf,
    base: &Path,
    tables: Option<&Bound<'_, PyDict>>,
) -> PyResult<Problem_> {
    let src = Some((path.as_path(), source.as_str()));
    let problem = match tables {
        None => config.build(base),
        Some(d) => {
            let mut fields: Vec<(String, ArrayD<f64>)> = Vec::new();
            for (k, v) in d.iter() {
                let name: String = k.extract()?;
                let arr: PyReadonlyArrayDyn<f64> = v.extract().map_err(|_| {
                    ConfigError::new_err(format!("table field `{name}` must be a float64 numpy array (use numpy.asarray(x, dtype=numpy.float64))"))
                })?;
                fields.push((name, arr.as_array().to_owned()));
            }
            config.build_with_tables(base, &|name| {
                fields
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, a)| a.clone())
                    .ok_or_else(|| FpError::TableFile { path: name.to_string(), detail: format!("no array given for field `{name}`") })
            })
        }
    }
    .map_err(|e| to_py(e, src))?;
    Ok(Problem_ { problem, source })
}

#[pymethods]
impl Problem_ {
    /// Parse TOML text (`path` is used in messages and resolves relative table files).
    #[staticmethod]
    #[pyo3(signature = (text, path, tables=None))]
    fn from_toml(
        text: String,
        path: PathBuf,
        tables: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let src = Some((path.as_path(), text.as_str()));
        let config = Config::from_toml_str(&text).map_err(|e| to_py(e, src))?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        build(config, text.clone(), path.clone(), &base, tables)
    }

    /// Parse a JSON document with the TOML schema (what a Python dict becomes).
    #[staticmethod]
    #[pyo3(signature = (text, base_dir, tables=None))]
    fn from_json(
        text: String,
        base_dir: PathBuf,
        tables: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let config: Config = serde_json::from_str(&text)
            .map_err(|e| ConfigError::new_err(format!("invalid config: {e}")))?;
        let toml_text = toml::to_string(&config).unwrap_or_default();
        build(
            config,
            toml_text,
            base_dir.join("<dict>"),
            &base_dir,
            tables,
        )
    }

    /// The config as TOML text.
    #[getter]
    fn config_toml(&self) -> String {
        self.source.clone()
    }

    /// Grid cells per axis, `(n_theta_h, n_theta_k, n_omega_h, n_omega_k)` (1 DOF:
    /// `(n_theta, n_omega)`).
    #[getter]
    fn shape(&self) -> Vec<usize> {
        let g = &self.problem.grid;
        match g.dofs {
            fp_core::Dofs::Two => g.n.to_vec(),
            fp_core::Dofs::One => vec![g.n[0], g.n[2]],
        }
    }

    /// Number of time steps and the step (s).
    #[getter]
    fn n_steps(&self) -> usize {
        self.problem.n_steps
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.problem.dt
    }

    /// The numbers `fpgait check` prints, as a dict.
    #[pyo3(signature = (threads=None))]
    fn check(&self, py: Python<'_>, threads: Option<usize>) -> PyResult<Py<PyAny>> {
        let t = threads_or_default(threads)?;
        self.problem.check_memory(t).map_err(|e| to_py(e, None))?;
        let pf = fp_core::preflight::preflight(&self.problem, t);
        json_to_py(py, &serde_json::to_value(pf).unwrap())
    }

    /// Solve. Returns a dict of NumPy arrays and JSON strings that `fpgait.solve` turns
    /// into an `xarray.Dataset`. The GIL is released while solving; `progress(fraction)`
    /// is called after every step with the GIL held, and Ctrl-C stops the run with
    /// `KeyboardInterrupt`. With `out`, `solution.zarr` and `summary.json` are also
    /// written there exactly as `fpgait solve` writes them (atomically).
    #[pyo3(signature = (threads=None, progress=None, out=None, full_density=None))]
    fn solve(
        &self,
        py: Python<'_>,
        threads: Option<usize>,
        progress: Option<Py<PyAny>>,
        out: Option<PathBuf>,
        full_density: Option<bool>,
    ) -> PyResult<Py<PyAny>> {
        let threads = threads_or_default(threads)?;
        let mut problem = self.problem.clone();
        if let Some(f) = full_density {
            problem.full_density = f;
        }
        if problem.grid.dofs == fp_core::Dofs::One {
            problem.full_density = true;
        }
        problem.check_memory(threads).map_err(|e| to_py(e, None))?;
        let times = problem.schedule().times();
        let attrs = fp_io::store_attrs(&self.source, &problem.config, &problem);
        let mut writer = match &out {
            None => None,
            Some(dir) => Some(
                fp_io::solution::SolutionWriter::create(dir, &self.source, &problem).map_err(
                    |e| FpErrorPy::new_err(format!("cannot write {}: {e}", dir.display())),
                )?,
            ),
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
        let n_steps = problem.n_steps;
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
        let dims = fp_io::dims(g);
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
        let axes: Vec<fp_core::Axis> = match g.dofs {
            fp_core::Dofs::Two => vec![
                fp_core::Axis::ThetaH,
                fp_core::Axis::ThetaK,
                fp_core::Axis::OmegaH,
                fp_core::Axis::OmegaK,
            ],
            fp_core::Dofs::One => vec![fp_core::Axis::ThetaH, fp_core::Axis::OmegaH],
        };
        let coords = PyDict::new(py);
        for (name, ax) in dims.iter().zip(axes) {
            coords.set_item(*name, g.centres(ax).into_pyarray(py))?;
        }
        coords.set_item("time", times.into_pyarray(py))?;
        d.set_item("coords", coords)?;
        d.set_item("dims", PyList::new(py, &dims)?)?;
        d.set_item("summary", serde_json::to_string(&summary_json).unwrap())?;
        d.set_item("attrs", serde_json::to_string(&attrs).unwrap())?;
        Ok(d.into_any().unbind())
    }

    /// Monte Carlo (Euler–Maruyama) of the same SDE with `paths` paths from `seed`
    /// (bitwise the same on any thread count). Returns a dict with `data` (histogram
    /// densities on the FP grid, stacked over time, and per-path functionals), `coords`,
    /// `summary` (JSON text). With `out`, writes `mc.zarr` and `summary.json` there as
    /// `fpgait mc` does. The GIL is released while the paths run.
    #[pyo3(signature = (paths, seed=0, threads=None, out=None, substeps=1))]
    fn monte_carlo(
        &self,
        py: Python<'_>,
        paths: usize,
        seed: u64,
        threads: Option<usize>,
        out: Option<PathBuf>,
        substeps: usize,
    ) -> PyResult<Py<PyAny>> {
        let threads = threads_or_default(threads)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
        let problem = &self.problem;
        let r = py
            .detach(|| fp_core::mc::monte_carlo_with(problem, paths, seed, substeps, Some(&pool)))
            .map_err(|e| to_py(e, None))?;
        let summary = fp_core::mc::summarize(problem, &r);
        if let Some(dir) = &out {
            fp_io::mc::write_outputs(dir, &self.source, &problem.config, problem, &r, &summary)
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
        let times: Vec<f64> = r.frames.iter().map(|f| f.t).collect();
        d.set_item("times", times.into_pyarray(py))?;
        d.set_item(
            "summary",
            serde_json::to_string(&summary).map_err(|e| FpErrorPy::new_err(e.to_string()))?,
        )?;
        Ok(d.into_any().unbind())
    }

    /// Spectral analysis of the discrete Kolmogorov operator (`fpgait spectrum`): returns
    /// the `spectrum.json` report as JSON text; with `out`, writes `spectrum.json` and
    /// `modes.zarr` there. `route`: `None`/"auto", "lu" or "propagator". GIL released.
    #[pyo3(signature = (modes=fp_core::spectral::DEFAULT_MODES, route=None, shift=fp_core::spectral::DEFAULT_SHIFT, epsilon=fp_core::spectral::DEFAULT_EPSILON, threads=None, out=None))]
    #[allow(clippy::too_many_arguments)]
    fn spectrum(
        &self,
        py: Python<'_>,
        modes: usize,
        route: Option<String>,
        shift: f64,
        epsilon: f64,
        threads: Option<usize>,
        out: Option<PathBuf>,
    ) -> PyResult<String> {
        let threads = threads_or_default(threads)?;
        let opts = fp_core::spectral::SpectrumOptions::from_user(
            modes,
            route.as_deref(),
            shift,
            epsilon,
            "",
        )
        .map_err(ConfigError::new_err)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| FpErrorPy::new_err(e.to_string()))?;
        let problem = &self.problem;
        let res = py
            .detach(|| pool.install(|| fp_core::spectral::analyze(problem, &opts)))
            .map_err(|e| to_py(e, None))?;
        if let Some(dir) = &out {
            fp_io::spectrum::write_outputs(dir, &self.source, &problem.config, problem, &res)
                .map_err(|e| FpErrorPy::new_err(format!("cannot write {}: {e}", dir.display())))?;
        }
        serde_json::to_string(&res.report).map_err(|e| FpErrorPy::new_err(e.to_string()))
    }

    /// Local-linear kernel regression of the accelerations on the grid with this
    /// problem's model as the prior (`fp_core::identify::kernel`). `states`: `(m, 4)`
    /// (1 DOF: `(m, 2)`), `accel`: `(m, 2)` (1 DOF: `(m,)`). Returns a dict of C-order
    /// arrays `a3`, `a4`, `weight`, `n_eff`, the prior's `d33`, `d34`, `d44` at the cell
    /// centres, and `bandwidth`.
    #[pyo3(signature = (states, accel, bandwidth=None, n0=5.0))]
    fn kernel_regression(
        &self,
        py: Python<'_>,
        states: PyReadonlyArrayDyn<f64>,
        accel: PyReadonlyArrayDyn<f64>,
        bandwidth: Option<Vec<f64>>,
        n0: f64,
    ) -> PyResult<Py<PyAny>> {
        let g = &self.problem.grid;
        let one = g.dofs == fp_core::Dofs::One;
        let xs = states.as_array();
        let av = accel.as_array();
        let sd = if one { 2usize } else { 4 };
        if xs.ndim() != 2 || xs.shape()[1] != sd {
            return Err(ConfigError::new_err(format!(
                "`states` must have shape (m, {sd}) for this grid, got {:?}",
                xs.shape()
            )));
        }
        let m = xs.shape()[0];
        let ok_a = if one {
            (av.ndim() == 1 && av.shape()[0] == m) || (av.ndim() == 2 && av.shape() == [m, 1])
        } else {
            av.ndim() == 2 && av.shape() == [m, 2]
        };
        if !ok_a {
            return Err(ConfigError::new_err(format!(
                "`accel` must have shape ({m}{}) to match `states`, got {:?}",
                if one { ",)" } else { ", 2)" },
                av.shape()
            )));
        }
        let x: Vec<[f64; 4]> = (0..m)
            .map(|i| {
                if one {
                    [xs[[i, 0]], 0.0, xs[[i, 1]], 0.0]
                } else {
                    [xs[[i, 0]], xs[[i, 1]], xs[[i, 2]], xs[[i, 3]]]
                }
            })
            .collect();
        let flat: Vec<f64> = av.iter().copied().collect();
        let a: Vec<[f64; 2]> = (0..m)
            .map(|i| {
                if one {
                    [flat[i], 0.0]
                } else {
                    [flat[2 * i], flat[2 * i + 1]]
                }
            })
            .collect();
        let bw = match bandwidth {
            None => None,
            Some(b) if b.len() == sd => Some(if one {
                [b[0], 0.0, b[1], 0.0]
            } else {
                [b[0], b[1], b[2], b[3]]
            }),
            Some(b) => {
                return Err(ConfigError::new_err(format!(
                    "`bandwidth` needs {sd} values (one per axis), got {}",
                    b.len()
                )))
            }
        };
        let problem = &self.problem;
        let f = py
            .detach(|| fp_core::identify::kernel::kernel_regression(problem, &x, &a, bw, n0))
            .map_err(|e| to_py(e, None))?;
        let shape: Vec<usize> = if one {
            vec![g.n[0], g.n[2]]
        } else {
            g.n.to_vec()
        };
        let mk = |v: Vec<f64>| ArrayD::from_shape_vec(IxDyn(&shape), v).unwrap();
        let (mut d33, mut d34, mut d44) = (Vec::new(), Vec::new(), Vec::new());
        for c in 0..g.cells() {
            let (i0, i1, i2, i3) = (
                c / (g.n[1] * g.n[2] * g.n[3]),
                (c / (g.n[2] * g.n[3])) % g.n[1],
                (c / g.n[3]) % g.n[2],
                c % g.n[3],
            );
            let xc = [
                g.centre(fp_core::Axis::ThetaH, i0),
                if g.n[1] > 1 {
                    g.centre(fp_core::Axis::ThetaK, i1)
                } else {
                    0.0
                },
                g.centre(fp_core::Axis::OmegaH, i2),
                if g.n[3] > 1 {
                    g.centre(fp_core::Axis::OmegaK, i3)
                } else {
                    0.0
                },
            ];
            let d = problem.model.diffusion(xc);
            d33.push(d.d33);
            d34.push(d.d34);
            d44.push(d.d44);
        }
        let out = PyDict::new(py);
        out.set_item("a3", mk(f.a3).into_pyarray(py))?;
        out.set_item("a4", mk(f.a4).into_pyarray(py))?;
        out.set_item("weight", mk(f.weight).into_pyarray(py))?;
        out.set_item("n_eff", mk(f.n_eff).into_pyarray(py))?;
        out.set_item("d33", mk(d33).into_pyarray(py))?;
        out.set_item("d34", mk(d34).into_pyarray(py))?;
        out.set_item("d44", mk(d44).into_pyarray(py))?;
        let bwv: Vec<f64> = if one {
            vec![f.bandwidth[0], f.bandwidth[2]]
        } else {
            f.bandwidth.to_vec()
        };
        out.set_item("bandwidth", bwv)?;
        Ok(out.into_any().unbind())
    }

    /// Local Péclet numbers `w = b dw / D` on the velocity plane at the angle cell that
    /// contains `(theta_h, theta_k)` (rad): a dict with `w_h`, `w_k` (arrays over
    /// `(omega_h, omega_k)` cell centres), and the cell's angles.
    fn peclet_plane(&self, py: Python<'_>, theta_h: f64, theta_k: f64) -> PyResult<Py<PyAny>> {
        let pp = fp_core::peclet::peclet_plane(&self.problem, theta_h, theta_k);
        let g = &self.problem.grid;
        let shape = vec![g.n[2], g.n[3]];
        let d = PyDict::new(py);
        d.set_item(
            "w_h",
            ArrayD::from_shape_vec(IxDyn(&shape), pp.w_h)
                .unwrap()
                .into_pyarray(py),
        )?;
        d.set_item(
            "w_k",
            ArrayD::from_shape_vec(IxDyn(&shape), pp.w_k)
                .unwrap()
                .into_pyarray(py),
        )?;
        d.set_item("theta_h", pp.theta_h)?;
        d.set_item("theta_k", pp.theta_k)?;
        Ok(d.into_any().unbind())
    }

    /// `w = a(x) dw / D(x)` for each velocity axis at the given states (`(n, 4)` array,
    /// SI): an `(n, 2)` array.
    fn peclet_along(&self, py: Python<'_>, states: PyReadonlyArrayDyn<f64>) -> PyResult<Py<PyAny>> {
        let a = states.as_array();
        if a.ndim() != 2 || a.shape()[1] != 4 {
            return Err(ConfigError::new_err(format!(
                "`states` must have shape (n, 4), got {:?}",
                a.shape()
            )));
        }
        let xs: Vec<[f64; 4]> = a.outer_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
        let w = fp_core::peclet::peclet_along(&self.problem, &xs);
        let flat: Vec<f64> = w.iter().flat_map(|v| v.iter().copied()).collect();
        Ok(ArrayD::from_shape_vec(IxDyn(&[xs.len(), 2]), flat)
            .unwrap()
            .into_pyarray(py)
            .into_any()
            .unbind())
    }

    /// The model's velocity drift and diffusion at the given states (`(n, 4)` array, SI):
    /// a dict with `accel` `(n, 2)` (rad/s²) and `diffusion` `(n, 3)` = `(D33, D34, D44)`
    /// (rad²/s³). The same functions the solver and the Monte Carlo use.
    fn evaluate(&self, py: Python<'_>, states: PyReadonlyArrayDyn<f64>) -> PyResult<Py<PyAny>> {
        let a = states.as_array();
        if a.ndim() != 2 || a.shape()[1] != 4 {
            return Err(ConfigError::new_err(format!(
                "`states` must have shape (n, 4), got {:?}",
                a.shape()
            )));
        }
        let n = a.shape()[0];
        let m = &self.problem.model;
        let mut acc = Vec::with_capacity(2 * n);
        let mut dif = Vec::with_capacity(3 * n);
        for r in a.outer_iter() {
            let x = [r[0], r[1], r[2], r[3]];
            acc.extend_from_slice(&m.accel(x));
            let d = m.diffusion(x);
            dif.extend_from_slice(&[d.d33, d.d34, d.d44]);
        }
        let d = PyDict::new(py);
        d.set_item(
            "accel",
            ArrayD::from_shape_vec(IxDyn(&[n, 2]), acc)
                .unwrap()
                .into_pyarray(py),
        )?;
        d.set_item(
            "diffusion",
            ArrayD::from_shape_vec(IxDyn(&[n, 3]), dif)
                .unwrap()
                .into_pyarray(py),
        )?;
        Ok(d.into_any().unbind())
    }

    /// Resolved parameters of a `two_link` config (preset plus overrides, SI): a dict
    /// `{"model": {...}, "torque_std": [sigma_h, sigma_k]}` whose `model` is a complete
    /// `[model]` table (`kind = "two_link"`, every value explicit).
    fn two_link_parameters(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let c = &self.problem.config;
        if c.model.kind != fp_core::config::ModelKind::TwoLink {
            return Err(ConfigError::new_err(format!(
                "`model.kind` = {:?}: two_link_parameters needs a \"two_link\" config",
                c.model.kind
            )));
        }
        let tl =
            fp_core::model::factory::two_link_parameters(&c.model).map_err(|e| to_py(e, None))?;
        let seg = |s: &fp_core::model::two_link::Segment| serde_json::json!({"mass": s.mass, "length": s.length, "com": s.com, "inertia": s.inertia});
        let torque = c
            .noise
            .torque_std
            .clone()
            .unwrap_or_else(|| tl.torque_std.to_vec());
        let v = serde_json::json!({
            "model": {
                "kind": "two_link",
                "gravity": tl.gravity,
                "thigh": seg(&tl.thigh),
                "shank": seg(&tl.shank),
                "hip": {"damping": tl.hip.damping, "stiffness": tl.hip.stiffness, "rest_angle": tl.hip.rest_angle},
                "knee": {
                    "valve": tl.knee.valve,
                    "flexion_damping": tl.knee.flexion_damping,
                    "extension_damping": tl.knee.extension_damping,
                    "blend_speed": tl.knee.blend_speed,
                },
            },
            "torque_std": torque,
        });
        json_to_py(py, &v)
    }
}

fn threads_or_default(threads: Option<usize>) -> PyResult<usize> {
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

fn json_to_py(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    let json = py.import("json")?;
    Ok(json
        .call_method1("loads", (serde_json::to_string(v).unwrap(),))?
        .unbind())
}

/// Run the `fpgait` command line with `argv` (including the program name) in this
/// process: the same code path as the Rust binary. Returns the exit code.
#[pyfunction]
fn run_cli(py: Python<'_>, argv: Vec<String>) -> u8 {
    py.detach(|| fp_cli::run_args(argv))
}

/// The limit-state verdict sentence the command prints
/// (`fp_core::problem::verdict_line`): `event` and `probability` already formatted.
#[pyfunction]
fn verdict_line(reached: bool, event: &str, probability: &str, threshold: f64) -> String {
    fp_core::problem::verdict_line(reached, event, probability, threshold)
}

/// The version of the Rust core.
#[pyfunction]
fn version() -> &'static str {
    fp_core::VERSION
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Problem_>()?;
    m.add_function(wrap_pyfunction!(run_cli, m)?)?;
    m.add_function(wrap_pyfunction!(version, m)?)?;
    m.add_function(wrap_pyfunction!(verdict_line, m)?)?;
    m.add("FpError", m.py().get_type::<FpErrorPy>())?;
    m.add("ConfigError", m.py().get_type::<ConfigError>())?;
    m.add("GridError", m.py().get_type::<GridError>())?;
    m.add("NumericalError", m.py().get_type::<NumericalError>())?;
    Ok(())
}
