//! The I/O side of the galfenol I/O contract (docs/io-contract.md), for the plant
//! simulator and for a lab's own hardware I/O process alike.
//!
//! - [`device`]: the small trait a device implements (sample at an instant, apply a command at
//!   an instant, apply the safe state);
//! - [`contract`]: every rule of the contract as one pure state machine, the hard command
//!   ceiling among them;
//! - [`serve`]: the loop over the bus that drives the two;
//! - [`notify`]: systemd's READY, watchdog and status from a helper thread, fed by the loop.
//!
//! A hardware I/O process is a [`Device`] implementation and one call to [`serve()`] (see
//! `examples/loopback_io.rs`). This crate decides no control and knows nothing of the twin.

pub mod contract;
pub mod device;
pub mod notify;
pub mod serve;

pub use contract::{Break, CeilingError, CommandCeiling, Contract, ContractError, Summary, Timing};
pub use device::{Device, DeviceError, HardwareWatchdog, Reading, RunClock};
pub use notify::{Health, Supervisor};
pub use serve::{ServeError, ServeOptions, serve};
