//! The real-time daemon: runs the control law at a fixed rate against an I/O process over the bus,
//! and hands every tick to a non-real-time telemetry thread.
//!
//! The loop thread ([`control_loop`]) never allocates (beyond the one allocation iceoryx2 makes per
//! loan), never blocks on a client, takes no lock another thread holds and does no I/O beyond its
//! bus ports. Everything else (set-up, reports, files) happens elsewhere.

pub mod clear_request;
pub mod control_loop;
pub mod fault_log;
pub mod fault_state;
pub mod feed;
pub mod helpers;
pub mod intake;
pub mod io;
pub mod io_watch;
pub mod law_slot;
pub mod learning_helper;
pub mod live;
pub mod lookahead_helper;
pub mod parameter_file;
pub mod record;
pub mod report;
pub mod schedule;
pub mod service;
pub mod setup;
pub mod shared;
pub mod supervisor;
pub mod telemetry;
pub mod tuning;

pub use service::{Daemon, DaemonError, Options, Outcome};
