//! `fpgait`, the command-line driver of `fp-core`.
//!
//! `main.rs` only dispatches here, so the Python wheel's console script can run exactly
//! the same code path. One module per subcommand: [`check`], [`solve`], [`mc`], [`spectrum`], [`converge`], [`risk`];
//! the clap tree also lists the subcommands of the Python package (`report`, `whiteness`,
//! `telemetry`, `train`, `identify`, `sweep`), which the wheel's console script runs itself.

pub mod args;
pub mod check;
pub mod control;
pub mod converge;
pub mod mc;
pub mod risk;
pub mod solve;
pub mod spectrum;

use std::ffi::OsString;
use std::process::ExitCode;

use clap::Parser;

use crate::args::{Cli, Command};

/// Parse `args` and run the subcommand; errors are printed to stderr.
pub fn main_with_args<I, T>(args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    ExitCode::from(run_args(args))
}

/// As [`main_with_args`], returning the exit status as a number (0 success, 1 error,
/// 2 usage error).
pub fn run_args<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let _ = miette::set_hook(Box::new(|_| {
        Box::new(miette::MietteHandlerOpts::new().wrap_lines(false).build())
    }));
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    let res = match cli.command {
        Command::Check { config, threads } => check::run(&config, threads),
        Command::Solve {
            config,
            out,
            threads,
            quiet,
            resume,
        } => solve::run(&config, &out, threads, quiet, resume),
        Command::Converge {
            config,
            cells,
            dt,
            scheme,
            json,
            threads,
        } => converge::run(&config, &cells, &dt, &scheme, json.as_deref(), threads),
        Command::Mc {
            config,
            paths,
            seed,
            scheme,
            substeps,
            no_crossing_correction,
            out,
            policy,
            threads,
            quiet,
        } => mc::run(
            &config,
            &out,
            &mc::McArgs {
                paths,
                seed,
                scheme,
                substeps,
                crossing: !no_crossing_correction,
                policy,
            },
            threads,
            quiet,
        ),
        Command::Control {
            config,
            out,
            cells,
            threads,
            quiet,
        } => control::run(&config, &out, cells.as_deref(), threads, quiet),
        Command::Spectrum {
            config,
            modes,
            out,
            route,
            generator,
            propagator_dt,
            krylov_span,
            shift,
            epsilon,
            threads,
            quiet,
        } => spectrum::run(
            &config,
            &out,
            modes,
            route.as_deref(),
            generator.as_deref(),
            propagator_dt,
            krylov_span,
            shift,
            epsilon,
            threads,
            quiet,
        ),
        Command::Risk {
            config,
            out,
            cells,
            hip,
            threads,
            quiet,
        } => risk::run(&config, &out, cells.as_deref(), &hip, threads, quiet),
        Command::Sweep(_) => python_only("sweep"),
        Command::Report(_) => python_only("report"),
        Command::Whiteness(_) => python_only("whiteness"),
        Command::Telemetry(_) => python_only("telemetry"),
        Command::Train(_) => python_only("train"),
        Command::Identify(_) => python_only("identify"),
    };
    match res {
        Ok(()) => 0,
        Err(report) => {
            eprintln!("{report:?}");
            match report.downcast_ref::<solve::Stopped>() {
                Some(s) => (128 + s.signal) as u8,
                None => 1,
            }
        }
    }
}

/// A subcommand of the Python package run from the cargo binary: say where it lives.
fn python_only(name: &str) -> miette::Result<()> {
    Err(miette::miette!(
        "`fpgait {name}` is part of the Python package: pip install 'fpgait[all]' and run the wheel's `fpgait {name}`"
    ))
}

/// Set up the global rayon pool (`--threads`), defaulting to all cores.
pub fn init_threads(threads: Option<usize>) -> miette::Result<usize> {
    if let Some(n) = threads {
        if n == 0 {
            return Err(miette::miette!(
                "`--threads` = 0: expected a thread count >= 1"
            ));
        }
        // A second initialisation (in-process callers) keeps the existing pool.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
    Ok(rayon::current_num_threads())
}
