//! What the loop hands to the telemetry thread: fixed-size, `Copy` records (a bounded lock-free
//! queue of them, and the run's counters through a second one, are wired in
//! [`feed`](crate::feed)). Layouts only, plus the one place a tick's times are derived from its
//! stamps.
//!
//! Tick flags are the bus's [`TraceFlags`](galfenol_bus::telemetry::TraceFlags), the signals the
//! bus's [`TickSignals`], so the telemetry thread passes both on unchanged.

pub use galfenol_bus::telemetry::{Counters, LearningSummary, TickSignals, TraceFlags};

/// One tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    pub sequence: u64,
    /// Scheduled release, CLOCK_MONOTONIC ns.
    pub release_ns: u64,
    /// Woke up.
    pub wake_ns: u64,
    /// The sample was in hand.
    pub sample_ns: u64,
    /// The actuation was sent.
    pub sent_ns: u64,
    /// Releases skipped after this tick.
    pub skipped: u64,
    /// Previous actuation sent → this sample published by the I/O process (0 if unknown).
    pub io_round_trip_ns: u64,
    pub flags: u32,
    /// Reject reason and fault cause ([`galfenol_bus::telemetry::pack_events`]).
    pub events: u32,
    /// Samples of earlier ticks received again during this tick.
    pub duplicates: u64,
    /// The I/O process's own lateness over the samples drained this tick (publish − sample
    /// instant, max), ns; 0 if none told.
    pub io_lateness_ns: u64,
    /// The parameter generation the tick ran with.
    pub generation: u64,
    /// The controller that stepped this tick (after a switch at this tick: the new one); None
    /// only in records built outside the loop.
    pub controller: Option<galfenol_control::ControllerKind>,
    pub signals: TickSignals,
}

/// A tick's times, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickTimes {
    /// Wake − release (0 in lockstep, where there is no release grid).
    pub lateness_ns: u64,
    /// Wake → actuation sent.
    pub compute_ns: u64,
    /// Release → actuation sent (0 in lockstep).
    pub end_to_end_ns: u64,
}

impl TickRecord {
    /// The tick's times; `realtime`: the release times are a real grid.
    #[inline]
    pub fn times(&self, realtime: bool) -> TickTimes {
        TickTimes {
            lateness_ns: if realtime { self.wake_ns.saturating_sub(self.release_ns) } else { 0 },
            compute_ns: self.sent_ns.saturating_sub(self.wake_ns),
            end_to_end_ns: if realtime { self.sent_ns.saturating_sub(self.release_ns) } else { 0 },
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// Every tick ran.
    Completed,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// The I/O process did not answer within the timeout (the ARM handshake, or a lockstep tick).
    IoTimeout,
    /// Lockstep: too many rejected samples in a row (real time stays up in fault instead).
    Faulted,
}

impl RunEnd {
    /// The name `runs.csv` and logs use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Completed => "Completed",
            Self::Interrupted => "Interrupted",
            Self::IoTimeout => "IoTimeout",
            Self::Faulted => "Faulted",
        }
    }
}

/// What goes through the record queue.
// A tick is the common case, in a ring allocated once: boxing it would allocate per tick.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Record {
    /// A run begins: its index in the configuration, its length, and the controller it starts
    /// with (live tuning may have changed it since the daemon started).
    RunStarted {
        run_id: u32,
        ticks: u64,
        period_ns: u64,
        controller: galfenol_control::ControllerKind,
    },
    Tick(TickRecord),
    /// A run ended; its final counters were pushed to the counter queue just before.
    RunEnded {
        run_id: u32,
        end: RunEnd,
    },
}

/// Depth of the record queue: how long the telemetry thread may fall behind the loop before
/// records are dropped (counted, never silent) in real time: 8192 ticks, 0.82 s at 10 kHz.
/// Lockstep waits for room instead.
pub const RECORD_QUEUE_DEPTH: usize = 8192;

/// Depth of the counter queue (one entry per [`COUNTERS_EVERY_NS`]: 2.5 s of lag at 40 ms).
pub const COUNTER_QUEUE_DEPTH: usize = 64;

/// The loop ships its counters this often (and at every run's end), ns of run time: the status
/// snapshots (10 Hz) show counters at most this old.
pub const COUNTERS_EVERY_NS: u64 = 40_000_000;
