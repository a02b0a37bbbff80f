//! What the telemetry thread publishes while a run goes: trace batches (every tick, in batches of
//! [`TRACE_BATCH`]) and status snapshots (the loop's counters as shipped, interval histograms,
//! the interval's error). Publishing never waits for a client (safe overflow).
//!
//! Runs on the telemetry thread only; it may allocate (a histogram's encoding), never the loop.

use crate::record::{Counters, TickRecord, TickTimes};
use crate::shared::{RtShared, TelemetrySetup};
use galfenol_bus::histogram::{encode, latency_histogram};
use galfenol_bus::ports::Ipc;
use galfenol_bus::telemetry::{StatusFlags, StatusSnapshot, TRACE_BATCH, TraceBatch, TraceSample, fixed, unpack_events};
use galfenol_rt::clock::monotonic_ns;
use hdrhistogram::Histogram;
use iceoryx2::port::publisher::Publisher;
use std::sync::atomic::Ordering;

/// The telemetry publishers (created on the telemetry thread: iceoryx2 ports are not Send).
pub struct Publishers {
    pub trace: Publisher<Ipc, TraceBatch, ()>,
    pub status: Publisher<Ipc, StatusSnapshot, ()>,
}

/// What is published, accumulated between snapshots.
pub struct Live {
    batch: Box<TraceBatch>,
    batch_sequence: u64,
    pub last_batch_ns: u64,
    snapshot_sequence: u64,
    pub interval_start_ns: u64,
    interval_start_unix_ms: u64,
    /// In the order of `HISTOGRAMS`.
    interval: [Histogram<u64>; 4],
    interval_ticks: u64,
    interval_max_abs_error_m: f64,
    interval_sum_sq_error_m2: f64,
    /// The loop's counters, as last shipped (the run's report takes them from here).
    pub counters: Counters,
    /// The last run started (held here only: the run's report reads it from here).
    pub run: RunIdentity,
    pub running: bool,
    /// The fault cause of the last tick (0: none).
    fault_cause: u32,
    /// The controller running: the run's first, then the one the loop stepped the last tick with.
    controller: Option<galfenol_control::ControllerKind>,
    /// Learning control after the last tick.
    learning: galfenol_bus::telemetry::LearningSummary,
}

/// A run as its `RunStarted` record gave it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunIdentity {
    pub run_id: u32,
    pub period_ns: u64,
    /// The controller it started with (its trace file and report are named after it).
    pub controller: Option<galfenol_control::ControllerKind>,
}

/// Wall-clock time now, ms since the Unix epoch (0 before it): the stamps of the tuning history
/// and of the snapshots.
pub(crate) fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

impl Default for Live {
    fn default() -> Self {
        Self {
            batch: Box::new(TraceBatch {
                protocol_version: galfenol_bus::PROTOCOL_VERSION,
                run_id: 0,
                batch_sequence: 0,
                records_dropped_total: 0,
                count: 0,
                period_ns: 0,
                samples: [TraceSample::default(); TRACE_BATCH],
            }),
            batch_sequence: 0,
            last_batch_ns: monotonic_ns(),
            snapshot_sequence: 0,
            interval_start_ns: monotonic_ns(),
            interval_start_unix_ms: unix_ms(),
            interval: [latency_histogram(), latency_histogram(), latency_histogram(), latency_histogram()],
            interval_ticks: 0,
            interval_max_abs_error_m: 0.0,
            interval_sum_sq_error_m2: 0.0,
            counters: Counters::default(),
            run: RunIdentity::default(),
            running: false,
            fault_cause: 0,
            controller: None,
            learning: Default::default(),
        }
    }
}

impl Live {
    /// A run begins with `controller`.
    pub fn start_run(&mut self, run_id: u32, period_ns: u64, controller: galfenol_control::ControllerKind) {
        self.run = RunIdentity { run_id, period_ns, controller: Some(controller) };
        self.controller = Some(controller);
        self.running = true;
        self.counters = Counters::default();
        self.fault_cause = 0;
        self.learning = Default::default();
    }

    /// The controller the snapshots name: the one the loop stepped the last tick with (a switch
    /// counts once the loop took it, not when the tuner accepted it), else the configured one.
    fn controller_name<'a>(&self, configured: &'a str) -> &'a str {
        self.controller.map_or(configured, |k| k.name())
    }

    /// Learning control's latest state (from the loop's learning status queue).
    pub fn set_learning(&mut self, learning: galfenol_bus::telemetry::LearningSummary) {
        self.learning = learning;
    }

    /// Whether the batch is full.
    pub fn batch_full(&self) -> bool {
        self.batch.count as usize == TRACE_BATCH
    }

    /// Add one tick (its times computed once by the caller).
    pub fn tick(&mut self, t: &TickRecord, times: &TickTimes, realtime: bool) {
        self.fault_cause = unpack_events(t.events).1.map_or(0, |f| f as u32);
        self.controller = t.controller.or(self.controller);
        if realtime {
            let _ = self.interval[0].record(times.lateness_ns.max(1));
            let _ = self.interval[2].record(times.end_to_end_ns.max(1));
        }
        let _ = self.interval[1].record(times.compute_ns.max(1));
        if t.io_round_trip_ns > 0 {
            let _ = self.interval[3].record(t.io_round_trip_ns);
        }
        let error = t.signals.error_m();
        self.interval_ticks += 1;
        self.interval_max_abs_error_m = self.interval_max_abs_error_m.max(error.abs());
        self.interval_sum_sq_error_m2 += error * error;
        let sat = |v: u64| v.min(u32::MAX as u64) as u32;
        let n = self.batch.count as usize;
        self.batch.samples[n] = TraceSample {
            sequence: t.sequence,
            lateness_ns: sat(times.lateness_ns),
            compute_ns: sat(times.compute_ns),
            end_to_end_ns: sat(times.end_to_end_ns),
            io_round_trip_ns: sat(t.io_round_trip_ns),
            flags: t.flags,
            events: t.events,
            generation: t.generation,
            signals: t.signals,
        };
        self.batch.count += 1;
    }

    pub fn flush_batch(&mut self, bus: &Publishers) {
        self.last_batch_ns = monotonic_ns();
        if self.batch.count == 0 {
            return;
        }
        self.batch.run_id = self.run.run_id;
        self.batch.batch_sequence = self.batch_sequence;
        self.batch.records_dropped_total = self.counters.records_dropped;
        self.batch.period_ns = self.run.period_ns.min(u64::from(u32::MAX)) as u32;
        if let Err(e) = bus.trace.send_copy(*self.batch) {
            tracing::warn!("publishing a trace batch: {e}");
        }
        self.batch_sequence += 1;
        self.batch.count = 0;
    }

    pub fn snapshot(&mut self, bus: &Publishers, setup: &TelemetrySetup, rt: &RtShared) {
        let now = monotonic_ns();
        let rt_flags = rt.flags.load(Ordering::Relaxed);
        let (scenario, _) = setup.scenario(self.run.run_id);
        let snapshot = Box::new(StatusSnapshot {
            protocol_version: galfenol_bus::PROTOCOL_VERSION,
            flags: rt_flags
                | if self.running { StatusFlags::RUNNING } else { 0 }
                | if self.fault_cause != 0 { StatusFlags::FAULT } else { 0 }
                | if self.fault_cause != 0
                    && (setup.hold_faults
                        || galfenol_bus::telemetry::FaultCause::from_code(self.fault_cause as u8).is_some_and(crate::fault_state::latches))
                {
                    StatusFlags::AWAITING_CLEAR
                } else {
                    0
                }
                | if matches!(self.learning.phase, 4 | 5) { StatusFlags::LEARNING_FROZEN } else { 0 },
            snapshot_sequence: self.snapshot_sequence,
            run_id: self.run.run_id,
            priority: rt.priority.load(Ordering::Relaxed),
            cpu: rt.cpu.load(Ordering::Relaxed),
            fault_cause: self.fault_cause,
            interval_start_unix_ms: self.interval_start_unix_ms,
            interval_ns: now - self.interval_start_ns,
            scenario: fixed(&scenario),
            controller: fixed(self.controller_name(&setup.controller)),
            family: fixed(&setup.family),
            counters: self.counters,
            interval_ticks: self.interval_ticks,
            interval_max_abs_error_m: self.interval_max_abs_error_m,
            interval_rms_error_m: if self.interval_ticks > 0 {
                (self.interval_sum_sq_error_m2 / self.interval_ticks as f64).sqrt()
            } else {
                0.0
            },
            histograms: [encode(&self.interval[0]), encode(&self.interval[1]), encode(&self.interval[2]), encode(&self.interval[3])],
            last_change: fixed(&rt.last_change.lock().map(|s| s.clone()).unwrap_or_default()),
            learning: self.learning,
        });
        if let Err(e) = bus.status.send_copy(*snapshot) {
            tracing::warn!("publishing a status snapshot: {e}");
        }
        self.snapshot_sequence += 1;
        self.interval_start_ns = now;
        self.interval_start_unix_ms = unix_ms();
        for h in &mut self.interval {
            h.reset();
        }
        self.interval_ticks = 0;
        self.interval_max_abs_error_m = 0.0;
        self.interval_sum_sq_error_m2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::ControllerKind;

    #[test]
    fn the_snapshots_name_the_controller_the_loop_ran_not_the_one_accepted() {
        let mut live = Live::default();
        assert_eq!(live.controller_name("hobdob"), "hobdob", "before any run: the configured one");
        live.start_run(0, 100_000, ControllerKind::Hob);
        assert_eq!(live.controller_name("hobdob"), "hob", "the run's first");
        let switched = TickRecord { controller: Some(ControllerKind::Pid), ..TickRecord::default() };
        live.tick(&switched, &TickTimes::default(), false);
        assert_eq!(live.controller_name("hobdob"), "pid", "the tick's");
        live.tick(&TickRecord { sequence: 1, ..TickRecord::default() }, &TickTimes::default(), false);
        assert_eq!(live.controller_name("hobdob"), "pid", "a record without one keeps the last");
    }
}
