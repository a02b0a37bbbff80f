//! io-check (`galfenol io-check`): plays the daemon's side of the I/O contract
//! (docs/io-contract.md) against a running I/O process, the simulator or a lab's hardware I/O
//! process, and judges every rule of the contract from what came back.
//!
//! - [`plan`]: the scripted session (what is sent at each tick; pure);
//! - [`driver`]: the bus, the release grid and the record (the only module that does I/O);
//! - [`session`]: the record, plain data;
//! - [`evaluate`]: the rows, one per [`Rule`], pass or fail with evidence (pure, tested on
//!   synthetic sessions);
//! - [`watchdog`]: what the process declares its output does if it stops (reported, warned
//!   about for hardware without one; never a verdict).
//!
//! This module never decides control and never starts or stops another process.

pub mod driver;
pub mod evaluate;
pub mod plan;
pub mod session;
#[cfg(test)]
mod synthetic;
pub mod watchdog;

pub use crate::rules::Rule;
pub use driver::{DriverError, DriverOptions};
pub use evaluate::{Report, Row, Verdict, evaluate};
pub use plan::{Plan, RunIds};
pub use session::{Purpose, Received, Sent, Session, Stage};

use galfenol_bus::ServiceNames;
use std::sync::atomic::AtomicBool;

/// What to check.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    pub names: ServiceNames,
    /// T, ns (the controller's sample period).
    pub period_ns: u64,
    /// The I/O process's actuation timeout, ns (`plant_sim.actuation_timeout_ms`): row 9 waits
    /// for its safe state, row 14 for the safe state after predictions and for none played at or
    /// past it.
    pub actuation_timeout_ns: u64,
    /// The I/O process's hard command ceiling, ±V (`plant_sim.command_ceiling_v`, at least
    /// [`plan::MIN_CEILING_V`]): row 13 sends commands beyond it.
    pub command_ceiling_v: f64,
    /// The process is hardware: a LOCKSTEP ARM must be refused.
    pub hardware: bool,
    /// SCHED_FIFO priority of io-check's session thread (0: the normal scheduler).
    pub priority: u8,
    pub run_ids: RunIds,
}

/// A session and its verdict.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub session: Session,
    pub report: Report,
    /// The declared hardware watchdog, and a warning for hardware without one.
    pub watchdog: watchdog::WatchdogReport,
}

/// Run the standard session against the I/O process of `opts.names` and judge it (a few
/// seconds). An I/O process that does not answer is a failed row, not an error; errors are a bus
/// that cannot be set up (e.g. a daemon already holds the instance) and `stop` set by a signal.
pub fn check(opts: &CheckOptions, stop: &AtomicBool) -> Result<Outcome, DriverError> {
    let driver = DriverOptions {
        names: opts.names.clone(),
        plan: Plan::standard(opts.period_ns, opts.actuation_timeout_ns, opts.command_ceiling_v),
        hardware: opts.hardware,
        priority: opts.priority,
        run_ids: opts.run_ids,
    };
    let session = driver::run_session(&driver, stop)?;
    let report = evaluate(&session);
    let watchdog = watchdog::report(&session);
    Ok(Outcome { session, report, watchdog })
}
