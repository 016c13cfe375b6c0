//! Command-line arguments (clap derive; the doc comments are the help text).

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// fpgait: how the swing leg behaves under noise, and how likely it is to leave its
/// safe range. Solves the 4D Fokker–Planck equation of the stochastic two-link leg.
#[derive(Debug, Parser)]
#[command(name = "fpgait", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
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
    },
}
