//! `fpgait._core`: thin PyO3 wrappers over `fp-core` and `fp-io` (and the `fpgait` command
//! tree, for the wheel's console script). Nothing numerical lives here; the Python
//! package `fpgait` (python/fpgait) builds the public API (xarray datasets, progress
//! meters) on top. The `Problem` class is declared here with one line per method; each
//! method's work is in the module of its result (`solve`, `mc`, `spectrum`, `fields`).

use std::path::{Path, PathBuf};

use fp_core::config::Config;
use fp_core::problem::Problem;
use fp_core::FpError;
use numpy::ndarray::ArrayD;
use numpy::PyReadonlyArrayDyn;
use pyo3::prelude::*;
use pyo3::types::PyDict;

mod control;
mod errors;
mod fields;
mod mc;
mod risk;
mod solve;
mod spectrum;
mod util;

use errors::{to_py, ConfigError, FpErrorPy, GridError, NumericalError};
use util::{json_to_py, threads_or_default};

/// A validated problem: grid, model, initial condition, time stepping.
#[pyclass(name = "Problem", module = "fpgait._core", frozen)]
struct Problem_ {
    problem: Problem,
    source: String,
    /// The directory relative model files resolve against (the valve models of the
    /// control are rebuilt from the config).
    base: PathBuf,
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
    Ok(Problem_ {
        problem,
        source,
        base: base.to_path_buf(),
    })
}

/// A config from the JSON text of a Python dict. Errors name the dotted key path of the
/// bad value (`grid.n`), not a position in the JSON text the user never saw.
fn config_from_json(text: &str) -> PyResult<Config> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let msg = e.inner().to_string();
        // serde_json appends " at line L column C" (of the internal JSON text).
        let msg = match msg.rsplit_once(" at line ") {
            Some((m, _)) => m.to_string(),
            None => msg,
        };
        let path = e.path().to_string();
        ConfigError::new_err(if path == "." || path.is_empty() {
            format!("invalid config: {msg} (at the top level)")
        } else {
            format!("invalid config: `{path}`: {msg}")
        })
    })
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
        let config = config_from_json(&text)?;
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
        solve::solve(self, py, threads, progress, out, full_density)
    }

    /// Monte Carlo of the same SDE with `paths` paths from `seed` (bitwise the same on any
    /// thread count): `scheme` "weak2" or "em", `substeps` fixed steps per solver step or
    /// `None` for the automatic step control, `crossing` the exit-time correction. Returns
    /// a dict with `data` (histogram densities on the FP grid, stacked over time, and
    /// per-path functionals), `coords`, `summary` (JSON text). With `out`, writes
    /// `mc.zarr` and `summary.json` there as `fpgait mc` does. The GIL is released while
    /// the paths run.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (paths, seed=0, threads=None, out=None, substeps=None, policy=None, scheme="weak2", crossing=true))]
    fn monte_carlo(
        &self,
        py: Python<'_>,
        paths: usize,
        seed: u64,
        threads: Option<usize>,
        out: Option<PathBuf>,
        substeps: Option<usize>,
        policy: Option<PathBuf>,
        scheme: &str,
        crossing: bool,
    ) -> PyResult<Py<PyAny>> {
        let opts = mc::Stepping {
            scheme,
            substeps,
            crossing,
        };
        mc::monte_carlo(self, py, paths, seed, threads, out, &opts, policy)
    }

    /// Spectral analysis of the discrete Kolmogorov operator (`fpgait spectrum`): returns
    /// the `spectrum.json` report as JSON text; with `out`, writes `spectrum.json` and
    /// `modes.zarr` there. `route`: `None`/"auto", "lu" or "propagator"; `generator`:
    /// `None`/"upwind" or "second_order"; `propagator_dt`: the propagator route's step
    /// (default the config's); `krylov_span`: the time one Krylov–Schur application of the
    /// propagator route spans (default 0.1 s). GIL released.
    #[pyo3(signature = (modes=fp_core::spectral::DEFAULT_MODES, route=None, generator=None, propagator_dt=None, krylov_span=None, shift=fp_core::spectral::DEFAULT_SHIFT, epsilon=fp_core::spectral::DEFAULT_EPSILON, threads=None, out=None))]
    #[allow(clippy::too_many_arguments)]
    fn spectrum(
        &self,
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
        spectrum::spectrum(
            self,
            py,
            modes,
            route,
            generator,
            propagator_dt,
            krylov_span,
            shift,
            epsilon,
            threads,
            out,
        )
    }

    /// Backward Kolmogorov risk map (`fpgait risk`): writes `risk.zarr` and `risk.json`
    /// into `out` and returns the report as JSON text. `cells`: cells per axis of the
    /// risk grid over the config's domain (default the config's `grid.n`); `hips`: the
    /// `(theta_h, omega_h)` of the toe-off maps (default the initial mean's). GIL released.
    #[pyo3(signature = (out, cells=None, hips=Vec::new(), threads=None))]
    fn risk(
        &self,
        py: Python<'_>,
        out: PathBuf,
        cells: Option<[usize; 4]>,
        hips: Vec<[f64; 2]>,
        threads: Option<usize>,
    ) -> PyResult<String> {
        risk::risk(self, py, out, cells, hips, threads)
    }

    /// Risk-optimal valve control (`fpgait control`): writes `policy.zarr` and
    /// `control.json` into `out` and returns the report as JSON text. `cells`: cells per
    /// axis of the control grid over the config's domain. GIL released; `progress(fraction)`
    /// is called after every backward step of a feedback valve's solve (the last with
    /// 1.0), and once with 1.0 at the end of a schedule's.
    #[pyo3(signature = (out, cells=None, threads=None, progress=None))]
    fn control(
        &self,
        py: Python<'_>,
        out: PathBuf,
        cells: Option<[usize; 4]>,
        threads: Option<usize>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<String> {
        control::control(self, py, out, cells, threads, progress)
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
        fields::kernel_regression(self, py, states, accel, bandwidth, n0)
    }

    /// Local Péclet numbers `w = b dw / D` on the velocity plane at the angle cell that
    /// contains `(theta_h, theta_k)` (rad): a dict with `w_h`, `w_k` (arrays over
    /// `(omega_h, omega_k)` cell centres), and the cell's angles.
    fn peclet_plane(&self, py: Python<'_>, theta_h: f64, theta_k: f64) -> PyResult<Py<PyAny>> {
        fields::peclet_plane(self, py, theta_h, theta_k)
    }

    /// `w = a(x) dw / D(x)` for each velocity axis at the given states (`(n, 4)` array,
    /// SI): an `(n, 2)` array.
    fn peclet_along(&self, py: Python<'_>, states: PyReadonlyArrayDyn<f64>) -> PyResult<Py<PyAny>> {
        fields::peclet_along(self, py, states)
    }

    /// The model's velocity drift and diffusion at the given states (`(n, 4)` array, SI):
    /// a dict with `accel` `(n, 2)` (rad/s²) and `diffusion` `(n, 3)` = `(D33, D34, D44)`
    /// (rad²/s³). The same functions the solver and the Monte Carlo use.
    fn evaluate(&self, py: Python<'_>, states: PyReadonlyArrayDyn<f64>) -> PyResult<Py<PyAny>> {
        fields::evaluate(self, py, states)
    }

    /// Resolved parameters of a `two_link` config (preset plus overrides, SI): a dict
    /// `{"model": {...}, "torque_std": [sigma_h, sigma_k]}` whose `model` is a complete
    /// `[model]` table (`kind = "two_link"`, every value explicit).
    fn two_link_parameters(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        fields::two_link_parameters(self, py)
    }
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
