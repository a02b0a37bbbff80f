//! The digital twin of the galfenol stage (DESIGN §5), used in-process by the experiments and by
//! the plant-simulator process (`galfenol-plant-sim`) behind the same contract as real hardware.
//!
//! The twin is pure simulation: no clock, no files, no IPC. Time advances one sample period per
//! `advance()` call.

pub mod twin;

pub use twin::{Measurement, PeriodRecord, RECORD_OUTPUTS, StructuralMode, Switch, Twin, TwinError, TwinParams};
