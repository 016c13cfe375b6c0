//! The one error type of `fp-core`.
//!
//! Programmer mistakes (mismatched buffer shapes) are `#[track_caller]` assertions;
//! everything a user can cause (a config value, a table file, a grid too large) is an
//! [`FpError`] that names what was wrong, the value seen, and what would be valid.

use thiserror::Error;

/// Everything that can go wrong in `fp-core` because of its input.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum FpError {
    /// A config value is out of range, of the wrong kind, or inconsistent with another.
    /// `key` is the dotted TOML path (`time.dt`), so drivers can point at its line.
    #[error("`{key}` = {value}: {expected}")]
    InvalidConfig {
        key: String,
        value: String,
        expected: String,
    },
    /// The config text is not valid TOML, or has an unknown key or a wrong type.
    /// `span` is the byte range in the source, when known.
    #[error("{message}")]
    ConfigSyntax {
        message: String,
        span: Option<std::ops::Range<usize>>,
    },
    /// The grid (plus the solver's workspace) would not fit in memory. Raised before any
    /// large allocation.
    #[error(
        "grid of {cells} cells needs about {} of memory but only {} is available; \
         use fewer cells per axis (each halving of one axis halves the memory)",
        human_bytes(*bytes),
        human_bytes(*available)
    )]
    GridTooLarge {
        cells: usize,
        bytes: u64,
        available: u64,
    },
    /// A user-supplied field (table file) has a NaN or infinite entry.
    #[error("table field `{field}` has a non-finite value {value} at index {index:?}")]
    NonFiniteCoefficient {
        field: String,
        index: Vec<usize>,
        value: f64,
    },
    /// A user-supplied diffusion table is not positive semi-definite somewhere.
    #[error("table field `{field}` is invalid at index {index:?}: {detail}")]
    NegativeDiffusion {
        field: String,
        index: Vec<usize>,
        detail: String,
    },
    /// A table file is missing, unreadable, or has the wrong shape.
    #[error("table file `{path}`: {detail}")]
    TableFile { path: String, detail: String },
    /// The run was stopped by its progress callback (Ctrl-C, a user's cancel).
    #[error("solve interrupted at t = {t} s after {steps} steps")]
    Interrupted { t: f64, steps: usize },
    /// The density stopped being finite (a bug or a wildly unstable user field).
    #[error("density became non-finite at step {step} (t = {t} s): {detail}")]
    NonFiniteDensity { step: usize, t: f64, detail: String },
    /// A Monte Carlo path met a non-finite drift (a wildly unstable user field).
    #[error("Monte Carlo path {path} met a non-finite drift at t = {t} s, state {state:?}")]
    NonFinitePath {
        path: usize,
        t: f64,
        state: [f64; 4],
    },
    /// The spectral analysis could not be carried out as asked.
    #[error("spectral analysis: {detail}")]
    Spectral { detail: String },
}

/// Result alias used throughout `fp-core`.
pub type Result<T, E = FpError> = std::result::Result<T, E>;

impl FpError {
    /// Shorthand for [`FpError::InvalidConfig`].
    pub fn config(key: &str, value: impl std::fmt::Display, expected: impl Into<String>) -> Self {
        FpError::InvalidConfig {
            key: key.to_string(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }
}

/// Bytes as a short human string (`1.5 GiB`).
pub fn human_bytes(b: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut x = b as f64;
    let mut u = 0;
    while x >= 1024.0 && u + 1 < units.len() {
        x /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{x:.1} {}", units[u])
    }
}
