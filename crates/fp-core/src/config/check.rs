//! Value checks shared by the problem build and the model factory: each returns the
//! value or an error naming the key, the value and what would be valid.

use crate::error::{FpError, Result};

pub(crate) fn finite(key: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(FpError::config(key, v, "a finite number"))
    }
}
pub(crate) fn positive(key: &str, v: f64, unit: &str) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(FpError::config(
            key,
            v,
            format!("a finite number > 0 ({unit})"),
        ))
    }
}
pub(crate) fn non_negative(key: &str, v: f64, unit: &str) -> Result<f64> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(FpError::config(
            key,
            v,
            format!("a finite number >= 0 ({unit})"),
        ))
    }
}
pub(crate) fn fmt_vec(v: &[f64]) -> String {
    format!("{v:?}")
}
