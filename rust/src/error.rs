//! The one error type of the core: which argument was wrong, what was expected, what came.

use std::fmt;

/// An invalid argument. The binding turns it into a Python `ValueError` with the same text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CoreError {
    /// The argument (or argument path, e.g. `heatmaps.shape`) that was wrong.
    pub argument: String,
    /// What was expected and what came instead.
    pub message: String,
}

impl CoreError {
    pub fn new(argument: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            argument: argument.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.argument, self.message)
    }
}

impl std::error::Error for CoreError {}

pub type Result<T> = std::result::Result<T, CoreError>;

/// Fails with a message naming `argument` unless every value is finite.
pub fn ensure_finite(argument: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(CoreError::new(
            argument,
            format!("expected finite values, got {} at index {i}", values[i]),
        )),
    }
}
