//! The contract between configuration sections and the loader.
//!
//! Each crate owns the serde struct of its own section (`[lidar]` belongs to the simulator,
//! `[fusion]` to the fusion crate, …) and implements [`Validate`] for it. The runtime's loader
//! parses the whole file with `deny_unknown_fields`, calls `validate` on every section, and turns
//! a [`FieldError`]'s dotted path into the file, line and column of that key.

/// A value that parsed but is not acceptable, named by its dotted path (`lidar.channels`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}: {message}")]
pub struct FieldError {
    /// Dotted path from the file's root, e.g. `lidar.channels` or `vehicles[2].spawn`.
    pub path: String,
    pub message: String,
}

impl FieldError {
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Semantic checks on a parsed section. `section` is the section's own path (`"lidar"`), so
/// errors can name the full path of the offending field.
pub trait Validate {
    fn validate(&self, section: &str) -> Result<(), FieldError>;
}

/// `lo <= v <= hi`, else an error naming `section.field` and the accepted range.
pub fn check_range<T: PartialOrd + std::fmt::Display + Copy>(
    section: &str,
    field: &str,
    v: T,
    lo: T,
    hi: T,
) -> Result<(), FieldError> {
    // `!(a && b)` rather than `<`/`>` so NaN is rejected too.
    if !(v >= lo && v <= hi) {
        return Err(FieldError::new(
            join(section, field),
            format!("{v} is out of range (expected {lo} ..= {hi})"),
        ));
    }
    Ok(())
}

/// A field bounded by another field of the same section: `v` must not lie below the value
/// `bound` of `other` (`above = false`) or above it (`above = true`). The message names
/// `other` in full, so that an error raised by a `--set` of either field is put on it.
pub fn check_against<T: PartialOrd + std::fmt::Display + Copy>(
    section: &str,
    field: &str,
    v: T,
    other: &str,
    bound: T,
    above: bool,
) -> Result<(), FieldError> {
    // Written so that NaN is refused too.
    let ok = if above { v <= bound } else { v >= bound };
    if !ok {
        let side = if above { "above" } else { "below" };
        return Err(FieldError::new(
            join(section, field),
            format!("{v} is {side} `{}` = {bound}", join(section, other)),
        ));
    }
    Ok(())
}

/// `v > 0` (and finite for floats), else an error naming `section.field`.
pub fn check_positive(section: &str, field: &str, v: f64) -> Result<(), FieldError> {
    if !(v > 0.0 && v.is_finite()) {
        return Err(FieldError::new(
            join(section, field),
            format!("{v} must be a positive number"),
        ));
    }
    Ok(())
}

pub fn join(section: &str, field: &str) -> String {
    if section.is_empty() {
        field.to_string()
    } else {
        format!("{section}.{field}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_checks_name_the_field() {
        assert!(check_range("lidar", "channels", 64, 1, 256).is_ok());
        let e = check_range("lidar", "channels", 0, 1, 256).unwrap_err();
        assert_eq!(e.path, "lidar.channels");
        assert!(check_positive("scenario", "rate_hz", f64::NAN).is_err());
        assert!(check_positive("scenario", "rate_hz", -20.0).is_err());
    }
}
