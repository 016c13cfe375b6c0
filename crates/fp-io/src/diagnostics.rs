//! Turning [`FpError`]s into messages that point at the config line (miette).

use std::path::Path;

use fp_core::config::span::{key_at, line_col, locate_key};
use fp_core::FpError;
use miette::{Diagnostic, NamedSource, SourceSpan};
use thiserror::Error;

/// A config problem with its place in the source.
#[derive(Debug, Error, Diagnostic)]
#[error("{message}")]
#[diagnostic(code(fpgait::config))]
pub struct ConfigDiagnostic {
    message: String,
    #[source_code]
    src: NamedSource<String>,
    #[label("{label}")]
    span: Option<SourceSpan>,
    label: String,
    #[help]
    help: Option<String>,
}

/// Build the diagnostic for an error raised while reading `path` (source `src`).
pub fn config_diagnostic(path: &Path, src: &str, err: &FpError) -> miette::Report {
    let shown = path.display().to_string();
    let (message, span, label, help) = match err {
        FpError::ConfigSyntax { message, span } => {
            let msg = message
                .trim()
                .replace("expected f64", "expected a number")
                .replace("expected usize", "expected a whole number >= 0")
                .replace("expected a sequence", "expected an array [..]");
            let key = span.clone().and_then(|s| key_at(src, s.start));
            let msg = match key {
                Some(k) if !msg.contains("unknown field") => format!("`{k}`: {msg}"),
                _ => msg,
            };
            let loc = span.clone().map(|s| line_col(src, s.start));
            let at = loc
                .map(|(l, c)| format!(" at line {l}, column {c}"))
                .unwrap_or_default();
            let help = if msg.contains("unknown field") {
                Some(
                    "remove the key or fix its spelling; the valid keys are listed above"
                        .to_string(),
                )
            } else {
                None
            };
            (
                format!("invalid config {shown}{at}: {msg}"),
                span.clone(),
                "here".to_string(),
                help,
            )
        }
        FpError::InvalidConfig {
            key,
            value,
            expected,
        } => {
            let span = locate_key(src, key);
            let at = span
                .clone()
                .map(|s| {
                    let (l, c) = line_col(src, s.start);
                    format!(" at line {l}, column {c}")
                })
                .unwrap_or_default();
            (
                format!("invalid config {shown}{at}: `{key}` = {value}"),
                span,
                format!("expected {expected}"),
                Some(format!("`{key}` must be {expected}")),
            )
        }
        other => (format!("{shown}: {other}"), None, String::new(), None),
    };
    miette::Report::new(ConfigDiagnostic {
        message,
        src: NamedSource::new(shown, src.to_string()),
        span: span.map(|s| SourceSpan::new(s.start.into(), s.end - s.start)),
        label,
        help,
    })
}
