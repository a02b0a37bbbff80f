//! What the loop hands to the telemetry thread: fixed-size, `Copy` records through a bounded
//! lock-free queue (rtrb), and the run's counters through a second one. Layouts only, plus the
//! one place a tick's times are derived from its stamps.
//!
//! Tick flags are the bus's [`TraceFlags`](galfenol_bus::telemetry::TraceFlags), the signals the
//! bus's [`TickSignals`], so the telemetry thread passes both on unchanged.

pub use galfenol_bus::telemetry::{Counters, TickSignals, TraceFlags as TickFlags};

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

/// The loop's ends of the two queues, and of the law slot.
pub struct Feed {
    pub records: rtrb::Producer<Record>,
    pub counters: rtrb::Producer<Counters>,
    /// New laws to switch to (live tuning), and the old ones handed back.
    pub laws: crate::law_slot::LoopSlot,
}

/// The telemetry thread's ends.
pub struct FeedReceiver {
    pub records: rtrb::Consumer<Record>,
    pub counters: rtrb::Consumer<Counters>,
}

/// Both queues and the law slot, allocated once (before the loop runs); the slot's tuning end is
/// the third.
pub fn feed() -> (Feed, FeedReceiver, crate::law_slot::TunerSlot) {
    let (records, records_rx) = rtrb::RingBuffer::new(RECORD_QUEUE_DEPTH);
    let (counters, counters_rx) = rtrb::RingBuffer::new(COUNTER_QUEUE_DEPTH);
    let (tuner, laws) = crate::law_slot::slot();
    (Feed { records, counters, laws }, FeedReceiver { records: records_rx, counters: counters_rx }, tuner)
}
