//! The fault log of the telemetry thread: each fault as it begins and ends, and, at its end, what
//! explains it. An I/O loss is explained only by evidence that the I/O side could not run: the
//! watcher saw the process exit, the process's own samples of the window were published late
//! (its own wake lateness, `published − sample instant`), or the hypervisor stole CPU time over
//! the window. The loop's own lateness is logged but explains nothing. A fault with no evidence
//! is logged as unexplained (at error level) and counted.
//!
//! A fault opens on the record the loop flagged `FAULT_BEGAN` and closes on the one it flagged
//! `RECOVERED` (or at the run's end): the loop's own events, never worked out again here.
//!
//! Never on the real-time thread; reads `/proc/stat` (through the injected `steal_ns`) only when
//! a window of bad ticks starts and when a fault ends.

use crate::record::{TickRecord, TickTimes, TraceFlags};
use galfenol_bus::telemetry::{FaultCause, unpack_events};

/// What explains a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Explanation {
    /// The I/O watcher saw the I/O process exit.
    IoExited,
    /// The samples were there but rejected.
    BadSamples,
    /// The control law itself: a following error beyond the limit, or a command held at the
    /// clamp too long (the I/O was fine).
    Control,
    /// The I/O process published its samples of the window this late (ns): it could not run.
    IoStalled(u64),
    /// The hypervisor stole this much CPU time (ns) over the window.
    Steal(u64),
    /// No evidence.
    Unexplained,
}

impl Explanation {
    pub fn name(self) -> &'static str {
        match self {
            Self::IoExited => "io_exited",
            Self::BadSamples => "bad_samples",
            Self::Control => "control",
            Self::IoStalled(_) => "io_stalled",
            Self::Steal(_) => "steal",
            Self::Unexplained => "unexplained",
        }
    }
}

/// The fault in progress and the evidence gathered for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Open {
    cause: FaultCause,
    since: u64,
    io_exited: bool,
}

/// Logs each fault as it begins and ends, with its explanation (the loop itself cannot log).
#[derive(Debug, Default)]
pub struct FaultLog {
    last_good_tick: Option<u64>,
    /// Since the last good sample: the loop's longest wake lateness, the I/O process's longest
    /// publish lateness, and the steal counter when the window began.
    loop_lateness_ns: u64,
    io_lateness_ns: u64,
    steal_at_window_ns: Option<u64>,
    current: Option<Open>,
    /// Faults that ended without evidence.
    pub unexplained: u64,
}

impl FaultLog {
    /// Feed one tick; `steal_ns` reads the steal counter (`galfenol_rt::system::steal_ns`);
    /// returns the explanation when a fault ends on this tick.
    pub fn tick(
        &mut self,
        t: &TickRecord,
        times: &TickTimes,
        scenario: &str,
        period_ns: u64,
        steal_ns: impl Fn() -> u64,
    ) -> Option<Explanation> {
        let (reject, fault) = unpack_events(t.events);
        let good = t.flags & (TraceFlags::STALE_SAMPLE | TraceFlags::REJECTED_SAMPLE) == 0;
        // Evidence of this tick counts for the window it belongs to (the backlog of a stalled
        // I/O process arrives, late, once it runs again).
        self.io_lateness_ns = self.io_lateness_ns.max(t.io_lateness_ns);
        self.loop_lateness_ns = self.loop_lateness_ns.max(times.lateness_ns);
        if !good && self.steal_at_window_ns.is_none() {
            self.steal_at_window_ns = Some(steal_ns());
        }
        let mut ended = None;
        let began = fault.filter(|_| t.flags & TraceFlags::FAULT_BEGAN != 0);
        if let Some(open) = self.current
            && (t.flags & TraceFlags::RECOVERED != 0 || began.is_some())
        {
            ended = Some(self.close(open, t.sequence, "fault over: resuming", scenario, period_ns, &steal_ns));
        }
        if let Some(cause) = began {
            {
                let io_exited = t.flags & TraceFlags::IO_EXITED != 0;
                let control = matches!(cause, FaultCause::FollowingError | FaultCause::Clamped);
                tracing::warn!(
                    scenario,
                    tick = t.sequence,
                    last_good_sample_tick = self.last_good_tick,
                    io_exited,
                    reject = reject.map(|r| r.name()),
                    following_error_um = t.signals.error_m() * 1e6,
                    "FAULT: {}; safe state (0 V) every tick ({})",
                    cause.name(),
                    if control {
                        "the law's output is not applied; it waits for `galfenol clear-fault`, whatever daemon.on_recovery says"
                    } else {
                        "explained when it ends"
                    }
                );
                self.current = Some(Open { cause, since: t.sequence, io_exited });
            }
        }
        if good && self.current.is_none() {
            self.last_good_tick = Some(t.sequence);
            self.loop_lateness_ns = 0;
            self.io_lateness_ns = 0;
            self.steal_at_window_ns = None;
        }
        ended
    }

    /// The run ended: a fault still open is closed and explained now.
    pub fn end_of_run(&mut self, last_tick: u64, scenario: &str, period_ns: u64, steal_ns: impl Fn() -> u64) -> Option<Explanation> {
        let open = self.current?;
        Some(self.close(open, last_tick, "fault lasted to the run's end", scenario, period_ns, &steal_ns))
    }

    fn close(&mut self, open: Open, tick: u64, what: &str, scenario: &str, period_ns: u64, steal_ns: &impl Fn() -> u64) -> Explanation {
        let stolen_ns = self.steal_at_window_ns.map_or(0, |at| steal_ns().saturating_sub(at));
        let explanation = if open.io_exited {
            Explanation::IoExited
        } else if open.cause == FaultCause::BadSamples {
            Explanation::BadSamples
        } else if matches!(open.cause, FaultCause::FollowingError | FaultCause::Clamped) {
            Explanation::Control
        } else if self.io_lateness_ns > period_ns / 2 {
            Explanation::IoStalled(self.io_lateness_ns)
        } else if stolen_ns > 0 {
            Explanation::Steal(stolen_ns)
        } else {
            Explanation::Unexplained
        };
        let unexplained = explanation == Explanation::Unexplained;
        self.unexplained += u64::from(unexplained);
        // One line, at error level when nothing explains the fault (tracing's levels are static).
        macro_rules! end_line {
            ($level:expr) => {
                tracing::event!(
                    $level,
                    scenario,
                    tick,
                    ticks_in_fault = tick - open.since,
                    max_io_lateness_us = self.io_lateness_ns / 1000,
                    steal_ms = stolen_ns / 1_000_000,
                    max_loop_lateness_us = self.loop_lateness_ns / 1000,
                    explained = explanation.name(),
                    "{what} ({}){}",
                    open.cause.name(),
                    if unexplained { ": no evidence that the I/O side could not run" } else { "" }
                )
            };
        }
        if unexplained {
            end_line!(tracing::Level::ERROR);
        } else {
            end_line!(tracing::Level::WARN);
        }
        self.current = None;
        self.loop_lateness_ns = 0;
        self.io_lateness_ns = 0;
        self.steal_at_window_ns = None;
        explanation
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::pack_events;

    const T: u64 = 100_000;

    /// Tick `k`; `fault`: in fault of that cause; `event`: the loop's FAULT_BEGAN/RECOVERED bits.
    fn tick_with(k: u64, good: bool, fault: Option<FaultCause>, event: u32, io_lateness_ns: u64) -> TickRecord {
        TickRecord {
            sequence: k,
            flags: event | if good { 0 } else { TraceFlags::STALE_SAMPLE } | if fault.is_some() { TraceFlags::FAULT } else { 0 },
            events: pack_events(None, fault),
            io_lateness_ns,
            ..TickRecord::default()
        }
    }

    /// Tick `k` with the events a supervisor would give a fault of ticks 13..18.
    fn tick(k: u64, good: bool, fault: Option<FaultCause>, io_lateness_ns: u64) -> TickRecord {
        let event = match k {
            13 => TraceFlags::FAULT_BEGAN,
            18 => TraceFlags::RECOVERED,
            _ => 0,
        };
        tick_with(k, good, fault, event, io_lateness_ns)
    }

    /// Ten good ticks, three missing ones, a fault of five ticks (the backlog of the missing
    /// samples arriving during it with `backlog_lateness_ns`), then good ticks again.
    fn episode(log: &mut FaultLog, backlog_lateness_ns: u64, steal: &std::cell::Cell<u64>, stolen_ns: u64) -> Vec<Explanation> {
        let times = TickTimes::default();
        let mut out = Vec::new();
        let mut feed = |t: TickRecord| out.extend(log.tick(&t, &times, "s", T, || steal.get()));
        for k in 0..10 {
            feed(tick(k, true, None, 20_000));
        }
        for k in 10..13 {
            feed(tick(k, false, None, 0));
        }
        steal.set(steal.get() + stolen_ns);
        for k in 13..18 {
            feed(tick(k, k >= 15, Some(FaultCause::IoLost), if k == 15 { backlog_lateness_ns } else { 20_000 }));
        }
        for k in 18..20 {
            feed(tick(k, true, None, 20_000));
        }
        out
    }

    #[test]
    fn a_loss_is_explained_only_by_evidence_from_the_io_side() {
        let steal = std::cell::Cell::new(0);
        let mut log = FaultLog::default();
        assert_eq!(episode(&mut log, 3_000_000, &steal, 0), vec![Explanation::IoStalled(3_000_000)]);
        assert_eq!(episode(&mut log, 20_000, &steal, 10_000_000), vec![Explanation::Steal(10_000_000)]);
        assert_eq!(log.unexplained, 0);
        // The loop's own lateness is no evidence: on time samples, no steal → unexplained.
        assert_eq!(episode(&mut log, 20_000, &steal, 0), vec![Explanation::Unexplained]);
        assert_eq!(log.unexplained, 1);
    }

    #[test]
    fn an_exit_and_bad_samples_explain_themselves_and_an_open_fault_closes_at_the_run_end() {
        let steal = || 0;
        let times = TickTimes::default();
        let mut log = FaultLog::default();
        let mut exited = tick_with(0, false, Some(FaultCause::IoLost), TraceFlags::FAULT_BEGAN, 0);
        exited.flags |= TraceFlags::IO_EXITED;
        assert_eq!(log.tick(&exited, &times, "s", T, steal), None);
        assert_eq!(log.end_of_run(5, "s", T, steal), Some(Explanation::IoExited));
        let mut bad = tick_with(0, false, Some(FaultCause::BadSamples), TraceFlags::FAULT_BEGAN, 0);
        bad.flags = TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT | TraceFlags::FAULT_BEGAN;
        log.tick(&bad, &times, "s", T, steal);
        assert_eq!(log.tick(&tick_with(1, true, None, TraceFlags::RECOVERED, 0), &times, "s", T, steal), Some(Explanation::BadSamples));
        assert_eq!(log.end_of_run(2, "s", T, steal), None, "nothing open");
        assert_eq!(log.unexplained, 0);
    }

    #[test]
    fn faults_open_and_close_on_the_loops_events_only() {
        let (steal, times) = (|| 0, TickTimes::default());
        let mut log = FaultLog::default();
        // A held fault (on_recovery = "hold"): good samples come back long before the clear.
        assert_eq!(log.tick(&tick_with(0, false, Some(FaultCause::IoLost), TraceFlags::FAULT_BEGAN, 0), &times, "s", T, steal), None);
        for k in 1..50 {
            assert_eq!(log.tick(&tick_with(k, true, Some(FaultCause::IoLost), 0, 0), &times, "s", T, steal), None, "tick {k}");
        }
        // A tick out of fault without the loop's RECOVERED does not end it either.
        assert_eq!(log.tick(&tick_with(50, true, None, 0, 0), &times, "s", T, steal), None);
        assert_eq!(log.tick(&tick_with(51, true, None, TraceFlags::RECOVERED, 0), &times, "s", T, steal), Some(Explanation::Unexplained));
        // A control fault right after a resume: the new fault's event closes nothing twice.
        let mut control = tick_with(60, true, Some(FaultCause::FollowingError), TraceFlags::FAULT_BEGAN, 0);
        control.flags |= TraceFlags::FAULT;
        assert_eq!(log.tick(&control, &times, "s", T, steal), None);
        assert_eq!(log.end_of_run(70, "s", T, steal), Some(Explanation::Control));
    }
}
