//! The plant simulator: the digital twin of the galfenol stage (DESIGN §5), used in-process by the
//! experiments and, as its own process, behind the same sample/actuation contract as real hardware.
//!
//! The twin is pure simulation: no clock, no files, no IPC. Time advances one sample period per
//! `advance()` call.

pub mod twin;

pub use twin::{Measurement, StructuralMode, Twin, TwinError, TwinParams};
