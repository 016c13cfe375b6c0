//! The Python exception hierarchy of the core and the mapping of core errors onto it,
//! with the CLI's messages.

use std::path::Path;

use fp_core::FpError;
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyKeyboardInterrupt};
use pyo3::prelude::*;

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
pub(crate) fn to_py(err: FpError, source: Option<(&Path, &str)>) -> PyErr {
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
