//! What the loop hands to the telemetry thread: fixed-size, `Copy` records through a bounded
//! lock-free queue (rtrb), and the run's counters through a second one. Layouts only, plus the
//! one place a tick's times are derived from its stamps.
//!
//! Tick flags are the bus's [`TraceFlags`](galfenol_bus::telemetry::TraceFlags), the signals the
//! bus's [`TickSignals`], so the telemetry thread passes both on unchanged.

pub use galfenol_bus::telemetry::{Counters, LearningSummary, TickSignals, TraceFlags as TickFlags};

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

/// The loop's ends of the two queues, and of the law slot.
pub struct Feed {
    pub records: rtrb::Producer<Record>,
    pub counters: rtrb::Producer<Counters>,
    /// New laws to switch to (live tuning), and the old ones handed back.
    pub laws: crate::law_slot::LoopSlot,
    /// Learning control's periods to the helper thread, and corrections back.
    pub learning: crate::learning_helper::LoopLearning,
    /// Learning control's state after each tick that changed it (a period's end, a correction
    /// applied, a reset, a freeze), with the tick: not in every record, which would cost the
    /// record queue 70 bytes × its depth of locked memory.
    pub learning_status: rtrb::Producer<(u64, LearningSummary)>,
}

/// The telemetry thread's ends.
pub struct FeedReceiver {
    pub records: rtrb::Consumer<Record>,
    pub counters: rtrb::Consumer<Counters>,
    pub learning_status: rtrb::Consumer<(u64, LearningSummary)>,
}

/// Depth of the learning status queue: a few entries per period; the telemetry thread drains it
/// with the records.
pub const LEARNING_STATUS_DEPTH: usize = 256;

/// The loop's other ends: the law slot's tuning end, and learning's engine sender and helper end.
pub struct FeedOthers {
    pub tuner: crate::law_slot::TunerSlot,
    pub engines: crate::learning_helper::EngineSender,
    pub learning_helper: crate::learning_helper::HelperEnd,
}

/// Both queues, the law slot and learning's hand-over, allocated once (before the loop runs).
pub fn feed() -> (Feed, FeedReceiver, FeedOthers) {
    let (records, records_rx) = rtrb::RingBuffer::new(RECORD_QUEUE_DEPTH);
    let (counters, counters_rx) = rtrb::RingBuffer::new(COUNTER_QUEUE_DEPTH);
    let (tuner, laws) = crate::law_slot::slot();
    let (learning, engines, learning_helper) = crate::learning_helper::learning_link();
    let (learning_status, learning_status_rx) = rtrb::RingBuffer::new(LEARNING_STATUS_DEPTH);
    (
        Feed { records, counters, laws, learning, learning_status },
        FeedReceiver { records: records_rx, counters: counters_rx, learning_status: learning_status_rx },
        FeedOthers { tuner, engines, learning_helper },
    )
}

/// Learning control's state as telemetry carries it (phase 0: `law` does not learn).
#[inline]
pub fn learning_summary(law: &galfenol_control::ControlLaw) -> LearningSummary {
    match law.learning() {
        None => LearningSummary::default(),
        Some(l) => {
            let s = l.status();
            LearningSummary {
                phase: s.phase.code(),
                period_ticks: l.period_samples() as u32,
                iteration: s.iteration,
                periods: s.periods,
                last_rms_error_m: s.last_rms_error_m,
                last_max_error_m: s.last_max_error_m,
                correction_max_m: s.correction_max_m,
                resets: s.resets,
                late_updates: s.late_updates,
                skipped_periods: s.skipped_periods,
            }
        }
    }
}

/// The trace flags of a step's learning events.
#[inline]
pub fn learning_flags(events: u32) -> u32 {
    use galfenol_control::learning::LearningEvents as E;
    let bit = |e: u32, f: u32| if events & e != 0 { f } else { 0 };
    bit(E::RESET, TickFlags::LEARNING_RESET)
        | bit(E::APPLIED, TickFlags::LEARNING_APPLIED)
        | bit(E::FROZEN, TickFlags::LEARNING_FROZEN)
        | bit(E::PERIOD_END, TickFlags::LEARNING_PERIOD_END)
}
