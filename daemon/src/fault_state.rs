//! The fault supervisor of the real-time loop, as a pure state machine: fed one tick's input
//! (what arrived, whether the I/O process exited, whether an operator's clear arrived), it says
//! what the tick does (run the controller, under which command ceiling, or send the safe state),
//! which transition happened (a fault began, the run recovered) and what the clear got. After the
//! controller's step it judges the step's tracking error and clamping ([`FaultSupervisor::after_step`]):
//! a following error beyond the limit, or a command held at the clamp too long, faults at once.
//!
//! A fault latches (STYLE "A fault latches; a reset is an edge"): a following-error or clamp fault,
//! and every fault under `on_recovery = "hold"`, ends only with an operator's clear, and a clear is
//! accepted only while one is awaited and the I/O is healthy, otherwise refused with the reason;
//! it is never remembered for later.
//!
//! No clock, no ports, no allocation, no panics: the loop applies the decision; the rules live
//! here and are property-tested below.

use crate::intake::Input;
use galfenol_bus::telemetry::FaultCause;
use galfenol_settings::RecoveryPolicy;

/// Counts bad ticks in a row and says when to fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultDetector {
    max_misses: u32,
    max_bad: u32,
    misses_in_a_row: u32,
    bad_in_a_row: u32,
}

impl FaultDetector {
    /// `max_misses` ticks in a row without a sample → I/O lost; `max_bad` rejected samples in a
    /// row → bad samples. A missing tick does not end a run of rejected ones (and vice versa).
    pub fn new(max_misses: u32, max_bad: u32) -> Self {
        Self { max_misses: max_misses.max(1), max_bad: max_bad.max(1), misses_in_a_row: 0, bad_in_a_row: 0 }
    }

    pub fn reset(&mut self) {
        self.misses_in_a_row = 0;
        self.bad_in_a_row = 0;
    }

    /// Feed one tick; `Some(cause)` when the daemon must fault now.
    pub fn observe(&mut self, input: Input) -> Option<FaultCause> {
        match input {
            Input::Good => {
                self.reset();
                None
            }
            Input::Missing => {
                self.misses_in_a_row += 1;
                (self.misses_in_a_row >= self.max_misses).then_some(FaultCause::IoLost)
            }
            Input::Rejected(_) => {
                self.bad_in_a_row += 1;
                (self.bad_in_a_row >= self.max_bad).then_some(FaultCause::BadSamples)
            }
        }
    }
}

/// Counts good ticks after a fault until the I/O is healthy again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recovery {
    needed: u32,
    good_in_a_row: u32,
}

impl Recovery {
    pub fn new(needed: u32) -> Self {
        Self { needed: needed.max(1), good_in_a_row: 0 }
    }

    /// Feed one tick in fault; true once `needed` good ticks came in a row.
    pub fn observe(&mut self, input: Input) -> bool {
        self.good_in_a_row = if input == Input::Good { self.good_in_a_row.saturating_add(1) } else { 0 };
        self.good_in_a_row >= self.needed
    }

    pub fn reset(&mut self) {
        self.good_in_a_row = 0;
    }
}

/// The rules of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultRules {
    /// Fault (I/O lost) after this many ticks in a row without a sample.
    pub max_consecutive_misses: u32,
    /// Fault (bad samples) after this many rejected samples in a row.
    pub max_consecutive_bad_samples: u32,
    /// Good samples in a row that end a fault's I/O problem.
    pub recovery_ticks: u32,
    /// Resume by itself, or hold until an operator's clear.
    pub on_recovery: RecoveryPolicy,
    /// Ticks over which the command ceiling ramps back up after a fault (0: none).
    pub resume_ramp_ticks: u64,
    /// Fault (following error) when |x_d − y| of a good sample exceeds this, m.
    pub max_tracking_error_m: f64,
    /// Fault (clamped) after this many commands in a row at the command limit.
    pub max_clamped_ticks: u32,
}

/// Whether a fault of `cause` waits for an operator's clear whatever `on_recovery` says: a
/// following error or a command held at the clamp comes from the control law, not the I/O, and
/// resuming by itself would only repeat it.
pub fn latches(cause: FaultCause) -> bool {
    matches!(cause, FaultCause::FollowingError | FaultCause::Clamped)
}

/// What an operator's clear got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClearAnswer {
    /// The fault is cleared: the run resumes on this tick.
    Accepted,
    /// The loop is not in fault: nothing to clear.
    NotInFault,
    /// This fault ends by itself once the I/O is healthy (`on_recovery = "resume"`).
    ResumesByItself,
    /// The I/O is not healthy: the last missing or bad sample was at `last_bad_tick`, and
    /// `recovery_ticks` good ones in a row are needed.
    IoUnhealthy { last_bad_tick: u64 },
}

/// One tick, as the supervisor sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickInput {
    pub input: Input,
    /// The I/O watcher saw the process we hear from exit.
    pub io_exited: bool,
    /// An operator's clear arrived for this tick (it is answered on this tick, never kept).
    pub clear: bool,
}

/// What this tick does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Run the controller. `ceiling`: set the command ceiling to this fraction of the limit
    /// first (None: leave it); `ramping`: the tick is part of the resume ramp.
    Control { ceiling: Option<f64>, ramping: bool },
    /// Send the safe state (0 V); the controller does not run.
    SafeState { cause: FaultCause },
}

/// The decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub action: Action,
    /// A fault began on this tick (count it; a returning I/O process starts a new history).
    pub fault_began: Option<FaultCause>,
    /// The run resumed on this tick (reset the law: observers and DOB start afresh).
    pub recovered: bool,
    /// The answer to this tick's clear, if one arrived.
    pub clear: Option<ClearAnswer>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Normal,
    /// Resuming after a fault; `since` is the first resumed tick.
    Ramp {
        since: u64,
    },
    /// Safe state every tick; `last_bad_tick`: the newest tick without a good sample (or the
    /// fault's first).
    Fault {
        cause: FaultCause,
        last_bad_tick: u64,
    },
}

/// The fault/recovery/ramp state machine of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSupervisor {
    rules: FaultRules,
    detector: FaultDetector,
    recovery: Recovery,
    phase: Phase,
    clamped_in_a_row: u32,
    /// Whether the control faults (following error, clamp) are judged: once the loop has caught
    /// up after the start or a resume (`recovery_ticks` good samples in a row within half the
    /// following-error bound), or at the latest [`FaultSupervisor::catch_up_window`] ticks after
    /// it. A stage back from the safe state trails a reference that moved on, at full command:
    /// measured on the lab twin, up to 1.3 µm for 100 ms after a 0.6 s loss, crossing below the
    /// bound and above it again on the way, and 100 commands in a row at the clamp.
    following_armed: bool,
    /// Good samples in a row within half the bound, while not armed.
    caught_up_ticks: u32,
    /// Ticks judged since the start or the last resume (saturating).
    since_resume: u32,
}

impl FaultSupervisor {
    pub fn new(rules: FaultRules) -> Self {
        Self {
            rules,
            detector: FaultDetector::new(rules.max_consecutive_misses, rules.max_consecutive_bad_samples),
            recovery: Recovery::new(rules.recovery_ticks),
            phase: Phase::Normal,
            clamped_in_a_row: 0,
            following_armed: false,
            caught_up_ticks: 0,
            since_resume: 0,
        }
    }

    /// The cause of the fault in progress.
    pub fn fault(&self) -> Option<FaultCause> {
        match self.phase {
            Phase::Fault { cause, .. } => Some(cause),
            _ => None,
        }
    }

    /// Decide tick `k`.
    pub fn on_tick(&mut self, k: u64, t: TickInput) -> Decision {
        let mut fault_began = None;
        let mut recovered = false;
        let mut clear = t.clear.then_some(ClearAnswer::NotInFault);
        match self.phase {
            Phase::Normal | Phase::Ramp { .. } => {
                let cause = if t.io_exited { Some(FaultCause::IoLost) } else { self.detector.observe(t.input) };
                if let Some(cause) = cause {
                    self.enter_fault(cause, k);
                    fault_began = Some(cause);
                }
            }
            Phase::Fault { cause, last_bad_tick } => {
                let healthy = self.recovery.observe(t.input) && !t.io_exited;
                let last_bad_tick = if t.input == Input::Good && !t.io_exited { last_bad_tick } else { k };
                self.phase = Phase::Fault { cause, last_bad_tick };
                let awaits_clear = self.rules.on_recovery == RecoveryPolicy::Hold || latches(cause);
                let resume = if !awaits_clear {
                    clear = t.clear.then_some(ClearAnswer::ResumesByItself);
                    healthy
                } else if t.clear {
                    clear = Some(if healthy { ClearAnswer::Accepted } else { ClearAnswer::IoUnhealthy { last_bad_tick } });
                    healthy
                } else {
                    false
                };
                if resume {
                    self.detector.reset();
                    self.clamped_in_a_row = 0;
                    (self.following_armed, self.caught_up_ticks, self.since_resume) = (false, 0, 0);
                    recovered = true;
                    self.phase = if self.rules.resume_ramp_ticks > 0 { Phase::Ramp { since: k } } else { Phase::Normal };
                }
            }
        }
        let action = match self.phase {
            Phase::Fault { cause, .. } => Action::SafeState { cause },
            Phase::Normal => Action::Control { ceiling: None, ramping: false },
            Phase::Ramp { since } => {
                let done = k.saturating_sub(since) + 1;
                if done >= self.rules.resume_ramp_ticks {
                    self.phase = Phase::Normal;
                    Action::Control { ceiling: Some(1.0), ramping: false }
                } else {
                    Action::Control { ceiling: Some(done as f64 / self.rules.resume_ramp_ticks as f64), ramping: true }
                }
            }
        };
        Decision { action, fault_began, recovered, clear }
    }

    fn enter_fault(&mut self, cause: FaultCause, k: u64) {
        self.phase = Phase::Fault { cause, last_bad_tick: k };
        self.recovery.reset();
        self.clamped_in_a_row = 0;
    }

    /// The most ticks after the start or a resume before the control faults are judged whether
    /// or not the loop has caught up: four resume ramps (at least four `recovery_ticks`), 200 ms
    /// at the shipped 50 ms ramp and 10 kHz. A law that diverges after a resume faults after it.
    pub fn catch_up_window(&self) -> u64 {
        4 * self.rules.resume_ramp_ticks.max(u64::from(self.rules.recovery_ticks))
    }

    /// Judge tick `k`'s controller step (run under `Action::Control`): `error_m` is x_d − y of a
    /// good sample (None: no good sample, or a kind that tracks no reference), `clamped` whether
    /// its command was clipped. `Some(cause)`: the loop faults now and sends the safe state in
    /// place of this step's command. Not judged while the ceiling ramps back up after a fault
    /// (the stage is returning to the reference under a lowered limit).
    pub fn after_step(&mut self, k: u64, error_m: Option<f64>, clamped: bool) -> Option<FaultCause> {
        if !matches!(self.phase, Phase::Normal) {
            self.clamped_in_a_row = 0;
            return None;
        }
        let beyond = |e: f64| e.is_nan() || e.abs() > self.rules.max_tracking_error_m;
        self.since_resume = self.since_resume.saturating_add(1);
        if !self.following_armed {
            let caught_up = error_m.is_some_and(|e| e.abs() <= 0.5 * self.rules.max_tracking_error_m);
            self.caught_up_ticks = if caught_up { self.caught_up_ticks.saturating_add(1) } else { 0 };
            self.following_armed =
                self.caught_up_ticks >= self.rules.recovery_ticks.max(1) || u64::from(self.since_resume) > self.catch_up_window();
        }
        self.clamped_in_a_row = if clamped && self.following_armed { self.clamped_in_a_row.saturating_add(1) } else { 0 };
        // A NaN error (a diverged law) is a following error too, armed or not.
        let cause = if error_m.is_some_and(|e| e.is_nan() || (self.following_armed && beyond(e))) {
            Some(FaultCause::FollowingError)
        } else if self.clamped_in_a_row >= self.rules.max_clamped_ticks.max(1) {
            Some(FaultCause::Clamped)
        } else {
            None
        };
        if let Some(cause) = cause {
            self.enter_fault(cause, k);
        }
        cause
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::RejectReason;
    use proptest::prelude::*;

    fn rules(on_recovery: RecoveryPolicy) -> FaultRules {
        FaultRules {
            max_consecutive_misses: 3,
            max_consecutive_bad_samples: 2,
            recovery_ticks: 4,
            on_recovery,
            resume_ramp_ticks: 5,
            max_tracking_error_m: 1e-6,
            max_clamped_ticks: 3,
        }
    }

    fn tick(input: Input) -> TickInput {
        TickInput { input, io_exited: false, clear: false }
    }

    #[test]
    fn faults_after_the_configured_run_of_bad_ticks() {
        let mut d = FaultDetector::new(2, 3);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(Input::Good), None);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(Input::Missing), Some(FaultCause::IoLost), "two misses in a row");
        d.reset();
        let bad = Input::Rejected(RejectReason::NonFinite);
        assert_eq!(d.observe(bad), None);
        assert_eq!(d.observe(Input::Missing), None);
        assert_eq!(d.observe(bad), None);
        assert_eq!(d.observe(bad), Some(FaultCause::BadSamples), "three rejected, a miss between them does not reset");
    }

    #[test]
    fn recovery_needs_good_ticks_in_a_row() {
        let mut r = Recovery::new(3);
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Missing));
        assert!(!r.observe(Input::Good));
        assert!(!r.observe(Input::Good));
        assert!(r.observe(Input::Good));
    }

    #[test]
    fn a_fault_its_recovery_and_the_ramp() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        let mut k = 0;
        let mut step = |s: &mut FaultSupervisor, input| {
            let d = s.on_tick(k, tick(input));
            k += 1;
            d
        };
        for _ in 0..2 {
            assert_eq!(step(&mut s, Input::Missing).action, Action::Control { ceiling: None, ramping: false });
        }
        let d = step(&mut s, Input::Missing);
        assert_eq!(d.fault_began, Some(FaultCause::IoLost));
        assert_eq!(d.action, Action::SafeState { cause: FaultCause::IoLost });
        for _ in 0..3 {
            assert!(matches!(step(&mut s, Input::Good).action, Action::SafeState { .. }));
        }
        let d = step(&mut s, Input::Good);
        assert!(d.recovered);
        assert_eq!(d.action, Action::Control { ceiling: Some(0.2), ramping: true });
        for i in 2..5 {
            assert_eq!(step(&mut s, Input::Good).action, Action::Control { ceiling: Some(i as f64 / 5.0), ramping: true });
        }
        assert_eq!(step(&mut s, Input::Good).action, Action::Control { ceiling: Some(1.0), ramping: false });
        assert_eq!(step(&mut s, Input::Good).action, Action::Control { ceiling: None, ramping: false });
    }

    #[test]
    fn a_clear_is_an_edge_accepted_only_while_awaited_and_healthy() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Hold));
        let t = |input, clear| TickInput { input, io_exited: false, clear };
        assert_eq!(s.on_tick(0, t(Input::Good, true)).clear, Some(ClearAnswer::NotInFault), "nothing to clear");
        let d = s.on_tick(1, TickInput { io_exited: true, ..t(Input::Good, false) });
        assert_eq!(d.fault_began, Some(FaultCause::IoLost), "the watcher's word faults at once");
        // Cleared while the I/O is unhealthy: refused, with the last bad tick, and not kept.
        let d = s.on_tick(2, t(Input::Missing, true));
        assert_eq!(d.clear, Some(ClearAnswer::IoUnhealthy { last_bad_tick: 2 }));
        assert!(!d.recovered);
        for k in 3..30 {
            let d = s.on_tick(k, t(Input::Good, false));
            assert!(!d.recovered, "a refused clear is never applied later (tick {k})");
            assert_eq!(d.action, Action::SafeState { cause: FaultCause::IoLost });
        }
        // Healthy for 27 ticks now: a new clear is accepted on its tick.
        let d = s.on_tick(30, t(Input::Good, true));
        assert_eq!(d.clear, Some(ClearAnswer::Accepted));
        assert!(d.recovered);
        assert!(matches!(d.action, Action::Control { .. }));
    }

    #[test]
    fn under_resume_an_io_fault_needs_no_clear_and_says_so() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        s.on_tick(0, TickInput { input: Input::Good, io_exited: true, clear: false });
        let d = s.on_tick(1, TickInput { input: Input::Good, io_exited: false, clear: true });
        assert_eq!(d.clear, Some(ClearAnswer::ResumesByItself));
        assert!(!d.recovered);
    }

    #[test]
    fn a_following_error_faults_at_once_and_latches_even_under_resume() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        assert_eq!(s.on_tick(0, tick(Input::Good)).action, Action::Control { ceiling: None, ramping: false });
        // Armed once caught up: recovery_ticks (4) good samples within half the bound.
        for k in 0..4 {
            assert_eq!(s.after_step(k, Some(0.4e-6), false), None);
        }
        assert_eq!(s.after_step(4, Some(0.9e-6), false), None, "within the limit");
        assert_eq!(s.after_step(5, Some(-1.1e-6), false), Some(FaultCause::FollowingError), "beyond it, either sign");
        for k in 1..40 {
            let d = s.on_tick(k, tick(Input::Good));
            assert_eq!(d.action, Action::SafeState { cause: FaultCause::FollowingError }, "latched (tick {k})");
            assert!(!d.recovered);
        }
        let d = s.on_tick(40, TickInput { input: Input::Good, io_exited: false, clear: true });
        assert_eq!(d.clear, Some(ClearAnswer::Accepted));
        assert!(d.recovered);
        // A diverged law's NaN error faults too; not while the ceiling ramps back up.
        assert_eq!(s.after_step(40, Some(f64::NAN), true), None, "ramping: not judged");
        let mut k = 41;
        while matches!(s.on_tick(k, tick(Input::Good)).action, Action::Control { ramping: true, .. }) {
            k += 1;
        }
        assert_eq!(s.after_step(k, Some(f64::NAN), false), Some(FaultCause::FollowingError));
    }

    #[test]
    fn after_a_resume_the_following_error_is_judged_once_the_loop_has_caught_up() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        s.on_tick(0, tick(Input::Good));
        assert_eq!(s.after_step(0, Some(0.0), false), None);
        // Three missing samples: I/O lost; four good ones: it resumes and ramps.
        for k in 1..=3 {
            s.on_tick(k, tick(Input::Missing));
        }
        assert_eq!(s.fault(), Some(FaultCause::IoLost));
        let mut k = 4;
        loop {
            let d = s.on_tick(k, tick(Input::Good));
            k += 1;
            if matches!(d.action, Action::Control { ramping: false, .. }) {
                break;
            }
        }
        // Back from the safe state, the stage trails the reference, crossing below the bound and
        // above it again on the way: not a following error yet.
        for e in [1.4e-6, 0.9e-6, 0.3e-6, 1.2e-6, 0.4e-6, 0.4e-6, 0.4e-6, 1.3e-6] {
            assert_eq!(s.after_step(k, Some(e), false), None, "catching up (tick {k})");
            k += 1;
        }
        for _ in 0..4 {
            assert_eq!(s.after_step(k, Some(0.5e-6), false), None, "caught up: armed after four");
            k += 1;
        }
        assert_eq!(s.after_step(k, Some(1.2e-6), false), Some(FaultCause::FollowingError));
        // A NaN (a diverged law) faults armed or not.
        let mut fresh = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        fresh.on_tick(0, tick(Input::Good));
        assert_eq!(fresh.after_step(0, Some(f64::NAN), false), Some(FaultCause::FollowingError));
    }

    #[test]
    fn a_command_held_at_the_clamp_faults_after_the_configured_run() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        s.on_tick(0, tick(Input::Good));
        // Catching up from the start: clamped commands are not counted until armed.
        for k in 0..6 {
            assert_eq!(s.after_step(k, Some(0.8e-6), true), None, "catching up at the clamp (tick {k})");
        }
        for k in 6..10 {
            assert_eq!(s.after_step(k, Some(0.1e-6), false), None);
        }
        assert_eq!(s.after_step(10, None, true), None);
        assert_eq!(s.after_step(11, None, true), None);
        assert_eq!(s.after_step(12, None, false), None, "an unclamped tick ends the run");
        assert_eq!(s.after_step(13, None, true), None);
        assert_eq!(s.after_step(14, Some(0.0), true), None);
        assert_eq!(s.after_step(15, None, true), Some(FaultCause::Clamped), "three in a row");
        assert_eq!(s.fault(), Some(FaultCause::Clamped));
        assert!(latches(FaultCause::Clamped) && !latches(FaultCause::IoLost));
    }

    #[test]
    fn a_loop_that_never_catches_up_is_judged_after_the_catch_up_window() {
        let mut s = FaultSupervisor::new(rules(RecoveryPolicy::Resume));
        s.on_tick(0, tick(Input::Good));
        let window = s.catch_up_window();
        assert_eq!(window, 20, "four ramps of 5 ticks");
        let mut k = 0;
        let faulted = loop {
            if let Some(cause) = s.after_step(k, Some(0.9e-6), true) {
                break (k, cause);
            }
            k += 1;
            assert!(k < 100, "never faulted");
        };
        // Armed on the window's last tick, then three clamped commands in a row.
        assert_eq!(faulted, (window + 2, FaultCause::Clamped));
    }

    fn any_input() -> impl Strategy<Value = (Input, bool, bool)> {
        (
            prop_oneof![
                6 => Just(Input::Good),
                2 => Just(Input::Missing),
                1 => Just(Input::Rejected(RejectReason::NonFinite)),
            ],
            proptest::bool::weighted(0.01),
            proptest::bool::weighted(0.02),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(
            std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2048)
        ))]

        /// Whatever the inputs: the controller never runs in fault; a fault begins exactly when
        /// the detector's run of bad ticks reaches its limit or the process exits; a recovery
        /// needs `recovery_ticks` good ticks in a row (and, holding, a clear on that very tick:
        /// a clear is an edge, never kept); the ceiling after a recovery rises strictly to 1 over `resume_ramp_ticks`.
        #[test]
        fn supervisor_invariants(
            ticks in proptest::collection::vec(any_input(), 1..400),
            hold in any::<bool>(),
            max_misses in 1u32..5,
            max_bad in 1u32..5,
            recovery_ticks in 1u32..6,
            ramp in 0u64..8,
        ) {
            let rules = FaultRules {
                max_consecutive_misses: max_misses,
                max_consecutive_bad_samples: max_bad,
                recovery_ticks,
                on_recovery: if hold { RecoveryPolicy::Hold } else { RecoveryPolicy::Resume },
                resume_ramp_ticks: ramp,
                max_tracking_error_m: 1e-6,
                max_clamped_ticks: 10,
            };
            let mut s = FaultSupervisor::new(rules);
            let mut reference = FaultDetector::new(max_misses, max_bad);
            let (mut in_fault, mut good_in_a_row) = (false, 0u32);
            let mut last_ceiling: Option<f64> = None;
            for (k, &(input, exited, clear)) in ticks.iter().enumerate() {
                let d = s.on_tick(k as u64, TickInput { input, io_exited: exited, clear });
                if !in_fault {
                    let expected = if exited { Some(FaultCause::IoLost) } else { reference.observe(input) };
                    prop_assert_eq!(d.fault_began, expected);
                    prop_assert!(!d.recovered);
                    if expected.is_some() {
                        in_fault = true;
                        good_in_a_row = 0;
                        last_ceiling = None;
                    }
                } else {
                    prop_assert_eq!(d.fault_began, None);
                    good_in_a_row = if input == Input::Good { good_in_a_row + 1 } else { 0 };
                    let healthy = good_in_a_row >= recovery_ticks && !exited;
                    let may = healthy && (!hold || clear);
                    prop_assert_eq!(d.recovered, may);
                    // A clear is answered on its tick: accepted exactly when it resumes the run.
                    if clear {
                        prop_assert_eq!(d.clear == Some(ClearAnswer::Accepted), hold && healthy);
                    }
                    if may {
                        in_fault = false;
                        reference.reset();
                    }
                }
                match d.action {
                    Action::SafeState { .. } => prop_assert!(in_fault, "safe state only in fault"),
                    Action::Control { ceiling, ramping } => {
                        prop_assert!(!in_fault, "the controller never runs in fault");
                        if let Some(c) = ceiling {
                            prop_assert!(c > 0.0 && c <= 1.0);
                            if let Some(last) = last_ceiling {
                                prop_assert!(c > last, "the ramp rises");
                            }
                            prop_assert_eq!(ramping, c < 1.0);
                            last_ceiling = if c < 1.0 { Some(c) } else { None };
                        } else {
                            prop_assert!(!ramping);
                        }
                    }
                }
                prop_assert_eq!(s.fault().is_some(), in_fault);
            }
        }
    }
}
