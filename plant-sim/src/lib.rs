//! The plant simulator process: the digital twin behind the I/O contract
//! (docs/io-contract.md), exactly as a hardware I/O process would sit behind it: the twin is a device of
//! the `galfenol-io` crate, which keeps the contract's rules and timing.
//!
//! In real time it samples on the daemon's release grid whatever the daemon does, and a command
//! acts from its arrival (a late one costs tracking, as on hardware); in lockstep it answers each
//! actuation k with sample k+1 in simulated time. It never decides control and never blocks the
//! daemon.

pub mod device;
pub mod inject;
pub mod serve;
pub mod startup;

pub use device::TwinDevice;
pub use serve::{ServeOptions, ServeSummary, serve};
