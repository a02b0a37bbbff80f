//! The digital twin of the galfenol stage (DESIGN §5), used in-process by the experiments and by
//! the plant-simulator process (`galfenol-plant-sim`) behind the same contract as real hardware.
//!
//! The twin is pure simulation: no clock, no files, no IPC. Time advances one sample period per
//! `advance()` call. A stage with several axes is a [`CoupledTwin`] of one twin per axis (DESIGN §12).

pub mod coupled;
pub mod twin;

pub use coupled::{CoupledTwin, CoupledTwinError};
pub use twin::{Measurement, PeriodRecord, RECORD_OUTPUTS, StructuralMode, Switch, Twin, TwinError, TwinParams};
