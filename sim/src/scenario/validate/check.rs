//! [`Check`]: the range checks every table's validation uses, each error naming the file, the
//! field path, the offending value and what was expected.

use std::fmt;

use crate::scenario::config::Range;
use crate::scenario::error::ConfigError;

/// The file being validated, to name it in every error.
pub(crate) struct Check<'a> {
    pub origin: &'a str,
}

impl Check<'_> {
    pub fn err(
        &self,
        field: impl Into<String>,
        value: impl fmt::Display,
        expected: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            origin: self.origin.to_string(),
            field: field.into(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }
    pub fn finite(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, v, "a finite number"))
        }
    }
    pub fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, v, "a finite number > 0"))
        }
    }
    pub fn within(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(field, v, format!("a number in [{lo}, {hi}]")))
        }
    }
    pub fn range(&self, field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<Range, ConfigError> {
        let shown = format!("[{}, {}]", r[0], r[1]);
        if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo && r[1] <= hi) {
            return Err(self.err(
                field,
                shown,
                format!("[lo, hi] with {lo} <= lo <= hi <= {hi}"),
            ));
        }
        Ok(Range { lo: r[0], hi: r[1] })
    }
}
