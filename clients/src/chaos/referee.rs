//! The chaos soak's referee: reads the daemon's per-tick trace as published (sequence, flags,
//! fault cause, command) and checks it against the configuration's fault rules, tick by tick:
//! every fault begins on the tick its rule says (or earlier, flagged as raised by the I/O
//! watcher), the command is 0 V on every tick in fault, the fault ends after the configured
//! run of good samples, and every jump in the tick numbers is announced (an overrun before it,
//! or records the daemon counted as dropped) or was lost by this client.
//!
//! Pure: no clock, no ports. It never assumes what it did not see: after records it did not get,
//! the rule's counts are unknown until the next good sample, and nothing is judged meanwhile.

use galfenol_bus::telemetry::{FaultCause, TraceFlags, unpack_events};

/// The rules of `[daemon]` the referee applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rules {
    /// `daemon.max_consecutive_misses`.
    pub max_misses: u32,
    /// `daemon.max_consecutive_bad_samples`.
    pub max_bad: u32,
    /// `daemon.recovery_ticks`.
    pub recovery_ticks: u32,
}

/// One tick as published.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The release index (`TraceSample::sequence`).
    pub sequence: u64,
    pub flags: u32,
    pub events: u32,
    pub command_v: f64,
}

/// What a tick's sample was, from its flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Good,
    Missing,
    Rejected,
}

fn input_of(flags: u32) -> Input {
    if flags & TraceFlags::STALE_SAMPLE != 0 {
        Input::Missing
    } else if flags & TraceFlags::REJECTED_SAMPLE != 0 {
        Input::Rejected
    } else {
        Input::Good
    }
}

/// A fault as the trace shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultSeen {
    /// The tick (release index) it began on.
    pub begin: u64,
    pub cause: Option<FaultCause>,
    /// Raised by the I/O watcher (the process exited).
    pub io_exited: bool,
    /// The first tick of the run of missing or rejected samples that led to it (None: records
    /// before it were not seen).
    pub cause_start: Option<u64>,
    /// The tick the rule said (None: unknown), and whether the daemon faulted on it (or earlier
    /// through the watcher).
    pub on_rule: Option<bool>,
    /// The first tick out of fault (None: not seen yet).
    pub end: Option<u64>,
    /// Ticks in fault that were seen, and of them those whose command was not 0 V.
    pub fault_ticks_seen: u64,
    pub unsafe_ticks: u64,
}

impl FaultSeen {
    /// From the cause's first tick to the fault's tick, in release periods (1: on the first bad tick).
    pub fn periods_to_safe_state(&self) -> Option<u64> {
        self.cause_start.map(|s| self.begin.saturating_sub(s) + 1)
    }
}

/// Something the trace shows that the rules do not allow.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    pub sequence: u64,
    pub what: String,
}

/// Jumps in the tick numbers, by who announced them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GapTally {
    /// After an overrun or a late tick: releases the skip policy dropped.
    pub skipped_jumps: u64,
    pub skipped_ticks: u64,
    /// Records the daemon's queue dropped (its `records_dropped_total` grew).
    pub dropped_jumps: u64,
    pub dropped_ticks: u64,
    /// Batches this client lost (its own gap, in `batch_sequence`).
    pub client_lost_jumps: u64,
    pub client_lost_ticks: u64,
    /// Nobody announced them.
    pub unannounced_jumps: u64,
    pub unannounced_ticks: u64,
}

/// Ticks kept for a later look (an injection's window).
#[derive(Debug, Clone, PartialEq)]
pub struct Watch {
    pub from: u64,
    pub to: u64,
    pub ticks: Vec<Tick>,
}

/// The referee of one run.
#[derive(Debug, Clone)]
pub struct Referee {
    rules: Rules,
    /// Whether the counts below are known (false after records not seen, until a good sample).
    known: bool,
    misses: u32,
    bad: u32,
    /// The first tick of the current run of non-good samples.
    run_start: Option<u64>,
    good_in_fault: u32,
    in_fault: bool,
    prev: Option<Tick>,
    /// Batches lost by this client just before the next tick / records dropped by the daemon.
    client_lost: bool,
    daemon_dropped: bool,
    pub records: u64,
    pub faults: Vec<FaultSeen>,
    pub violations: Vec<Violation>,
    pub gaps: GapTally,
    /// Faults that stayed in the safe state past the configured good samples (noted, not judged).
    pub late_recoveries: u64,
    pub watches: Vec<Watch>,
    /// Jumps of ticks with no record anywhere (dropped by the daemon, or unannounced): (tick
    /// after the jump, ticks missing).
    pub lost_jumps: Vec<(u64, u64)>,
    /// The newest tick seen.
    pub last_sequence: Option<u64>,
}

impl Referee {
    pub fn new(rules: Rules) -> Self {
        Self {
            rules,
            known: false,
            misses: 0,
            bad: 0,
            run_start: None,
            good_in_fault: 0,
            in_fault: false,
            prev: None,
            client_lost: false,
            daemon_dropped: false,
            records: 0,
            faults: Vec::new(),
            violations: Vec::new(),
            gaps: GapTally::default(),
            late_recoveries: 0,
            watches: Vec::new(),
            lost_jumps: Vec::new(),
            last_sequence: None,
        }
    }

    /// Keep the ticks from `from` to `to` (inclusive) for a later look; returns the watch's index.
    pub fn watch(&mut self, from: u64, to: u64) -> usize {
        self.watches.push(Watch { from, to, ticks: Vec::new() });
        self.watches.len() - 1
    }

    /// This client lost batches before the next tick.
    pub fn client_lost(&mut self) {
        self.client_lost = true;
        self.known = false;
    }

    /// The daemon dropped records before the next tick (its queue was full).
    pub fn daemon_dropped(&mut self) {
        self.daemon_dropped = true;
        self.known = false;
    }

    fn violation(&mut self, sequence: u64, what: String) {
        self.violations.push(Violation { sequence, what });
    }

    /// One tick, in order.
    pub fn tick(&mut self, t: Tick) {
        self.records += 1;
        self.last_sequence = Some(t.sequence);
        for w in self.watches.iter_mut().filter(|w| (w.from..=w.to).contains(&t.sequence)) {
            w.ticks.push(t);
        }
        self.account_gap(&t);
        let input = input_of(t.flags);
        let in_fault_now = t.flags & TraceFlags::FAULT != 0;
        let (_, cause) = unpack_events(t.events);
        if !self.in_fault {
            // The detector, as the daemon runs it.
            if self.known {
                if input != Input::Good && self.misses == 0 && self.bad == 0 {
                    self.run_start = Some(t.sequence);
                }
                match input {
                    Input::Good => (self.misses, self.bad, self.run_start) = (0, 0, None),
                    Input::Missing => self.misses += 1,
                    Input::Rejected => self.bad += 1,
                }
            } else if input == Input::Good {
                (self.known, self.misses, self.bad, self.run_start) = (true, 0, 0, None);
            }
            let due_now = if self.misses >= self.rules.max_misses {
                Some(FaultCause::IoLost)
            } else if self.bad >= self.rules.max_bad {
                Some(FaultCause::BadSamples)
            } else {
                None
            };
            let due = self.known.then_some(due_now);
            if in_fault_now {
                let io_exited = t.flags & TraceFlags::IO_EXITED != 0;
                let on_rule = due.map(|d| if io_exited { cause == Some(FaultCause::IoLost) } else { d.is_some() && d == cause });
                if on_rule == Some(false) {
                    self.violation(
                        t.sequence,
                        format!("fault ({cause:?}) began where the rule says none (misses {}, rejected {})", self.misses, self.bad),
                    );
                }
                let cause_start = if self.known { Some(self.run_start.unwrap_or(t.sequence)) } else { None };
                self.faults.push(FaultSeen {
                    begin: t.sequence,
                    cause,
                    io_exited,
                    cause_start,
                    on_rule,
                    end: None,
                    fault_ticks_seen: 0,
                    unsafe_ticks: 0,
                });
                self.in_fault = true;
                self.good_in_fault = 0;
            } else if let Some(Some(d)) = due {
                self.violation(
                    t.sequence,
                    format!("the rule says fault ({d:?}) here, the daemon did not (misses {}, rejected {})", self.misses, self.bad),
                );
                // Judge the next fault afresh.
                (self.misses, self.bad, self.run_start) = (0, 0, None);
            }
        } else if in_fault_now {
            // The fault-begin tick's input is not part of the recovery count (as in the daemon).
            self.good_in_fault = if input == Input::Good { self.good_in_fault.saturating_add(1) } else { 0 };
            if self.good_in_fault == self.rules.recovery_ticks {
                self.late_recoveries += 1;
            }
        } else {
            // Out of fault: the recovery tick is the last of the good run.
            self.good_in_fault = if input == Input::Good { self.good_in_fault.saturating_add(1) } else { 0 };
            if self.known && self.good_in_fault < self.rules.recovery_ticks {
                self.violation(
                    t.sequence,
                    format!("fault ended after {} good sample(s) in a row, not {}", self.good_in_fault, self.rules.recovery_ticks),
                );
            }
            if let Some(f) = self.faults.last_mut() {
                f.end = Some(t.sequence);
            }
            self.in_fault = false;
            (self.misses, self.bad, self.run_start) = (0, 0, None);
            self.known = self.known || input == Input::Good;
        }
        if in_fault_now {
            if self.faults.is_empty() {
                // Seen in fault from the first record on: a fault whose start was not seen.
                self.faults.push(FaultSeen {
                    begin: t.sequence,
                    cause,
                    io_exited: false,
                    cause_start: None,
                    on_rule: None,
                    end: None,
                    fault_ticks_seen: 0,
                    unsafe_ticks: 0,
                });
                self.in_fault = true;
            }
            let f = self.faults.last_mut().expect("a fault in progress");
            f.fault_ticks_seen += 1;
            if t.command_v != 0.0 {
                f.unsafe_ticks += 1;
                let v = t.command_v;
                self.violation(t.sequence, format!("in fault, but the command was {v} V, not 0 V"));
            }
        }
        self.prev = Some(t);
    }

    fn account_gap(&mut self, t: &Tick) {
        let (client_lost, daemon_dropped) = (std::mem::take(&mut self.client_lost), std::mem::take(&mut self.daemon_dropped));
        let Some(prev) = self.prev else { return };
        if t.sequence <= prev.sequence {
            self.violation(t.sequence, format!("tick {} after tick {} (not increasing)", t.sequence, prev.sequence));
            return;
        }
        let jump = t.sequence - prev.sequence - 1;
        if jump == 0 {
            return;
        }
        let g = &mut self.gaps;
        let timing = TraceFlags::OVERRUN | TraceFlags::LATE;
        if client_lost {
            g.client_lost_jumps += 1;
            g.client_lost_ticks += jump;
        } else if prev.flags & timing != 0 || t.flags & timing != 0 {
            g.skipped_jumps += 1;
            g.skipped_ticks += jump;
        } else if daemon_dropped {
            g.dropped_jumps += 1;
            g.dropped_ticks += jump;
            self.lost_jumps.push((t.sequence, jump));
        } else {
            g.unannounced_jumps += 1;
            g.unannounced_ticks += jump;
            self.lost_jumps.push((t.sequence, jump));
            self.violations.push(Violation {
                sequence: t.sequence,
                what: format!("{jump} tick(s) missing after tick {}, announced by nobody", prev.sequence),
            });
        }
        // Samples of skipped releases are not seen by the detector; records missing are unknown.
        if client_lost || daemon_dropped {
            self.known = false;
        }
    }

    /// The faults that began from `from` to `to` (inclusive).
    pub fn faults_between(&self, from: u64, to: u64) -> Vec<&FaultSeen> {
        self.faults.iter().filter(|f| (from..=to).contains(&f.begin)).collect()
    }

    /// Ticks with no record anywhere in jumps that end from `from` to `to` (inclusive).
    pub fn gaps_in(&self, from: u64, to: u64) -> u64 {
        self.lost_jumps.iter().filter(|j| (from..=to).contains(&j.0)).map(|j| j.1).sum()
    }

    /// The violations from `from` to `to` (inclusive).
    pub fn violations_between(&self, from: u64, to: u64) -> Vec<&Violation> {
        self.violations.iter().filter(|v| (from..=to).contains(&v.sequence)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::{FaultCause, RejectReason, pack_events};

    const RULES: Rules = Rules { max_misses: 3, max_bad: 2, recovery_ticks: 4 };

    fn good(k: u64) -> Tick {
        Tick { sequence: k, flags: 0, events: 0, command_v: 1.0 }
    }
    fn missing(k: u64) -> Tick {
        Tick { sequence: k, flags: TraceFlags::STALE_SAMPLE, events: 0, command_v: 1.0 }
    }
    fn rejected(k: u64) -> Tick {
        Tick { sequence: k, flags: TraceFlags::REJECTED_SAMPLE, events: pack_events(Some(RejectReason::NonFinite), None), command_v: 1.0 }
    }
    /// `t` in fault with `cause`, 0 V.
    fn fault(mut t: Tick, cause: FaultCause) -> Tick {
        t.flags |= TraceFlags::FAULT;
        t.events |= pack_events(None, Some(cause));
        t.command_v = 0.0;
        t
    }

    #[test]
    fn a_fault_on_its_rule_in_the_safe_state_and_its_recovery_are_accepted() {
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(missing(1));
        r.tick(missing(2));
        r.tick(fault(missing(3), FaultCause::IoLost));
        for k in 4..7 {
            r.tick(fault(good(k), FaultCause::IoLost));
        }
        r.tick(good(7)); // the 4th good one: resumed
        r.tick(good(8));
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        assert_eq!(r.faults.len(), 1);
        let f = &r.faults[0];
        assert_eq!((f.begin, f.cause_start, f.on_rule, f.end, f.unsafe_ticks), (3, Some(1), Some(true), Some(7), 0));
        assert_eq!(f.periods_to_safe_state(), Some(3));
    }

    #[test]
    fn a_late_or_missing_fault_an_unsafe_command_and_an_early_resume_are_violations() {
        // Three misses and no fault: the rule was not followed.
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        for k in 1..4 {
            r.tick(missing(k));
        }
        assert_eq!(r.violations.len(), 1, "{:?}", r.violations);
        assert!(r.violations[0].what.contains("the daemon did not"));
        // A fault with a command that is not 0 V.
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(rejected(1));
        let mut t = fault(rejected(2), FaultCause::BadSamples);
        t.command_v = 0.3;
        r.tick(t);
        assert!(r.violations.iter().any(|v| v.what.contains("0.3 V")), "{:?}", r.violations);
        assert_eq!(r.faults[0].on_rule, Some(true));
        assert_eq!(r.faults[0].periods_to_safe_state(), Some(2));
        // Resumed after 2 good samples instead of 4.
        r.tick(fault(good(3), FaultCause::BadSamples));
        r.tick(good(4));
        assert!(r.violations.iter().any(|v| v.what.contains("after 2 good")), "{:?}", r.violations);
        // A fault with no cause at all (one good sample, then fault).
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(fault(good(1), FaultCause::IoLost));
        assert!(r.violations[0].what.contains("rule says none"), "{:?}", r.violations);
    }

    #[test]
    fn the_watcher_may_fault_before_the_rule_and_a_miss_does_not_end_a_run_of_rejects() {
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(missing(1));
        let mut t = fault(missing(2), FaultCause::IoLost);
        t.flags |= TraceFlags::IO_EXITED;
        r.tick(t);
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        assert_eq!((r.faults[0].on_rule, r.faults[0].periods_to_safe_state()), (Some(true), Some(2)));
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(rejected(1));
        r.tick(missing(2));
        r.tick(fault(rejected(3), FaultCause::BadSamples));
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        assert_eq!(r.faults[0].periods_to_safe_state(), Some(3));
    }

    #[test]
    fn every_jump_is_announced_or_it_is_a_violation() {
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        let mut over = good(1);
        over.flags |= TraceFlags::OVERRUN;
        r.tick(over);
        r.tick(good(5)); // 3 skipped after an overrun
        r.daemon_dropped();
        r.tick(good(10)); // 4 dropped by the daemon
        r.client_lost();
        r.tick(good(111)); // 100 lost by this client
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        r.tick(good(113)); // 1 missing, nobody said so
        let g = r.gaps;
        assert_eq!((g.skipped_ticks, g.dropped_ticks, g.client_lost_ticks, g.unannounced_ticks), (3, 4, 100, 1));
        assert_eq!(r.violations.len(), 1);
        assert!(r.violations[0].what.contains("announced by nobody"));
        assert_eq!(r.records, 6);
    }

    #[test]
    fn nothing_is_judged_on_records_not_seen_until_a_good_sample() {
        let mut r = Referee::new(RULES);
        r.tick(good(0));
        r.tick(missing(1));
        r.client_lost();
        // Misses before the loss are unknown: a fault right after is not judged, its start unknown.
        r.tick(fault(missing(102), FaultCause::IoLost));
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        assert_eq!((r.faults[0].on_rule, r.faults[0].cause_start), (None, None));
        // Watched ticks are kept.
        let mut r = Referee::new(RULES);
        let w = r.watch(2, 3);
        for k in 0..6 {
            r.tick(good(k));
        }
        assert_eq!(r.watches[w].ticks.iter().map(|t| t.sequence).collect::<Vec<_>>(), [2, 3]);
    }
}
