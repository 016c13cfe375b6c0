//! Reading a config file into a validated problem.

use std::path::{Path, PathBuf};

use fp_core::config::Config;
use fp_core::problem::Problem;

use crate::diagnostics::config_diagnostic;

/// A config read from disk, with its source kept for error messages and store attributes.
pub struct LoadedConfig {
    pub path: PathBuf,
    pub source: String,
    pub config: Config,
    pub problem: Problem,
}

/// Read, parse, validate and build a config; any error points at its line.
pub fn load_config(path: &Path) -> miette::Result<LoadedConfig> {
    let source = std::fs::read_to_string(path)
        .map_err(|e| miette::miette!("cannot read config `{}`: {e}", path.display()))?;
    let config =
        Config::from_toml_str(&source).map_err(|e| config_diagnostic(path, &source, &e))?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let problem = config
        .build(&base)
        .map_err(|e| config_diagnostic(path, &source, &e))?;
    Ok(LoadedConfig {
        path: path.to_path_buf(),
        source,
        config,
        problem,
    })
}
