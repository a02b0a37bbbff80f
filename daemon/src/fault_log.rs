//! The fault log of the telemetry thread: each fault as it begins and ends, with what led to it.
//! The loop itself cannot log; this reads its records.
//!
//! Never on the real-time thread.

use crate::record::{TickFlags, TickRecord, TickTimes};
use galfenol_bus::telemetry::unpack_events;

/// Logs each fault as it begins and ends, with what led to it (the loop itself cannot log).
#[derive(Debug, Default)]
pub struct FaultLog {
    last_good_tick: Option<u64>,
    /// Max wake lateness since the last good sample, ns.
    lateness_since_good_ns: u64,
    /// (cause, first tick) of the fault in progress.
    current: Option<(galfenol_bus::telemetry::FaultCause, u64)>,
}

impl FaultLog {
    pub fn tick(&mut self, t: &TickRecord, times: &TickTimes, scenario: &str, period_ns: u64) {
        let (reject, fault) = unpack_events(t.events);
        match (self.current, fault) {
            (None, Some(cause)) => {
                // The loop itself woke more than T/2 late while the samples were missing: its CPU
                // was taken away (a machine or hypervisor stall), and an I/O process sharing or
                // waiting for it could not run either.
                let loop_cpu_starved = self.lateness_since_good_ns > period_ns / 2;
                tracing::warn!(
                    scenario,
                    tick = t.sequence,
                    last_good_sample_tick = self.last_good_tick,
                    max_wake_lateness_since_us = self.lateness_since_good_ns / 1000,
                    loop_cpu_starved,
                    reject = reject.map(|r| r.name()),
                    "FAULT: {}; safe state (0 V) every tick{}",
                    cause.name(),
                    if loop_cpu_starved { " (the loop's own CPU was starved meanwhile: a machine stall)" } else { "" }
                );
                self.current = Some((cause, t.sequence));
            }
            (Some((cause, since)), None) => {
                tracing::warn!(scenario, tick = t.sequence, ticks_in_fault = t.sequence - since, "fault ({}) over: resuming", cause.name());
                self.current = None;
            }
            _ => {}
        }
        let lateness = times.lateness_ns;
        if t.flags & (TickFlags::STALE_SAMPLE | TickFlags::REJECTED_SAMPLE) == 0 {
            self.last_good_tick = Some(t.sequence);
            self.lateness_since_good_ns = lateness;
        } else {
            self.lateness_since_good_ns = self.lateness_since_good_ns.max(lateness);
        }
    }
}
