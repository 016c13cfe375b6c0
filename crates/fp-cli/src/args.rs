//! Command-line arguments (clap derive; the doc comments are the help text).

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// fpgait: how the swing leg behaves under noise, and how likely it is to leave its
/// safe range. Solves the 4D Fokker–Planck equation of the stochastic two-link leg.
#[derive(Debug, Parser)]
#[command(name = "fpgait", version, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The arguments of a subcommand implemented in the Python package, passed on untouched.
#[derive(Debug, clap::Args)]
pub struct PythonArgs {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub args: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Validate a config; print cells, memory, Courant and sub-step counts, Péclet range.
    Check {
        /// The TOML config.
        config: PathBuf,
        /// Threads the solve would use (affects the memory estimate).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
    },
    /// Solve the Fokker–Planck equation; write DIR/solution.zarr and DIR/summary.json.
    Solve {
        /// The TOML config.
        config: PathBuf,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: all cores). Results are bitwise the same for any N.
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
        /// No progress bar or report on stderr; errors are still printed.
        #[arg(long)]
        quiet: bool,
        /// Go on from the checkpoint in DIR (written by `output.checkpoint_every` or by a
        /// stop on SIGINT/SIGTERM) to the result of a run that never stopped.
        #[arg(long)]
        resume: bool,
    },
    /// Convergence study: solve CONFIG at a ladder of cells per axis and time steps for
    /// each scheme; print errors of the final mean and covariance against the exact
    /// Gaussian (linear model) or the finest run, and the observed orders.
    Converge {
        /// The TOML config (its grid.n and time.dt are replaced by the ladder).
        config: PathBuf,
        /// Cells per axis, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "16,24,32")]
        cells: Vec<usize>,
        /// Time steps (s), comma separated; default the config's dt.
        #[arg(long, value_delimiter = ',')]
        dt: Vec<f64>,
        /// Schemes, comma separated (`paper`, `high_order`).
        #[arg(long, value_delimiter = ',', default_value = "paper,high_order")]
        scheme: Vec<String>,
        /// Also write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
    },
    /// Monte Carlo of the same SDE (weak order-2 scheme, step chosen automatically by its
    /// bias estimate); write DIR/mc.zarr and DIR/summary.json.
    Mc {
        /// The TOML config.
        config: PathBuf,
        /// Number of sample paths.
        #[arg(long, default_value_t = 20000)]
        paths: usize,
        /// Seed of the counter-based random streams (same seed, same paths on any N).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Time-stepping scheme: `weak2` (Platen's weak order-2 scheme) or `em`
        /// (Euler–Maruyama, weak order 1).
        #[arg(long, default_value = "weak2")]
        scheme: String,
        /// Fixed Monte Carlo steps per solver step (step = time.dt / substeps). Without it
        /// the step is halved until the time-step bias of every reported probability is
        /// below a third of its standard error.
        #[arg(long)]
        substeps: Option<usize>,
        /// Turn off the exit-time correction between steps (window crossings and knee
        /// maxima inside a step).
        #[arg(long)]
        no_crossing_correction: bool,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Simulate the closed loop: the valve follows the policy in this output directory
        /// of `fpgait control`.
        #[arg(long)]
        policy: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
        /// No report on stderr; errors are still printed.
        #[arg(long)]
        quiet: bool,
    },
    /// Spectral analysis of the discrete Kolmogorov operator: stationary measure, leading
    /// eigenpairs, Weyl-law fit, mode budget; writes DIR/spectrum.json and DIR/modes.zarr.
    Spectrum {
        /// The TOML config.
        config: PathBuf,
        /// Number of eigenpairs (nearest the shift).
        #[arg(long, default_value_t = fp_core::spectral::DEFAULT_MODES)]
        modes: usize,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// `lu` (sparse LU, shift-invert), `propagator` (matrix-free), or `auto`.
        #[arg(long)]
        route: Option<String>,
        /// Assembled generator: `upwind` (monotone, first order along the angles; default)
        /// or `second_order` (for grids that resolve the density; not monotone).
        #[arg(long)]
        generator: Option<String>,
        /// Step of the propagator route (s; default the config's `time.dt`), whose
        /// eigenvalues are reported; its Lie splitting error is of order `dt`. Krylov–Schur
        /// applies the propagator about 0.1 s at a time whatever the step.
        #[arg(long)]
        propagator_dt: Option<f64>,
        /// Time one Krylov–Schur application of the propagator route spans (s; default
        /// 0.1): it applies `round(span / dt)` propagator steps at a time. Equal-decay
        /// eigenvalues whose frequencies differ by a multiple of `2 pi / span` cannot be
        /// told apart; a span of one step (`--krylov-span` equal to the step) avoids it, at
        /// more Arnoldi steps.
        #[arg(long)]
        krylov_span: Option<f64>,
        /// Shift sigma of the shift-invert (1/s).
        #[arg(long, default_value_t = fp_core::spectral::DEFAULT_SHIFT)]
        shift: f64,
        /// Accuracy of the mode budget.
        #[arg(long, default_value_t = fp_core::spectral::DEFAULT_EPSILON)]
        epsilon: f64,
        /// Worker threads (default: all cores).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
        /// No report on stderr.
        #[arg(long)]
        quiet: bool,
    },
    /// Backward Kolmogorov risk of every initial state: P(max knee outside the limit
    /// state's band before t_end | state at t = 0); writes DIR/risk.zarr and DIR/risk.json.
    Risk {
        /// The TOML config (needs `[analysis.limit_state]`).
        config: PathBuf,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Cells per axis of the risk grid over the config's domain, four comma-separated
        /// counts (default: the config's grid.n).
        #[arg(long, value_delimiter = ',')]
        cells: Option<Vec<usize>>,
        /// A hip state `THETA_H,OMEGA_H` (rad, rad/s) of a toe-off map; repeat for several
        /// (default: the initial mean's).
        #[arg(long, allow_hyphen_values = true)]
        hip: Vec<String>,
        /// Worker threads (default: all cores).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
        /// No report on stderr.
        #[arg(long)]
        quiet: bool,
    },
    /// Risk-optimal valve: feedback u(t, x) or a schedule u(t) minimizing P(limit state)
    /// by dynamic programming; writes DIR/policy.zarr and DIR/control.json.
    Control {
        /// The TOML config (needs `[analysis.limit_state]`; `[control]` optional).
        config: PathBuf,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Cells per axis of the control grid over the config's domain, four
        /// comma-separated counts (default: the config's grid.n).
        #[arg(long, value_delimiter = ',')]
        cells: Option<Vec<usize>>,
        /// Worker threads (default: all cores).
        #[arg(long, env = "FPGAIT_NUM_THREADS")]
        threads: Option<usize>,
        /// No report on stderr.
        #[arg(long)]
        quiet: bool,
    },
    /// Valve (or any config key) sweeps on Dask: risk map and recommended setting (Python wheel).
    Sweep(PythonArgs),
    /// Figures of a solve, a Monte Carlo run or a spectrum (Python wheel).
    Report(PythonArgs),
    /// Whiteness tests of residuals: Ljung–Box, periodogram, tau_c (Python wheel).
    Whiteness(PythonArgs),
    /// Telemetry: `check` a recording, `synth` synthetic strides (Python wheel).
    Telemetry(PythonArgs),
    /// Train the Neural SDE on telemetry; write the model and a solve config (Python wheel).
    Train(PythonArgs),
    /// Kernel-regression identification of the 1-DOF hip (Python wheel).
    Identify(PythonArgs),
}
