//! Error types shared by the crates.
//!
//! Bad input (exit code 2) names the key, the value and the reason; a numerical
//! failure (exit code 3) names the step, the entity, the quantity and the likely
//! cause with the setting to change.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A value in a scene (or on the command line) that cannot be accepted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InputError {
    /// Dotted path of the offending key, e.g. `particles.radius`.
    pub key: String,
    /// The value as the user wrote it (or as it was resolved).
    pub value: String,
    /// Why it is rejected, with the limit that applies.
    pub reason: String,
}

impl InputError {
    pub fn new(
        key: impl Into<String>,
        value: impl fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "invalid value for `{}` = {}: {}",
            self.key, self.value, self.reason
        )
    }
}

impl std::error::Error for InputError {}

/// A run that became numerically invalid. Serialised into `summary.json` as the
/// failure record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NumericalFailure {
    /// Step (or iteration) at which the failure was detected.
    pub step: u64,
    /// Simulated time at detection [s] (NaN where not meaningful).
    pub time: f64,
    /// The entity, e.g. `tracer 1234` or `particle 17`.
    pub entity: String,
    /// The quantity that failed, e.g. `normalised acceleration A = NaN`.
    pub quantity: String,
    /// The likely cause and the setting to change.
    pub cause: String,
}

impl fmt::Display for NumericalFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "numerical failure at step {} (t = {:.6e} s): {}: {}; likely cause: {}",
            self.step, self.time, self.entity, self.quantity, self.cause
        )
    }
}

impl std::error::Error for NumericalFailure {}

/// Exit codes of the `ductmix` command.
pub mod exit {
    /// Success.
    pub const OK: i32 = 0;
    /// Bad input: the scene, an option or a file.
    pub const BAD_INPUT: i32 = 2;
    /// Numerical failure detected during the run.
    pub const NUMERICAL: i32 = 3;
}
