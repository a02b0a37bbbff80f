//! The record of one io-check session: every actuation sent and every sample received, with the
//! part of the session each belongs to and the times. Plain data, filled by the driver and read
//! by the evaluation; this module never talks to the bus, never reads a clock and never judges.

use crate::check::plan::{Plan, RunIds};
use galfenol_bus::{Actuation, SensorSample};

/// The part of the session a message belongs to (in session order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// ARM, the paced ticks with their test events, the silence, END_OF_RUN and the watch after it.
    Main,
    /// Safe-state actuations of a fresh run, without ARM, then its END_OF_RUN.
    Join,
    /// A new ARM after the END_OF_RUNs, then its END_OF_RUN.
    Rearm,
    /// The LOCKSTEP ARM (and, without `--hardware`, the LOCKSTEP run).
    Lockstep,
    /// `--hardware`: a normal ARM after the refused LOCKSTEP ARM.
    AfterLockstep,
}

/// What an actuation was sent for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// ARM | SAFE_STATE, sequence 0, 0 V.
    Arm,
    /// A tick's command of the main run.
    Command,
    /// A non-finite command of the main run (to be applied as 0 V).
    NonFinite,
    /// A command of the main run beyond the I/O process's ceiling (to be applied as the ceiling).
    BeyondCeiling,
    /// A tick's command of the main run carrying predictions for the ticks after it (DESIGN §13),
    /// followed by silence: to be applied, then its predictions.
    Predicting,
    /// A repeat of an older sequence with the duplicate marker (to be ignored).
    Duplicate,
    /// An actuation of another run with the foreign-run marker (to be ignored).
    ForeignRun,
    /// An actuation of another protocol version with its marker (to be ignored).
    ForeignVersion,
    /// END_OF_RUN | SAFE_STATE.
    EndOfRun,
    /// A safe-state actuation of a run the process has not been armed for (to be joined).
    Join,
    /// ARM | SAFE_STATE | LOCKSTEP.
    LockstepArm,
    /// A command of the LOCKSTEP run.
    Lockstep,
}

/// One actuation as published (`published_ns` set right before the publish).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    pub stage: Stage,
    pub purpose: Purpose,
    pub actuation: Actuation,
}

/// One sample as received, whatever its run, version or content.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    pub stage: Stage,
    /// When io-check took it from its subscriber, CLOCK_MONOTONIC ns.
    pub received_ns: u64,
    pub sample: SensorSample,
}

/// A whole session.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    pub plan: Plan,
    /// Checked as a hardware I/O process (`--hardware`): LOCKSTEP must be refused.
    pub hardware: bool,
    pub run_ids: RunIds,
    /// In publish order.
    pub sent: Vec<Sent>,
    /// In receive order.
    pub received: Vec<Received>,
    /// The main run's release grid: t_k = main_anchor_ns + k·T (None: the run never started).
    pub main_anchor_ns: Option<u64>,
    /// Main-run ticks io-check itself missed (it woke after the next release), in order: never
    /// sent, so the process held the previous command over them.
    pub stalled_ticks: Vec<u64>,
    /// Samples received beyond the recording limit (a flooding process), counted only.
    pub unrecorded_samples: u64,
    /// Why the session stopped early (the main ARM was not answered).
    pub aborted: Option<String>,
    /// How io-check's own thread was scheduled ("SCHED_FIFO priority 80", "normal scheduler").
    pub scheduling: String,
}

impl Session {
    /// An empty session (nothing sent yet).
    pub fn new(plan: Plan, hardware: bool, run_ids: RunIds) -> Self {
        Self {
            plan,
            hardware,
            run_ids,
            sent: Vec::new(),
            received: Vec::new(),
            main_anchor_ns: None,
            stalled_ticks: Vec::new(),
            unrecorded_samples: 0,
            aborted: None,
            scheduling: String::new(),
        }
    }
}
