//! What the loop hands to the telemetry thread: fixed-size, `Copy` records through a bounded
//! lock-free queue (rtrb). Layouts only. Tick flags are the bus's [`TraceFlags`](galfenol_bus::telemetry::TraceFlags),
//! so the telemetry thread passes them on unchanged.

pub use galfenol_bus::telemetry::TraceFlags as TickFlags;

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
    pub reference_m: f64,
    pub measured_m: f64,
    /// NaN unless `HAS_TRUE`.
    pub true_m: f64,
    pub command_v: f64,
    pub disturbance_estimate_n: f64,
    pub hysteresis_state_a: f64,
    pub current_estimate_a: f64,
}

/// Counters of one run, as the loop saw them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunCounters {
    /// Ticks executed.
    pub ticks: u64,
    pub on_time: u64,
    pub late: u64,
    pub overruns: u64,
    /// Releases dropped by the skip policy.
    pub skipped: u64,
    /// Ticks that had no fresh sample.
    pub stale_samples: u64,
    /// Samples that arrived for an earlier tick, twice, or from another run.
    pub discarded_samples: u64,
    pub clamped: u64,
    /// Records the telemetry queue could not take (realtime mode only; never silent).
    pub records_dropped: u64,
    /// iceoryx2 loans made (one allocation each).
    pub loans: u64,
    /// Release times of the first and last executed tick (real-time mode): with `skipped`,
    /// (last − first)/T + 1 = ticks + skipped.
    pub first_release_ns: u64,
    pub last_release_ns: u64,
    /// From the first tick's start to the last actuation sent, ns (ticks per second in lockstep).
    pub elapsed_ns: u64,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// Every tick ran.
    Completed,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// Too many ticks in a row without a fresh sample.
    LostSamples,
    /// Lockstep: the I/O process did not answer within the timeout.
    IoTimeout,
}

/// What goes through the queue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Record {
    /// A run begins: its index in the configuration and its length.
    RunStarted {
        run_id: u32,
        ticks: u64,
        period_ns: u64,
    },
    Tick(TickRecord),
    /// A run ended.
    RunEnded {
        run_id: u32,
        end: RunEnd,
        counters: RunCounters,
    },
}
