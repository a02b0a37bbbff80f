//! The galfenol I/O contract (docs/io-contract.md): its I/O side, for the plant simulator and
//! for a lab's own hardware I/O process alike, and io-check, which plays the daemon's side
//! against a running I/O process and judges every rule.
//!
//! - [`device`]: the small trait a device implements (sample at an instant, apply a command at
//!   an instant, apply the safe state);
//! - [`rules`]: the contract's rules as one list (number, title, `--break` name), shared by the
//!   state machine's deliberate violations and io-check's table;
//! - [`contract`]: every rule of the contract as one pure state machine, the hard command
//!   ceiling among them;
//! - [`serve`]: the loop over the bus that drives the two;
//! - [`notify`]: systemd's READY, watchdog and status from a helper thread, fed by the loop;
//! - [`check`]: io-check (`galfenol io-check`): a scripted session against a running I/O
//!   process and one verdict per rule.
//!
//! A hardware I/O process is a [`Device`] implementation and one call to [`serve()`] (see
//! `examples/loopback-io/`). This crate decides no control, knows nothing of the twin, and
//! never starts or stops another process.

pub mod check;
pub mod contract;
pub mod device;
pub mod notify;
pub mod rules;
pub mod serve;

pub use contract::{CeilingError, CommandCeiling, Contract, ContractError, Summary, Timing};
pub use device::{Device, DeviceError, HardwareWatchdog, Reading, RunClock};
pub use notify::{Health, Supervisor};
pub use rules::Rule;
pub use serve::{ServeError, ServeOptions, serve};
