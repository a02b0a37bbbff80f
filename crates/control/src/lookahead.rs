//! Riding through a stall of the controller (DESIGN §13): the commands the law predicts for the
//! ticks ahead of an actuation, and the rule by which the I/O side plays them when the controller
//! is late.
//!
//! - [`predict`]: the law stepped on a copy, tick after tick, with an assumed measurement: the
//!   reference minus the error it had one reference period before, for a reference that repeats
//!   within [`PERIODIC_WITHIN_HORIZONS`] horizons ([`error_period_ticks`]), else minus its last
//!   error (`ControlLaw::predicted_measurement_m`: the stage goes on tracking as it did). It
//!   clones the law, so it runs off the real-time thread (or in-process); [`predict_in_place`]
//!   steps a copy the caller keeps (the daemon's helper, restored from the loop's
//!   [`LawState`](crate::law::LawState)).
//! - [`Playback`]: what the I/O side applies at each tick from the actuations it received: the
//!   fresh command, else the newest prediction covering the tick, else the last command held, and
//!   past the actuation timeout the safe state (0 V). No prediction ever reaches past the timeout.
//!   Pure and clock-free (ticks in, a command and its kind out); it never allocates.

use crate::ControlLaw;

/// The longest horizon an actuation carries, ticks (10 ms at 10 kHz: the default actuation
/// timeout).
pub const MAX_HORIZON: usize = 100;

/// `[controller.lookahead]`: how far ahead the law predicts, and how often the prediction is made
/// again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LookaheadParams {
    /// Predicted commands per actuation, ticks (1 to [`MAX_HORIZON`]; the I/O side never plays one
    /// past its actuation timeout).
    pub horizon_ticks: u32,
    /// A new prediction every this many ticks (between two, an actuation carries what lies ahead
    /// of it of the last one).
    pub refresh_ticks: u32,
}

/// A reference repeating within this many horizons is predicted from its error one period
/// before (see [`error_period_ticks`]).
pub const PERIODIC_WITHIN_HORIZONS: u64 = 10;

/// The period, ticks, whose error the prediction assumes again, if any: the reference's own
/// period when it repeats in whole samples within [`PERIODIC_WITHIN_HORIZONS`] × `horizon_ticks`
/// ticks. Over a horizon that is a good part of a period the error changes with the motion (at
/// 100 Hz the last error held costs a 3 ms stall 0.018 µm, the last period's 0.008); over a short
/// part of a long period it hardly changes, and the last error (without the old period's sensor
/// noise) predicts better (1 Hz: 0.0027 against 0.0042).
pub fn error_period_ticks(reference: &crate::Reference, sample_period_s: f64, horizon_ticks: u32) -> Option<u64> {
    let within = PERIODIC_WITHIN_HORIZONS * u64::from(horizon_ticks);
    let period = reference.period_samples(sample_period_s, usize::try_from(within).ok()?)?;
    Some(period as u64)
}

/// The commands `law` predicts for ticks `from_tick + 1 ..= from_tick + out.len()` (it has just
/// stepped `from_tick`), written to `out`, with the measurement x_d − `assumed_error_m(tick)`
/// (None: the one that keeps the law's last error); returns the copy stepped through them (its
/// state after the last: what the law would be had those commands been applied).
pub fn predict(law: &ControlLaw, from_tick: u64, out: &mut [f64], assumed_error_m: &dyn Fn(u64) -> Option<f64>) -> ControlLaw {
    let mut ahead = law.clone();
    for (j, u) in out.iter_mut().enumerate() {
        let tick = from_tick + 1 + j as u64;
        *u = ahead.step(tick, assumed_measurement_m(&ahead, tick, assumed_error_m(tick))).command_v;
    }
    ahead
}

/// [`predict`] on `law` itself (the daemon's prediction helper steps its own copy, restored from
/// the loop's state, and never clones): the commands for the ticks after `from_tick` to
/// `command_v`, the measurements assumed for them to `measured_m` (as long as `command_v`), and
/// `law` left stepped through them. Never allocates.
pub fn predict_in_place(
    law: &mut ControlLaw,
    from_tick: u64,
    command_v: &mut [f64],
    measured_m: &mut [f64],
    assumed_error_m: &dyn Fn(u64) -> Option<f64>,
) {
    for (j, (u, y)) in command_v.iter_mut().zip(measured_m.iter_mut()).enumerate() {
        let tick = from_tick + 1 + j as u64;
        *y = assumed_measurement_m(law, tick, assumed_error_m(tick));
        *u = law.step(tick, *y).command_v;
    }
}

/// The measurement a prediction assumes at `tick`: x_d − `error_m`, or (None) the one that keeps
/// the law's last error.
#[inline]
fn assumed_measurement_m(law: &ControlLaw, tick: u64, error_m: Option<f64>) -> f64 {
    match error_m {
        Some(e) => law.reference_at_tick_m(tick) - e,
        None => law.predicted_measurement_m(tick),
    }
}

/// How the command applied at a tick came about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// The actuation for this very tick.
    Fresh,
    /// A prediction made `age_ticks` ticks before (carried by the actuation of that tick).
    Predicted { age_ticks: u32 },
    /// No command for this tick: the last one applied is held.
    Held,
    /// Nothing for longer than the actuation timeout: the safe state (0 V).
    SafeState,
}

/// What the I/O side applies at each tick, from the actuations it received (DESIGN §13).
#[derive(Debug, Clone)]
pub struct Playback {
    /// The newest actuation's tick (None: none yet).
    tick: Option<u64>,
    command_v: f64,
    /// Its predictions for the ticks after it (`len` of them).
    predictions_v: [f64; MAX_HORIZON],
    len: usize,
    /// Ticks without an actuation after which the safe state is applied.
    timeout_ticks: u64,
    /// The last command applied (what "held" holds).
    applied_v: f64,
}

impl Playback {
    /// A playback whose actuation timeout is `timeout_ticks` ticks (≥ 1).
    pub fn new(timeout_ticks: u64) -> Self {
        Self { tick: None, command_v: 0.0, predictions_v: [0.0; MAX_HORIZON], len: 0, timeout_ticks: timeout_ticks.max(1), applied_v: 0.0 }
    }

    /// The actuation for `tick`: `command_v`, and `predictions_v` for the ticks after it (beyond
    /// [`MAX_HORIZON`], or reaching the actuation timeout, ignored). An older actuation than the
    /// newest is ignored.
    pub fn receive(&mut self, tick: u64, command_v: f64, predictions_v: &[f64]) {
        if self.tick.is_some_and(|t| tick <= t) {
            return;
        }
        // A prediction for tick + j is applied only while j < timeout: none reaches past it.
        let len = predictions_v.len().min(MAX_HORIZON).min(self.timeout_ticks.saturating_sub(1) as usize);
        self.predictions_v[..len].copy_from_slice(&predictions_v[..len]);
        (self.tick, self.command_v, self.len) = (Some(tick), command_v, len);
    }

    /// The command to apply at `tick` and how it came about.
    pub fn command_for(&mut self, tick: u64) -> (f64, Applied) {
        let Some(newest) = self.tick else { return (0.0, Applied::SafeState) };
        let age = tick.saturating_sub(newest);
        let (command_v, applied) = if age == 0 {
            (self.command_v, Applied::Fresh)
        } else if age >= self.timeout_ticks {
            (0.0, Applied::SafeState)
        } else if let Some(&u) = self.predictions_v[..self.len].get(age as usize - 1) {
            (u, Applied::Predicted { age_ticks: age as u32 })
        } else {
            (self.applied_v, Applied::Held)
        };
        self.applied_v = command_v;
        (command_v, applied)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fresh_then_predicted_then_held_then_the_safe_state_at_the_timeout() {
        let mut p = Playback::new(10);
        assert_eq!(p.command_for(0), (0.0, Applied::SafeState), "nothing received yet");
        p.receive(5, 1.0, &[1.1, 1.2, 1.3]);
        assert_eq!(p.command_for(5), (1.0, Applied::Fresh));
        assert_eq!(p.command_for(6), (1.1, Applied::Predicted { age_ticks: 1 }));
        assert_eq!(p.command_for(8), (1.3, Applied::Predicted { age_ticks: 3 }));
        assert_eq!(p.command_for(9), (1.3, Applied::Held), "past the horizon: the last applied is held");
        assert_eq!(p.command_for(14), (1.3, Applied::Held));
        assert_eq!(p.command_for(15), (0.0, Applied::SafeState), "the timeout: 10 ticks without an actuation");
        // A new actuation: fresh again; an older one is ignored.
        p.receive(16, 2.0, &[]);
        p.receive(12, 9.0, &[9.0]);
        assert_eq!(p.command_for(16), (2.0, Applied::Fresh));
        assert_eq!(p.command_for(17), (2.0, Applied::Held), "no predictions: held, as without look-ahead");
    }

    #[test]
    fn a_prediction_in_place_is_the_prediction_on_a_clone() {
        let reference = crate::Reference::sines(&[crate::Sine { amplitude: 1e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.01).unwrap();
        let params = crate::ControlLawParams::design(crate::ControllerKind::HobDob, 1e-4);
        let mut law = ControlLaw::new(params, reference).unwrap();
        for k in 0..300u64 {
            law.step(k, 0.98 * law.reference_at_tick_m(k));
        }
        let assumed = |k: u64| k.is_multiple_of(2).then_some(1e-9);
        let mut by_clone = [0.0; 40];
        let ahead = predict(&law, 299, &mut by_clone, &assumed);
        let (mut command_v, mut measured_m) = ([0.0; 40], [0.0; 40]);
        predict_in_place(&mut law, 299, &mut command_v, &mut measured_m, &assumed);
        assert_eq!(command_v, by_clone);
        assert_eq!(law.state(), ahead.state());
        assert_eq!(measured_m[0], law.reference_at_tick_m(300) - 1e-9, "tick 300: x_d minus the assumed error");
    }

    #[test]
    fn no_prediction_reaches_past_the_timeout_and_the_newest_wins() {
        let mut p = Playback::new(4);
        p.receive(0, 0.5, &[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(p.command_for(3), (3.0, Applied::Predicted { age_ticks: 3 }));
        assert_eq!(p.command_for(4), (0.0, Applied::SafeState), "the 4th prediction lies at the timeout: never applied");
        p.receive(1, 0.6, &[7.0, 8.0]);
        assert_eq!(p.command_for(2), (7.0, Applied::Predicted { age_ticks: 1 }), "the newest actuation's prediction");
        let long = [1.0; 2 * MAX_HORIZON];
        let mut p = Playback::new(1000);
        p.receive(0, 0.0, &long);
        assert_eq!(p.command_for(MAX_HORIZON as u64).1, Applied::Predicted { age_ticks: MAX_HORIZON as u32 });
        assert_eq!(p.command_for(MAX_HORIZON as u64 + 1).1, Applied::Held, "at most MAX_HORIZON kept");
    }
}
