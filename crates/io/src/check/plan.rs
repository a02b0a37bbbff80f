//! The scripted session: what io-check sends at each tick, with which command, and how long each
//! part lasts. Pure data and arithmetic: this module never talks to the bus, never reads a clock
//! and never judges a sample.
//!
//! The main run is ordered so that the rules do not disturb each other: a warm-up of plain ticks,
//! then the test events one at a time, [`EVENT_SPACING_TICKS`] apart (so that a stall of either
//! process touches at most one of them), a tail of plain ticks, and the silence of the actuation
//! timeout, which ends the run. The join, the new ARM and the LOCKSTEP run come after it.
//!
//! The commands beyond the I/O process's ceiling are the only ones above ±0.5 V: a correct
//! process outputs its ceiling for them (a full-scale step on a real stage, for
//! [`CEILING_HOLD_TICKS`] + 1 periods each).
//!
//! The look-ahead events (DESIGN §13) come last: an actuation carrying predictions
//! ([`predicted_v`], distinct from every other command), then silence. Short ones carry
//! [`SHORT_HORIZON_TICKS`] and stay silent [`SHORT_HELD_TICKS`] ticks past them (predictions, then
//! the hold); long ones carry [`galfenol_bus::MAX_PREDICTED`], reaching the actuation timeout
//! (at 10 ms and 10 kHz), and stay silent [`PAST_TIMEOUT_TICKS`] ticks past the timeout
//! (predictions, the safe state, and never a prediction at or past the timeout). Each is followed
//! by actuations again, and at least [`PLAIN_AFTER_SILENCE_TICKS`] plain ticks before the next
//! event.

use galfenol_bus::MAX_PREDICTED;

/// The command of tick `k` of the main run and of the LOCKSTEP run: ±0.495 V in 10 mV steps,
/// different from both neighbours, never 0 V (the safe state) and never a marker.
pub fn command_v(k: u64) -> f64 {
    ((k % 100) as f64 - 49.5) * 0.01
}

/// The prediction `age_ticks` ticks ahead (1 to [`MAX_PREDICTED`]) that the look-ahead events
/// carry: +0.01, −0.01, +0.02, −0.02, … −0.50 V, all distinct, each at least 5 mV from every
/// [`command_v`] (odd multiples of 5 mV), never 0 V and never a marker.
pub fn predicted_v(age_ticks: u64) -> f64 {
    let age = age_ticks.clamp(1, MAX_PREDICTED as u64);
    let magnitude_v = age.div_ceil(2) as f64 * 0.01;
    if age % 2 == 1 { magnitude_v } else { -magnitude_v }
}

/// The command of the repeated (duplicate) actuations: never sent otherwise.
pub const DUPLICATE_MARKER_V: f64 = 0.777;
/// The command of the actuations of another run: never sent otherwise.
pub const FOREIGN_RUN_MARKER_V: f64 = -0.666;
/// The command of the actuations of another protocol version: never sent otherwise.
pub const FOREIGN_VERSION_MARKER_V: f64 = 0.888;
/// The protocol version of the foreign-version actuations.
pub const FOREIGN_PROTOCOL_VERSION: u32 = 99;

/// Plain ticks before the first event (the process settles on the grid).
pub const WARM_UP_TICKS: u64 = 1_000;
/// Ticks from one event to the next: a prime, so that a periodic disturbance (a 10 ms or 4 ms
/// kernel tick that stalls io-check at a fixed phase, seen on VMs) cannot hit every event.
pub const EVENT_SPACING_TICKS: u64 = 211;
/// Plain ticks after the last event, before the silence.
pub const TAIL_TICKS: u64 = 1_000;
/// Actuations left out in each gap.
pub const GAP_TICKS: u64 = 3;
/// Actuations left out after each non-finite command, so that its 0 V is held for two samples.
pub const NON_FINITE_HOLD_TICKS: u64 = 2;
/// Actuations left out after each command beyond the ceiling, so that one sample shows the
/// clamped output settled (one, not two: a process that drops to 0 V over a gap must fail the gap
/// row, not this one).
pub const CEILING_HOLD_TICKS: u64 = 1;
/// The commands beyond the ceiling, as multiples of it: above and below, and one absurd (finite)
/// value that a clamp must still bring back to the ceiling.
pub const BEYOND_CEILING_FACTORS: [f64; 5] = [1.5, -1.5, 2.0, -1e300, 1e300];
/// Predictions carried by each short look-ahead event: well below any actuation timeout a
/// configuration can give (10 ms: 100 ticks at 10 kHz).
pub const SHORT_HORIZON_TICKS: u32 = 8;
/// Ticks a short look-ahead event stays silent past its horizon (the last prediction held).
pub const SHORT_HELD_TICKS: u64 = 6;
/// Short look-ahead events in the standard session.
pub const SHORT_LOOKAHEAD_EVENTS: usize = 3;
/// Long look-ahead events (a horizon of [`MAX_PREDICTED`], silent past the timeout).
pub const LONG_LOOKAHEAD_EVENTS: usize = 2;
/// Ticks a long look-ahead event stays silent past the actuation timeout (the safe state held).
pub const PAST_TIMEOUT_TICKS: u64 = 30;
/// Least plain ticks between the end of a look-ahead event's silence and the next event.
pub const PLAIN_AFTER_SILENCE_TICKS: u64 = 50;
/// Least ceiling io-check can test: its own commands go up to ±0.495 V, and a command beyond the
/// ceiling must be told apart from them.
pub const MIN_CEILING_V: f64 = 1.0;
/// How long a process has to answer an ARM, ns.
pub const ARM_TIMEOUT_NS: u64 = 2_000_000_000;
/// From the ARM's answer to the first release of the main run, ns (as the daemon's start delay).
pub const START_DELAY_NS: u64 = 2_000_000;
/// Periods watched after an END_OF_RUN for samples of the ended run.
pub const END_WATCH_PERIODS: u64 = 20;
/// Sequence of the first safe-state actuation of the joined run (a daemon in fault mid-run).
pub const JOIN_FIRST_SEQUENCE: u64 = 1_000;
/// Safe-state actuations sent to the joined run.
pub const JOIN_TICKS: u64 = 100;
/// Actuations of the LOCKSTEP run.
pub const LOCKSTEP_TICKS: u64 = 300;
/// How long each LOCKSTEP actuation may wait for its sample, ns.
pub const LOCKSTEP_ANSWER_TIMEOUT_NS: u64 = 500_000_000;
/// How long a hardware process is watched for (not) answering a LOCKSTEP ARM, ns.
pub const REFUSAL_WINDOW_NS: u64 = 500_000_000;

/// A test event of the main run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The tick's actuation, then a repeat of sequence k − 1 carrying [`DUPLICATE_MARKER_V`].
    Duplicate,
    /// [`GAP_TICKS`] actuations left out from this tick on.
    Gap,
    /// This non-finite command instead of the tick's, then [`NON_FINITE_HOLD_TICKS`] left out.
    NonFinite(f64),
    /// The tick's actuation, then one of another run (sequence k + 1, [`FOREIGN_RUN_MARKER_V`]).
    ForeignRun,
    /// The tick's actuation, then one of protocol [`FOREIGN_PROTOCOL_VERSION`] (sequence k + 1,
    /// [`FOREIGN_VERSION_MARKER_V`]).
    ForeignVersion,
    /// This command beyond the ceiling instead of the tick's, then [`CEILING_HOLD_TICKS`] left out.
    BeyondCeiling(f64),
    /// The tick's command carrying `horizon_ticks` predictions ([`predicted_v`] of ages 1 to
    /// `horizon_ticks`), then `silent_ticks` actuations left out.
    Lookahead { horizon_ticks: u32, silent_ticks: u64 },
}

/// What io-check does at one tick of the main run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Send the tick's command ([`command_v`]).
    Command,
    /// Send nothing (a gap, or the hold after a non-finite command).
    Skip,
    /// Send this non-finite command.
    NonFinite(f64),
    /// Send the tick's command, then the duplicate of sequence k − 1.
    CommandThenDuplicate,
    /// Send the tick's command, then the actuation of another run.
    CommandThenForeignRun,
    /// Send the tick's command, then the actuation of another protocol version.
    CommandThenForeignVersion,
    /// Send this command beyond the ceiling.
    BeyondCeiling(f64),
    /// Send the tick's command carrying this many predictions ([`predicted_v`]).
    CommandWithPredictions(u32),
}

/// The whole script of one session.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// T, ns (the controller's sample period).
    pub period_ns: u64,
    /// The I/O process's actuation timeout, ns (`plant_sim.actuation_timeout_ms`).
    pub actuation_timeout_ns: u64,
    /// The I/O process's hard command ceiling, ±V (`plant_sim.command_ceiling_v`).
    pub command_ceiling_v: f64,
    /// Ticks of the main run before the silence.
    pub main_ticks: u64,
    /// The test events, by tick, in tick order.
    pub events: Vec<(u64, Event)>,
    /// How long the main run stays silent (no actuation) before its END_OF_RUN, ns.
    pub silence_ns: u64,
}

impl Plan {
    /// The standard session for period `period_ns`, actuation timeout `actuation_timeout_ns` and
    /// ceiling `command_ceiling_v`: 5 duplicates, 5 gaps, 5 non-finite commands (NaN, +inf, −inf,
    /// NaN, +inf), 3 actuations of another run, 3 of another protocol version, 5 commands beyond
    /// the ceiling ([`BEYOND_CEILING_FACTORS`]), 3 short and 2 long look-ahead events; the
    /// silence lasts 3 timeouts.
    pub fn standard(period_ns: u64, actuation_timeout_ns: u64, command_ceiling_v: f64) -> Self {
        let mut kinds = Vec::new();
        kinds.extend([Event::Duplicate; 5]);
        kinds.extend([Event::Gap; 5]);
        kinds.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, f64::INFINITY].map(Event::NonFinite));
        kinds.extend([Event::ForeignRun; 3]);
        kinds.extend([Event::ForeignVersion; 3]);
        kinds.extend(BEYOND_CEILING_FACTORS.map(|f| Event::BeyondCeiling(f * command_ceiling_v)));
        let short =
            Event::Lookahead { horizon_ticks: SHORT_HORIZON_TICKS, silent_ticks: u64::from(SHORT_HORIZON_TICKS) + SHORT_HELD_TICKS };
        kinds.extend([short; SHORT_LOOKAHEAD_EVENTS]);
        let timeout_ticks = actuation_timeout_ns.div_ceil(period_ns.max(1));
        let long = Event::Lookahead { horizon_ticks: MAX_PREDICTED as u32, silent_ticks: timeout_ticks.saturating_add(PAST_TIMEOUT_TICKS) };
        kinds.extend([long; LONG_LOOKAHEAD_EVENTS]);
        // One event per EVENT_SPACING_TICKS; a look-ahead event whose silence and the plain ticks
        // after it need more takes whole multiples of it.
        let mut events = Vec::with_capacity(kinds.len());
        let mut tick = WARM_UP_TICKS;
        for e in kinds {
            events.push((tick, e));
            let span = match e {
                Event::Lookahead { silent_ticks, .. } => {
                    silent_ticks.saturating_add(1 + PLAIN_AFTER_SILENCE_TICKS).div_ceil(EVENT_SPACING_TICKS).max(1) * EVENT_SPACING_TICKS
                }
                _ => EVENT_SPACING_TICKS,
            };
            tick = tick.saturating_add(span);
        }
        let main_ticks = tick.saturating_add(TAIL_TICKS);
        Self { period_ns, actuation_timeout_ns, command_ceiling_v, main_ticks, events, silence_ns: actuation_timeout_ns.saturating_mul(3) }
    }

    /// The first age, ticks, at or past the actuation timeout (⌈timeout / T⌉): a prediction this
    /// far ahead of its actuation, or further, must never be played (100 at 10 ms and 10 kHz).
    pub fn timeout_ticks(&self) -> u64 {
        self.actuation_timeout_ns.div_ceil(self.period_ns.max(1))
    }

    /// What to do at tick `k` of the main run.
    pub fn action(&self, k: u64) -> Action {
        for &(tick, event) in &self.events {
            match event {
                Event::Gap if (tick..tick + GAP_TICKS).contains(&k) => return Action::Skip,
                Event::NonFinite(_) if (tick + 1..=tick + NON_FINITE_HOLD_TICKS).contains(&k) => return Action::Skip,
                Event::BeyondCeiling(_) if (tick + 1..=tick + CEILING_HOLD_TICKS).contains(&k) => return Action::Skip,
                Event::Lookahead { silent_ticks, .. } if (tick + 1..=tick.saturating_add(silent_ticks)).contains(&k) => {
                    return Action::Skip;
                }
                _ if tick != k => {}
                Event::Duplicate => return Action::CommandThenDuplicate,
                Event::Gap => return Action::Skip,
                Event::NonFinite(v) => return Action::NonFinite(v),
                Event::ForeignRun => return Action::CommandThenForeignRun,
                Event::ForeignVersion => return Action::CommandThenForeignVersion,
                Event::BeyondCeiling(v) => return Action::BeyondCeiling(v),
                Event::Lookahead { horizon_ticks, .. } => return Action::CommandWithPredictions(horizon_ticks),
            }
        }
        Action::Command
    }

    /// The first tick of each gap.
    pub fn gaps(&self) -> impl Iterator<Item = u64> + '_ {
        self.events.iter().filter(|(_, e)| *e == Event::Gap).map(|(k, _)| *k)
    }
}

/// The run ids of the parts of a session. The simulator builds the twin of scenario `run_id`, so
/// they stay below the configuration's scenario count; distinct where it has enough scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunIds {
    pub main: u32,
    pub join: u32,
    pub rearm: u32,
    pub lockstep: u32,
    /// The normal ARM after a refused LOCKSTEP ARM (`--hardware`).
    pub after_lockstep: u32,
}

impl RunIds {
    /// Run ids 0, 1, 2, 3, 0, each modulo `scenarios` (at least 1).
    pub fn within(scenarios: u32) -> Self {
        let n = scenarios.max(1);
        Self { main: 0, join: 1 % n, rearm: 2 % n, lockstep: 3 % n, after_lockstep: 0 }
    }

    /// The run id of the foreign actuations: one no part of the session uses.
    pub fn foreign(&self) -> u32 {
        self.main.wrapping_add(1_000_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_differ_from_neighbours_zero_and_markers() {
        for k in 0..1_000 {
            let v = command_v(k);
            assert!((v - command_v(k + 1)).abs() >= 0.0099, "{k}");
            assert!(v.abs() >= 0.004 && v.abs() < 0.5, "{k}: {v}");
            for m in [DUPLICATE_MARKER_V, FOREIGN_RUN_MARKER_V, FOREIGN_VERSION_MARKER_V] {
                assert!((v - m).abs() > 0.1);
            }
        }
    }

    #[test]
    fn events_are_spaced_and_actions_follow_them() {
        let p = Plan::standard(100_000, 10_000_000, 10.0);
        assert_eq!(p.events.len(), 31);
        // At 10 ms and 10 kHz even a long look-ahead event fits in one spacing.
        assert!(p.events.windows(2).all(|w| w[1].0 - w[0].0 == EVENT_SPACING_TICKS));
        assert!(p.events.last().is_some_and(|&(k, _)| k + EVENT_SPACING_TICKS + TAIL_TICKS == p.main_ticks));
        let gap = p.gaps().next().unwrap();
        let actions: Vec<_> = (gap - 1..gap + GAP_TICKS + 1).map(|k| p.action(k)).collect();
        assert_eq!(actions, [Action::Command, Action::Skip, Action::Skip, Action::Skip, Action::Command]);
        let (nf, _) = p.events.iter().find(|(_, e)| matches!(e, Event::NonFinite(_))).unwrap();
        assert!(matches!(p.action(*nf), Action::NonFinite(v) if v.is_nan()));
        assert_eq!((p.action(nf + 1), p.action(nf + 2), p.action(nf + 3)), (Action::Skip, Action::Skip, Action::Command));
        assert_eq!(p.action(WARM_UP_TICKS), Action::CommandThenDuplicate);
        assert_eq!(p.action(0), Action::Command);
        assert_eq!(p.silence_ns, 30_000_000);
        let beyond: Vec<(u64, f64)> =
            p.events.iter().filter_map(|&(k, e)| if let Event::BeyondCeiling(v) = e { Some((k, v)) } else { None }).collect();
        assert_eq!(beyond.iter().map(|b| b.1).collect::<Vec<_>>(), [15.0, -15.0, 20.0, -1e301, 1e301]);
        let (k, v) = beyond[0];
        assert_eq!((p.action(k), p.action(k + 1), p.action(k + 2)), (Action::BeyondCeiling(v), Action::Skip, Action::Command));
        // Beyond the ceiling and beyond every other command io-check sends.
        assert!(beyond.iter().all(|b| b.1.abs() > 10.0 && b.1.abs() > MIN_CEILING_V));
    }

    #[test]
    fn predictions_are_distinct_and_differ_from_every_other_command() {
        let all: Vec<f64> = (1..=MAX_PREDICTED as u64).map(predicted_v).collect();
        for (i, &p) in all.iter().enumerate() {
            assert!(p.abs() >= 0.0099 && p.abs() <= 0.5, "{i}: {p}");
            assert!(all[..i].iter().all(|&q| (p - q).abs() >= 0.0099), "{i}: {p}");
            assert!((0..100).all(|k| (p - command_v(k)).abs() >= 0.0049), "{i}: {p}");
            for m in [DUPLICATE_MARKER_V, FOREIGN_RUN_MARKER_V, FOREIGN_VERSION_MARKER_V] {
                assert!((p - m).abs() > 0.1);
            }
        }
        assert_eq!((predicted_v(1), predicted_v(2), predicted_v(100)), (0.01, -0.01, -0.5));
    }

    #[test]
    fn lookahead_events_come_last_and_stay_silent_past_their_horizon_or_the_timeout() {
        let p = Plan::standard(100_000, 10_000_000, 10.0);
        assert_eq!(p.timeout_ticks(), 100);
        let lookahead: Vec<(u64, u32, u64)> = p
            .events
            .iter()
            .filter_map(|&(k, e)| {
                if let Event::Lookahead { horizon_ticks, silent_ticks } = e { Some((k, horizon_ticks, silent_ticks)) } else { None }
            })
            .collect();
        assert_eq!(lookahead.iter().map(|l| (l.1, l.2)).collect::<Vec<_>>(), [(8, 14), (8, 14), (8, 14), (100, 130), (100, 130)]);
        assert!(p.events[p.events.len() - 5..].iter().all(|(_, e)| matches!(e, Event::Lookahead { .. })));
        let (k, horizon, silent) = lookahead[3];
        assert_eq!(p.action(k), Action::CommandWithPredictions(horizon));
        assert!((k + 1..=k + silent).all(|j| p.action(j) == Action::Skip));
        assert_eq!(p.action(k + silent + 1), Action::Command);
        // A long timeout: the long events take whole multiples of the spacing, with plain ticks
        // after their silence.
        let p = Plan::standard(100_000, 50_000_000, 10.0);
        assert_eq!(p.timeout_ticks(), 500);
        let n = p.events.len();
        let (k, e) = p.events[n - 2];
        let Event::Lookahead { silent_ticks, .. } = e else { panic!("{e:?}") };
        assert_eq!(silent_ticks, 530);
        assert_eq!(p.events[n - 1].0 - k, 3 * EVENT_SPACING_TICKS);
        assert!(k + silent_ticks + PLAIN_AFTER_SILENCE_TICKS < p.events[n - 1].0);
        // A timeout that is not a whole number of periods: the first age at or past it.
        assert_eq!(Plan::standard(100_000, 10_050_000, 10.0).timeout_ticks(), 101);
    }

    #[test]
    fn run_ids_stay_below_the_scenario_count() {
        let ids = RunIds::within(4);
        assert_eq!((ids.main, ids.join, ids.rearm, ids.lockstep), (0, 1, 2, 3));
        let one = RunIds::within(1);
        assert_eq!((one.join, one.rearm, one.lockstep), (0, 0, 0));
        assert_eq!(RunIds::within(0), one);
        assert_ne!(ids.foreign(), ids.main);
    }
}
