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
    /// Reject reason and fault cause ([`galfenol_bus::telemetry::pack_events`]).
    pub events: u32,
    /// Samples of earlier ticks received again during this tick.
    pub duplicates: u64,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunCounters {
    /// Ticks executed.
    pub ticks: u64,
    pub on_time: u64,
    pub late: u64,
    pub overruns: u64,
    /// Releases dropped by the skip policy.
    pub skipped: u64,
    /// Ticks that had no sample for them (the last good measurement was held).
    pub stale_samples: u64,
    /// Samples received but not used: late (after their tick), duplicates, other runs or versions.
    pub discarded_samples: u64,
    /// Of those: samples received again.
    pub duplicate_samples: u64,
    /// Samples for the tick that validation rejected, by [`RejectReason`](galfenol_bus::telemetry::RejectReason)
    /// code − 1: non-finite, out of range, time not advancing, sequence ahead.
    pub rejected: [u64; 4],
    /// Times the loop entered fault, ticks spent in it (safe state sent, controller idle), and
    /// resumptions after one.
    pub faults: u64,
    /// Of those: I/O lost, bad samples.
    pub faults_io_lost: u64,
    pub faults_bad_samples: u64,
    pub fault_ticks: u64,
    pub recoveries: u64,
    /// The first tick in fault (u64::MAX: none).
    pub first_fault_tick: u64,
    pub clamped: u64,
    /// Records the telemetry queue could not take (realtime mode only; never silent).
    pub records_dropped: u64,
    /// iceoryx2 loans made (one allocation each).
    pub loans: u64,
    /// Actuation events notified (a syscall each). A clocked I/O process gets only ARM, safe
    /// state and END_OF_RUN.
    pub notifications: u64,
    /// Release times of the first and last executed tick (real-time mode): with `skipped`,
    /// (last − first)/T + 1 = ticks + skipped.
    pub first_release_ns: u64,
    pub last_release_ns: u64,
    /// From the first tick's start to the last actuation sent, ns (ticks per second in lockstep).
    pub elapsed_ns: u64,
}

impl Default for RunCounters {
    fn default() -> Self {
        Self {
            ticks: 0,
            on_time: 0,
            late: 0,
            overruns: 0,
            skipped: 0,
            stale_samples: 0,
            discarded_samples: 0,
            duplicate_samples: 0,
            rejected: [0; 4],
            faults: 0,
            faults_io_lost: 0,
            faults_bad_samples: 0,
            fault_ticks: 0,
            recoveries: 0,
            first_fault_tick: u64::MAX,
            clamped: 0,
            records_dropped: 0,
            loans: 0,
            notifications: 0,
            first_release_ns: 0,
            last_release_ns: 0,
            elapsed_ns: 0,
        }
    }
}

impl RunCounters {
    /// Count a fault that begins at tick `tick`.
    pub fn note_fault(&mut self, cause: galfenol_bus::telemetry::FaultCause, tick: u64) {
        use galfenol_bus::telemetry::FaultCause;
        self.faults += 1;
        match cause {
            FaultCause::IoLost => self.faults_io_lost += 1,
            FaultCause::BadSamples => self.faults_bad_samples += 1,
        }
        self.first_fault_tick = self.first_fault_tick.min(tick);
    }

    /// All rejected samples.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// Every tick ran.
    Completed,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// Lockstep: the I/O process did not answer within the timeout.
    IoTimeout,
    /// Lockstep: too many rejected samples in a row (real time stays up in fault instead).
    Faulted,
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
