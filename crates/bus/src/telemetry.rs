//! Telemetry messages, daemon → any number of clients: per-tick trace records in batches, and
//! status snapshots with interval HdrHistograms. Layouts only.
//!
//! The daemon publishes with safe overflow: a slow or stopped client loses its oldest messages and
//! sees the gap in `batch_sequence` / `snapshot_sequence`; the daemon never waits.

use iceoryx2::prelude::*;

/// Records per trace batch (10 ms at 10 kHz).
pub const TRACE_BATCH: usize = 100;

/// Bits of [`TraceSample::flags`] and of the daemon's tick records (one set of flags from the loop to every client).
pub struct TraceFlags;

impl TraceFlags {
    pub const STALE_SAMPLE: u32 = 1 << 0;
    pub const CLAMPED: u32 = 1 << 1;
    pub const OVERRUN: u32 = 1 << 2;
    pub const LATE: u32 = 1 << 3;
    pub const HAS_TRUE: u32 = 1 << 4;
    /// The tick's sample was rejected by validation (reason in [`TraceSample::events`]).
    pub const REJECTED_SAMPLE: u32 = 1 << 5;
    /// The daemon was in fault: the safe state was sent, the controller did not run.
    pub const FAULT: u32 = 1 << 6;
    /// Resuming after a fault: the command limit is ramping up from 0 V.
    pub const RAMP: u32 = 1 << 7;
    /// A sample of an earlier tick arrived again (counted, ignored).
    pub const DUPLICATE_SAMPLE: u32 = 1 << 8;
    /// The fault that began on this tick was raised by the I/O watcher: the process exited.
    pub const IO_EXITED: u32 = 1 << 9;
    /// A new parameter set (control law) took effect on this tick.
    pub const PARAMS_APPLIED: u32 = 1 << 10;
    /// Learning control (DESIGN §9): the learned correction was reset before this tick (a new
    /// run, a fault's recovery, a parameter set).
    pub const LEARNING_RESET: u32 = 1 << 11;
    /// Learning: a new correction takes effect from the next tick.
    pub const LEARNING_APPLIED: u32 = 1 << 12;
    /// Learning froze on this tick (divergence, or a correction beyond the bound).
    pub const LEARNING_FROZEN: u32 = 1 << 13;
    /// Learning: a period ended on this tick (its figures are in the status's `learning`).
    pub const LEARNING_PERIOD_END: u32 = 1 << 14;
    /// A fault began on this tick (its cause in [`TraceSample::events`]); the loop decided it.
    pub const FAULT_BEGAN: u32 = 1 << 15;
    /// The run resumed on this tick after a fault (by itself, or at an operator's clear).
    pub const RECOVERED: u32 = 1 << 16;
    /// The samples this tick drained say the I/O side held an older command over a tick (nothing
    /// came for it: the controller was late; DESIGN §13).
    pub const IO_HELD: u32 = 1 << 17;
    /// The samples this tick drained say the I/O side played a predicted command over a tick.
    pub const IO_PREDICTED: u32 = 1 << 18;
}

/// Learning control's state as clients see it (DESIGN §9): in every status snapshot and run
/// report. `phase` 0: the law does not learn; 1 waiting, 2 learning, 3 converged, 4 frozen
/// (divergence), 5 frozen (bound) (`galfenol_control::learning::LearningPhase::code`).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::LearningSummary::v1")]
pub struct LearningSummary {
    pub phase: u32,
    /// The period length in ticks (0: no learning).
    pub period_ticks: u32,
    /// Corrections applied since the last reset: the learning iteration.
    pub iteration: u64,
    /// Periods completed since the last reset.
    pub periods: u64,
    /// The last complete period's rms and max |x_d − y_meas|, m (NaN before the first).
    pub last_rms_error_m: f64,
    pub last_max_error_m: f64,
    /// max |Δ| of the correction in use, m.
    pub correction_max_m: f64,
    /// Resets since the law was built.
    pub resets: u64,
    /// Corrections the helper thread delivered after their period's end (applied a period later).
    pub late_updates: u64,
    /// Periods not learned from (a resume ramp in them, no free buffer).
    pub skipped_periods: u64,
}

/// Why a sample was rejected before the controller saw it (low byte of [`TraceSample::events`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum RejectReason {
    /// The displacement is NaN or infinite.
    NonFinite = 1,
    /// |displacement| exceeds `daemon.max_abs_displacement_um`.
    OutOfRange = 2,
    /// The sample time is not after the previous sample's.
    TimeNotAdvancing = 3,
    /// The sequence number is ahead of the tick (the I/O process skipped or invented samples).
    SequenceAhead = 4,
}

impl RejectReason {
    pub const ALL: [RejectReason; 4] = [Self::NonFinite, Self::OutOfRange, Self::TimeNotAdvancing, Self::SequenceAhead];

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|r| *r as u8 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::NonFinite => "non-finite displacement",
            Self::OutOfRange => "displacement out of range",
            Self::TimeNotAdvancing => "sample time not advancing",
            Self::SequenceAhead => "sequence ahead of the tick",
        }
    }
}

/// Why the daemon is in fault (second byte of [`TraceSample::events`], and
/// [`StatusSnapshot::fault_cause`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum FaultCause {
    /// The I/O process exited (its PID ended) or `daemon.max_consecutive_misses` ticks passed without a sample.
    IoLost = 1,
    /// `daemon.max_consecutive_bad_samples` rejected samples in a row.
    BadSamples = 2,
    /// |x_d − y| beyond `daemon.max_tracking_error_um` (a diverging law, a stage that cannot follow).
    FollowingError = 3,
    /// `daemon.max_clamped_ticks` commands in a row at the command limit.
    Clamped = 4,
}

impl FaultCause {
    pub const ALL: [FaultCause; 4] = [Self::IoLost, Self::BadSamples, Self::FollowingError, Self::Clamped];

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u8 == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::IoLost => "I/O process lost",
            Self::BadSamples => "bad samples in a row",
            Self::FollowingError => "following error beyond the limit",
            Self::Clamped => "command held at the limit too long",
        }
    }
}

/// `events` of a trace sample: reject reason (low byte) and fault cause (second byte), 0 for none.
pub fn pack_events(reject: Option<RejectReason>, fault: Option<FaultCause>) -> u32 {
    reject.map_or(0, |r| r as u32) | fault.map_or(0, |f| (f as u32) << 8)
}

/// The inverse of [`pack_events`].
pub fn unpack_events(events: u32) -> (Option<RejectReason>, Option<FaultCause>) {
    (RejectReason::from_code(events as u8), FaultCause::from_code((events >> 8) as u8))
}

/// The signals of one tick: the one definition shared by the loop's record, the bus's trace
/// sample and the CSV row (`galfenol-trace`), so a signal is named and converted in one place.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::TickSignals::v1")]
pub struct TickSignals {
    /// x_d(t_k) in m.
    pub reference_m: f64,
    /// y_meas[k] in m (the last good measurement, held, when the tick had none).
    pub measured_m: f64,
    /// Noise-free y in m (NaN when the I/O process does not know it, or the tick had no good sample).
    pub true_m: f64,
    /// u_c[k] in V.
    pub command_v: f64,
    /// d̂ in N.
    pub disturbance_estimate_n: f64,
    /// ĥ in A.
    pub hysteresis_state_a: f64,
    /// Î in A.
    pub current_estimate_a: f64,
    /// The amplifier current the I/O side measured at t_k, in A (NaN when its samples carry none,
    /// or the tick had no good sample): what identification fits on.
    pub measured_current_a: f64,
}

impl TickSignals {
    /// x_d − y_meas in m.
    pub fn error_m(&self) -> f64 {
        self.reference_m - self.measured_m
    }

    /// x_d − y_true in m (NaN without a true position).
    pub fn true_error_m(&self) -> f64 {
        self.reference_m - self.true_m
    }
}

/// One tick as clients see it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::TraceSample::v3")]
pub struct TraceSample {
    /// k.
    pub sequence: u64,
    /// Wake time − scheduled release, ns (0 in lockstep).
    pub lateness_ns: u32,
    /// Wake → actuation sent, ns.
    pub compute_ns: u32,
    /// Release → actuation sent, ns (0 in lockstep).
    pub end_to_end_ns: u32,
    /// Previous actuation sent → this sample published by the I/O process, ns (0 if unknown).
    pub io_round_trip_ns: u32,
    /// [`TraceFlags`].
    pub flags: u32,
    /// Reject reason and fault cause: [`unpack_events`].
    pub events: u32,
    /// The parameter generation the tick ran with (live tuning; 0: the configuration's).
    pub generation: u64,
    pub signals: TickSignals,
}

/// A batch of consecutive ticks of one run.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::TraceBatch::v3")]
pub struct TraceBatch {
    pub protocol_version: u32,
    pub run_id: u32,
    /// Consecutive over the daemon's lifetime: a jump is a gap (batches lost by this client).
    pub batch_sequence: u64,
    /// Records the daemon's internal queue dropped so far (never silent).
    pub records_dropped_total: u64,
    /// Valid entries in `samples`.
    pub count: u32,
    /// The sample period in ns.
    pub period_ns: u32,
    pub samples: [TraceSample; TRACE_BATCH],
}

/// Histogram slots of a snapshot.
pub const HISTOGRAMS: [&str; 4] = ["wake_lateness", "compute", "end_to_end", "io_round_trip"];

/// Bytes reserved for one encoded histogram.
pub const HISTOGRAM_BYTES: usize = 6144;

/// One HdrHistogram of the interval (ns), V2 + deflate encoded (the HdrHistogram log format).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct EncodedHistogram {
    /// Used bytes of `bytes` (0: empty interval or encoding did not fit, see `truncated`).
    pub len: u32,
    pub truncated: u32,
    pub bytes: [u8; HISTOGRAM_BYTES],
}

/// Bits of [`StatusSnapshot::flags`].
pub struct StatusFlags;

impl StatusFlags {
    /// A run is in progress.
    pub const RUNNING: u32 = 1 << 0;
    /// Real-time set-up is incomplete.
    pub const DEGRADED: u32 = 1 << 1;
    pub const PREEMPT_RT: u32 = 1 << 2;
    pub const SCHED_FIFO: u32 = 1 << 3;
    pub const MEMORY_LOCKED: u32 = 1 << 4;
    /// The daemon is in lockstep mode.
    pub const LOCKSTEP: u32 = 1 << 5;
    /// The daemon is in fault (safe state sent every tick); the cause is in `fault_cause`.
    pub const FAULT: u32 = 1 << 6;
    /// In fault with `daemon.on_recovery = "hold"`: waiting for `galfenol clear-fault`.
    pub const AWAITING_CLEAR: u32 = 1 << 7;
    /// Learning control froze in the current run (divergence or bound): see `learning`.
    pub const LEARNING_FROZEN: u32 = 1 << 8;
}

/// The counters of one run: produced by the loop, shipped as they are to the telemetry thread, the
/// run report, `runs.csv` and every client's status snapshot (one set, never rebuilt elsewhere).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::Counters::v4")]
pub struct Counters {
    /// Ticks executed.
    pub ticks: u64,
    pub on_time: u64,
    /// Woke more than T/2 after the release (but finished before the next).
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
    /// Samples for the tick that validation rejected, by [`RejectReason`] code − 1: non-finite,
    /// out of range, time not advancing, sequence ahead.
    pub rejected: [u64; 4],
    /// Times the loop entered fault.
    pub faults: u64,
    /// Of those: I/O lost, bad samples, following error, clamped too long.
    pub faults_io_lost: u64,
    pub faults_bad_samples: u64,
    pub faults_following_error: u64,
    pub faults_clamped: u64,
    /// Ticks in fault (safe state sent, controller idle), and resumptions after one.
    pub fault_ticks: u64,
    pub recoveries: u64,
    /// The first tick in fault (u64::MAX: none).
    pub first_fault_tick: u64,
    pub clamped: u64,
    /// Records the loop → telemetry queue could not take (real-time mode only; never silent).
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
    /// The parameter generation in effect (0: the configuration's), the one the run started
    /// with (the run saw every generation from that one to `parameter_generation`), and the
    /// switches this run.
    pub parameter_generation: u64,
    pub parameter_generation_at_start: u64,
    pub parameter_changes: u64,
    /// Ticks the I/O side's samples say it played a predicted command over (DESIGN §13), and
    /// held an older one over (nothing came for the tick: the controller was late).
    pub io_predicted_ticks: u64,
    pub io_held_ticks: u64,
}

impl Default for Counters {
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
            faults_following_error: 0,
            faults_clamped: 0,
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
            parameter_generation: 0,
            parameter_generation_at_start: 0,
            parameter_changes: 0,
            io_predicted_ticks: 0,
            io_held_ticks: 0,
        }
    }
}

impl Counters {
    /// Count a fault that begins at tick `tick`.
    pub fn note_fault(&mut self, cause: FaultCause, tick: u64) {
        self.faults += 1;
        match cause {
            FaultCause::IoLost => self.faults_io_lost += 1,
            FaultCause::BadSamples => self.faults_bad_samples += 1,
            FaultCause::FollowingError => self.faults_following_error += 1,
            FaultCause::Clamped => self.faults_clamped += 1,
        }
        self.first_fault_tick = self.first_fault_tick.min(tick);
    }

    /// Count a sample rejected for `reason`.
    pub fn note_rejected(&mut self, reason: RejectReason) {
        self.rejected[reason as usize - 1] += 1;
    }

    /// All rejected samples.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// The daemon's state at a fixed rate (default 10 Hz).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::StatusSnapshot::v5")]
pub struct StatusSnapshot {
    pub protocol_version: u32,
    /// [`StatusFlags`].
    pub flags: u32,
    pub snapshot_sequence: u64,
    pub run_id: u32,
    /// SCHED_FIFO priority of the loop (0: normal scheduler).
    pub priority: u32,
    /// CPU of the loop (−1: not pinned).
    pub cpu: i32,
    /// [`FaultCause`] code while `FAULT` is set, else 0.
    pub fault_cause: u32,
    /// Unix time of the interval start, ms (for .hlog files).
    pub interval_start_unix_ms: u64,
    /// Interval length, ns.
    pub interval_ns: u64,
    /// Scenario, controller and family names, NUL-padded UTF-8.
    pub scenario: [u8; 64],
    pub controller: [u8; 16],
    pub family: [u8; 16],
    pub counters: Counters,
    /// Over the interval: ticks, max |x_d − y_meas| and rms of it, in m.
    pub interval_ticks: u64,
    pub interval_max_abs_error_m: f64,
    pub interval_rms_error_m: f64,
    /// Interval histograms in the order of [`HISTOGRAMS`].
    pub histograms: [EncodedHistogram; 4],
    /// The last accepted parameter set, "generation N: key: old → new; …", NUL-padded UTF-8
    /// (empty: none since the daemon started).
    pub last_change: [u8; 192],
    /// Learning control in the current run (phase 0: none).
    pub learning: LearningSummary,
}

/// A fixed-size NUL-padded string field.
pub fn fixed<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let bytes = s.as_bytes();
    let n = bytes.len().min(N);
    out[..n].copy_from_slice(&bytes[..n]);
    out
}

/// Read a fixed-size NUL-padded string field.
pub fn unfixed(b: &[u8]) -> String {
    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_strings_round_trip() {
        assert_eq!(unfixed(&fixed::<16>("hobdob")), "hobdob");
        assert_eq!(unfixed(&fixed::<4>("abcdef")), "abcd");
    }

    #[test]
    fn events_round_trip() {
        for r in RejectReason::ALL {
            for f in std::iter::once(None).chain(FaultCause::ALL.map(Some)) {
                assert_eq!(unpack_events(pack_events(Some(r), f)), (Some(r), f));
            }
        }
        assert_eq!(unpack_events(0), (None, None));
    }

    #[test]
    fn sizes_are_stable() {
        // v3: 104 bytes (v2 was 96, before the measured current).
        assert_eq!(std::mem::size_of::<TraceSample>(), 104);
        assert!(std::mem::size_of::<StatusSnapshot>() < 32 * 1024);
    }
}
