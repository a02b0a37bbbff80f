//! Identifying a galfenol stage from its running system (DESIGN §10): an excitation program played
//! through the real command path, a non-parametric frequency response with its noise and
//! distortion levels, and the parametric fits (amplifier from u → I; Bouc-Wen and mechanics by
//! output error) that give a `[model]` a user can apply.
//!
//! Pure computation on recorded samples: this crate never opens a port or reads a clock. Writing
//! the model file and the report is the caller's (`galfenol identify`).

pub mod amplifier;
pub mod closed_loop;
pub mod frf;
pub mod identify;
pub mod model_file;
pub mod program;
pub mod record;
pub mod stage;

/// A fitted value with its 95 % interval half-width (value ± half_width_95).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub half_width_95: f64,
}

impl Estimate {
    /// From a value and its variance.
    pub fn new(value: f64, variance: f64) -> Self {
        Self { value, half_width_95: 1.96 * variance.max(0.0).sqrt() }
    }
}
