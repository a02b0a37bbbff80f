//! The control law of a galfenol-actuated nanopositioning stage (DESIGN §3–§4): a Bouc-Wen
//! hysteresis observer (HOB) used as feedforward, a disturbance observer (DOB), and the baselines
//! they are compared against.
//!
//! This crate is pure math. It must never read files, spawn threads, read a clock, touch IPC or
//! allocate inside `step()`: time enters as a tick index, measurements as plain `f64`s. Everything
//! that discretizes a filter runs once, at construction.

pub mod coupling;
pub mod dob;
pub mod excitation;
pub mod feasibility;
pub mod filter;
pub mod hysteresis_observer;
pub mod law;
pub mod learning;
pub mod lookahead;
pub mod model;
pub mod pid;
pub mod power;
pub mod program;
pub mod reference;
pub mod tustin;

pub use coupling::{Coupling, CouplingError, MAX_AXES};
pub use law::{
    ControlLaw, ControlLawError, ControlLawParams, ControllerKind, DobParams, PidParams, QFilterKind, StepOutput, UnknownController,
};
pub use model::{AmplifierParams, BoucWenParams, MechanicsParams, NominalModel};
pub use reference::{MAX_SINES, Reference, ReferenceDerivatives, Shape, Sine, Sines};
