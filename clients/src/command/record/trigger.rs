//! `galfenol record --trigger`: what fires the trigger, and the window around it: which traced
//! ticks to write (the last `--pre-s` of the run when the trigger fires, then `--post-s` after
//! it) and when the recording is complete.
//!
//! Pure: fed one sample at a time, it says what to do with it; it never writes, reads the bus or
//! the clock. Before the trigger it holds at most the pre-trigger window of the current run (a
//! new run empties it: sequence numbers of different runs are never compared).

use crate::exit::BadInput;
use galfenol_bus::telemetry::{TraceFlags, TraceSample};
use std::collections::VecDeque;

/// What starts a triggered recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trigger {
    /// |error| above this, µm.
    ErrorAbove { um: f64 },
    /// A tick that ended past the next release.
    Overrun,
    /// A command clamped to the DAC range.
    Clamped,
    /// A tick in fault (safe state).
    Fault,
}

impl Trigger {
    /// `error-um=X` (X > 0), `overrun`, `clamped` or `fault`.
    pub fn parse(s: &str) -> Result<Self, BadInput> {
        match s {
            "overrun" => Ok(Self::Overrun),
            "clamped" => Ok(Self::Clamped),
            "fault" => Ok(Self::Fault),
            _ => s
                .strip_prefix("error-um=")
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v > 0.0)
                .map(|um| Self::ErrorAbove { um })
                .ok_or_else(|| BadInput(format!("--trigger: \"{s}\" is not one of error-um=X (X > 0), overrun, clamped, fault"))),
        }
    }

    pub fn fires(&self, s: &TraceSample) -> bool {
        match self {
            Self::ErrorAbove { um } => s.signals.error_m().abs() * 1e6 > *um,
            Self::Overrun => s.flags & TraceFlags::OVERRUN != 0,
            Self::Clamped => s.flags & TraceFlags::CLAMPED != 0,
            Self::Fault => s.flags & TraceFlags::FAULT != 0,
        }
    }
}

/// A traced tick held before the trigger, with what its row needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Held {
    pub run_id: u32,
    /// Its run's control period, s.
    pub period_s: f64,
    pub sample: TraceSample,
}

/// What to do with one traced tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Take {
    /// Before the trigger: held in the pre-trigger window, written only if the trigger fires
    /// while it is still in it.
    Hold,
    /// The trigger fired on this tick: write these, the pre-trigger window up to and including
    /// this tick, oldest first.
    Fired(VecDeque<Held>),
    /// After the trigger, within the post-trigger window: write it.
    Write,
    /// Past the post-trigger window, or a new run began: the recording is complete.
    Done,
}

/// The trigger and its window (`pre_s` before, `post_s` after, in s of the run's time, sequence ×
/// period).
#[derive(Debug, Clone)]
pub struct TriggerWindow {
    trigger: Trigger,
    pre_s: f64,
    post_s: f64,
    /// Before the trigger: ticks of one run, oldest first, none more than `pre_s` before the
    /// newest.
    pre: VecDeque<Held>,
    /// After the trigger: the run time after which the recording is complete, s.
    post_until_s: Option<f64>,
    fired_at: Option<(u32, u64)>,
}

impl TriggerWindow {
    pub fn new(trigger: Trigger, pre_s: f64, post_s: f64) -> Self {
        Self { trigger, pre_s, post_s, pre: VecDeque::new(), post_until_s: None, fired_at: None }
    }

    /// Take tick `s` of run `run_id` (control period `period_s`).
    pub fn take(&mut self, run_id: u32, period_s: f64, s: &TraceSample) -> Take {
        if let Some(until_s) = self.post_until_s {
            // The post window is the fired run's time: a new run ends it (its sequence numbers
            // start again and would keep the recording going into it).
            let other_run = self.fired_at.is_some_and(|(fired_run, _)| fired_run != run_id);
            return if other_run || s.sequence as f64 * period_s > until_s { Take::Done } else { Take::Write };
        }
        // A new run: the previous run's ticks go (their sequence numbers are not this run's).
        if self.pre.back().is_some_and(|p| p.run_id != run_id) {
            self.pre.clear();
        }
        self.pre.push_back(Held { run_id, period_s, sample: *s });
        while self.pre.front().is_some_and(|p| s.sequence.saturating_sub(p.sample.sequence) as f64 * period_s > self.pre_s) {
            self.pre.pop_front();
        }
        if !self.trigger.fires(s) {
            return Take::Hold;
        }
        self.fired_at = Some((run_id, s.sequence));
        self.post_until_s = Some(s.sequence as f64 * period_s + self.post_s);
        Take::Fired(std::mem::take(&mut self.pre))
    }

    /// (run, tick) the trigger fired at, once it has.
    pub fn fired_at(&self) -> Option<(u32, u64)> {
        self.fired_at
    }

    /// The ticks held before the trigger, oldest first.
    #[cfg(test)]
    fn held(&self) -> &VecDeque<Held> {
        &self.pre
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::telemetry::TickSignals;

    /// Periods and windows in exact binary fractions, so "within the window" has no rounding.
    const PERIOD_S: f64 = 0.25;

    fn tick(sequence: u64) -> TraceSample {
        TraceSample { sequence, ..TraceSample::default() }
    }

    fn firing(sequence: u64) -> TraceSample {
        TraceSample { sequence, flags: TraceFlags::OVERRUN, ..TraceSample::default() }
    }

    fn sequences(held: &VecDeque<Held>) -> Vec<(u32, u64)> {
        held.iter().map(|h| (h.run_id, h.sample.sequence)).collect()
    }

    fn fired(take: Take) -> Vec<(u32, u64)> {
        match take {
            Take::Fired(held) => sequences(&held),
            other => panic!("expected the trigger to fire, got {other:?}"),
        }
    }

    #[test]
    fn triggers_parse_and_fire_on_their_flag_or_threshold() {
        assert_eq!(Trigger::parse("error-um=0.05").unwrap(), Trigger::ErrorAbove { um: 0.05 });
        assert_eq!(Trigger::parse("overrun").unwrap(), Trigger::Overrun);
        for bad in ["error-um=0", "error-um=-1", "error-um=nan", "error-um=", "late", ""] {
            let e = Trigger::parse(bad).unwrap_err();
            assert!(e.0.contains("is not one of error-um=X (X > 0), overrun, clamped, fault"), "{bad}: {e}");
        }
        let error = |m| TraceSample { signals: TickSignals { reference_m: m, ..TickSignals::default() }, ..TraceSample::default() };
        assert!(Trigger::ErrorAbove { um: 0.05 }.fires(&error(-0.06e-6)));
        assert!(!Trigger::ErrorAbove { um: 0.05 }.fires(&error(0.04e-6)));
        let flagged = |f| TraceSample { flags: f, ..TraceSample::default() };
        assert!(Trigger::Clamped.fires(&flagged(TraceFlags::CLAMPED)));
        assert!(Trigger::Fault.fires(&flagged(TraceFlags::FAULT)));
        assert!(!Trigger::Fault.fires(&flagged(TraceFlags::CLAMPED | TraceFlags::OVERRUN)));
    }

    #[test]
    fn the_pre_trigger_window_holds_up_to_pre_s_and_no_more() {
        // pre_s 1 s at 0.25 s a tick: the newest tick and the 4 before it (1 s back, inclusive).
        let mut w = TriggerWindow::new(Trigger::Overrun, 1.0, 0.5);
        for k in 0..3 {
            assert_eq!(w.take(1, PERIOD_S, &tick(k)), Take::Hold);
        }
        assert_eq!(sequences(w.held()), [(1, 0), (1, 1), (1, 2)], "fewer than the window: all kept");
        for k in 3..100 {
            assert_eq!(w.take(1, PERIOD_S, &tick(k)), Take::Hold);
            assert!(w.held().len() <= 5, "tick {k}: {} held", w.held().len());
        }
        assert_eq!(sequences(w.held()), [(1, 95), (1, 96), (1, 97), (1, 98), (1, 99)]);
        assert_eq!(fired(w.take(1, PERIOD_S, &firing(100))), [(1, 96), (1, 97), (1, 98), (1, 99), (1, 100)]);
        assert_eq!(w.fired_at(), Some((1, 100)));
        // A zero window keeps only the tick that fires.
        let mut w = TriggerWindow::new(Trigger::Overrun, 0.0, 0.0);
        w.take(1, PERIOD_S, &tick(0));
        assert_eq!(fired(w.take(1, PERIOD_S, &firing(1))), [(1, 1)]);
    }

    #[test]
    fn a_trigger_mid_batch_writes_the_window_then_the_post_window_then_is_done() {
        // One batch of ticks 10..30, the trigger firing on 15: 12..=15 written at once (pre_s
        // 0.75 s = 3 ticks back), then 16..=17 (post_s 0.5 s), then done at 18.
        let mut w = TriggerWindow::new(Trigger::Overrun, 0.75, 0.5);
        let batch: Vec<TraceSample> = (10..30).map(|k| if k == 15 { firing(k) } else { tick(k) }).collect();
        let takes: Vec<Take> = batch.iter().map(|s| w.take(7, PERIOD_S, s)).collect();
        assert!(takes[..5].iter().all(|t| *t == Take::Hold));
        assert_eq!(fired(takes[5].clone()), [(7, 12), (7, 13), (7, 14), (7, 15)]);
        assert_eq!(takes[6..8], [Take::Write, Take::Write]);
        assert_eq!(takes[8], Take::Done);
        assert_eq!(w.fired_at(), Some((7, 15)));
        // Once fired, a tick that would fire again is just a tick of the post window.
        let mut w = TriggerWindow::new(Trigger::Overrun, 0.0, 1.0);
        fired(w.take(1, PERIOD_S, &firing(0)));
        assert_eq!(w.take(1, PERIOD_S, &firing(1)), Take::Write);
        assert_eq!(w.fired_at(), Some((1, 0)));
    }

    #[test]
    fn a_new_run_empties_the_window_of_the_previous_runs_ticks() {
        // Regression: the window once subtracted sequence numbers across runs
        // (`s.sequence - p.sequence`), which underflows when a new run starts at tick 0 while the
        // window holds the previous run's ticks 1000.., and mixes the runs when the new run's
        // first tick seen is within the window of the old ticks' numbers.
        let mut w = TriggerWindow::new(Trigger::Overrun, 1.0, 0.5);
        for k in 1000..1010 {
            w.take(1, PERIOD_S, &tick(k));
        }
        assert_eq!(w.take(2, PERIOD_S, &tick(0)), Take::Hold);
        assert_eq!(sequences(w.held()), [(2, 0)], "run 1's ticks must not stay in run 2's window");
        assert_eq!(fired(w.take(2, PERIOD_S, &firing(1))), [(2, 0), (2, 1)]);

        let mut w = TriggerWindow::new(Trigger::Overrun, 1.0, 0.5);
        for k in 1000..1010 {
            w.take(1, PERIOD_S, &tick(k));
        }
        // Run 2 seen first at a tick number run 1 also had (this recorder lost run 2's start).
        assert_eq!(fired(w.take(2, PERIOD_S, &firing(1009))), [(2, 1009)], "run 1's 1005..=1009 are not run 2's");
    }

    #[test]
    fn a_gap_in_sequence_numbers_is_measured_in_ticks_not_samples() {
        // The window is run time (sequence × period): after a jump of 10 ticks, the held ticks
        // from before it are more than pre_s old and go, however few samples are held.
        let mut w = TriggerWindow::new(Trigger::Overrun, 1.0, 0.5);
        for k in 0..3 {
            w.take(1, PERIOD_S, &tick(k));
        }
        w.take(1, PERIOD_S, &tick(12));
        assert_eq!(sequences(w.held()), [(1, 12)]);
        w.take(1, PERIOD_S, &tick(14));
        assert_eq!(fired(w.take(1, PERIOD_S, &firing(16))), [(1, 12), (1, 14), (1, 16)]);
        // After the trigger, a jump past the post window ends the recording at once.
        assert_eq!(w.take(1, PERIOD_S, &tick(17)), Take::Write);
        assert_eq!(w.take(1, PERIOD_S, &tick(40)), Take::Done);
        // A tick numbered below one held (not from this daemon) empties nothing and never wraps.
        let mut w = TriggerWindow::new(Trigger::Overrun, 1.0, 0.5);
        w.take(1, PERIOD_S, &tick(50));
        assert_eq!(fired(w.take(1, PERIOD_S, &firing(3))), [(1, 50), (1, 3)]);
    }

    #[test]
    fn a_new_run_after_the_trigger_ends_the_post_window() {
        let mut w = TriggerWindow::new(Trigger::Fault, 0.0, 10.0);
        let fault = TraceSample { sequence: 100, flags: TraceFlags::FAULT, ..TraceSample::default() };
        assert!(matches!(w.take(0, 1e-4, &fault), Take::Fired(_)));
        assert_eq!(w.take(0, 1e-4, &TraceSample { sequence: 101, ..TraceSample::default() }), Take::Write);
        // Run 1 starts at tick 0, well inside run 0's post window by time: still the end.
        assert_eq!(w.take(1, 1e-4, &TraceSample { sequence: 0, ..TraceSample::default() }), Take::Done);
    }
}
