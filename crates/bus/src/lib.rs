//! The bus of the galfenol stack: every message layout and every service name, defined once, shared
//! by the daemon, the I/O process (plant simulator or hardware) and the clients.
//!
//! Messages are `#[repr(C)]`, `ZeroCopySend`, fixed-size, with an explicit type name and a protocol
//! version; field names carry units. Service names live under an instance prefix so that several
//! deployments (and parallel tests) never meet. This crate knows nothing of control or timing.

pub mod histogram;
pub mod messages;
pub mod names;
pub mod params;
pub mod ports;
pub mod telemetry;

pub use messages::{Actuation, ActuationFlags, HardwareWatchdog, MAX_PREDICTED, PROTOCOL_VERSION, SampleFlags, SensorSample};
pub use names::{InstanceError, ServiceNames};
pub use ports::{BusError, ControllerPorts, IoServices, Ipc, TelemetryServices};
