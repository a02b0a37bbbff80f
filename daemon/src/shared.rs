//! What the daemon's threads share besides their queues: the telemetry thread's set-up and the
//! real-time status the loop, the tuning thread and the telemetry thread read (atomics, and one
//! mutex the loop never touches). Plain data: it imports no thread's module, so the graph runs
//! one way (telemetry → live → record, each reading this).
//!
//! It never holds behaviour: who writes which field is said at the field.

use galfenol_bus::ServiceNames;
use std::path::PathBuf;
use std::sync::atomic::{AtomicI32, AtomicI64, AtomicU32};

/// What the telemetry thread needs to know about the runs.
#[derive(Debug, Clone)]
pub struct TelemetrySetup {
    pub family: String,
    pub controller: String,
    /// (name, error window in s) of every scenario of the configuration, by run id.
    pub scenarios: Vec<(String, [f64; 2])>,
    /// Write `<family>-<scenario>-<controller>.csv` here, row by row as each run goes.
    pub trace_dir: Option<PathBuf>,
    /// Real-time mode (lateness is meaningful).
    pub realtime: bool,
    /// Publish telemetry on this instance (None: reports only).
    pub publish_on: Option<ServiceNames>,
    /// Period of the status snapshots, ns (default 100 ms: 10 Hz).
    pub snapshot_period_ns: u64,
    /// `daemon.on_recovery = "hold"`: a fault waits for an operator's clear.
    pub hold_faults: bool,
}

impl TelemetrySetup {
    /// Run `run_id`'s scenario: its name and error window in s. An id the configuration does not
    /// have (run ids index it, so none should come) reads "run-<id>" over the whole run.
    pub fn scenario(&self, run_id: u32) -> (std::borrow::Cow<'_, str>, [f64; 2]) {
        match self.scenarios.get(run_id as usize) {
            Some((name, window)) => (name.as_str().into(), *window),
            None => (format!("run-{run_id}").into(), [0.0, f64::MAX]),
        }
    }
}

/// Real-time status shared with the telemetry thread (atomics: the loop thread takes no lock).
#[derive(Debug)]
pub struct RtShared {
    /// [`StatusFlags`](galfenol_bus::telemetry::StatusFlags) bits DEGRADED, PREEMPT_RT, SCHED_FIFO, MEMORY_LOCKED, LOCKSTEP.
    pub flags: AtomicU32,
    pub priority: AtomicU32,
    pub cpu: AtomicI32,
    /// Operator "clear fault" requests (the tuning thread posts them, the loop answers).
    pub clear: crate::clear_request::ClearMailbox,
    /// The run in progress (−1: none; written by the main thread around each run): what the
    /// tuning thread builds a new law for. Whether the loop can take it (it may be in fault) the
    /// loop alone says, through the law slot.
    pub current_run: AtomicI64,
    /// The last accepted parameter set, for the snapshots (written by the tuning thread, read by
    /// the telemetry thread; the loop never touches it).
    pub last_change: std::sync::Mutex<String>,
}

impl Default for RtShared {
    fn default() -> Self {
        Self {
            flags: AtomicU32::new(0),
            priority: AtomicU32::new(0),
            cpu: AtomicI32::new(0),
            clear: crate::clear_request::ClearMailbox::default(),
            current_run: AtomicI64::new(-1),
            last_change: std::sync::Mutex::new(String::new()),
        }
    }
}
