//! Riding through a stall (DESIGN §13), the daemon's side: the commands predicted ahead of each
//! actuation are computed on a helper thread, never on the loop; the loop attaches the freshest
//! prediction to its actuations and, after releases it missed, steps its law through them with the
//! commands the I/O side applied ([`LoopLookahead::resume`]).
//!
//! The hand-over is three rtrb queues allocated once ([`lookahead_link`]): the law's state
//! ([`LawState`], a fixed-size copy) every `refresh_ticks` and each tick's error from the loop, the
//! predictions back. The helper keeps its own copy of every law the loop may run (sent by the side
//! that builds laws, [`LawCopies`]), restores the loop's state into it and steps it ahead
//! ([`predict_in_place`]). The loop's end never allocates, frees, locks or waits: a queue that is
//! full drops what did not fit (counted), and a prediction that is late is simply older.

use galfenol_control::ControlLaw;
use galfenol_control::law::LawState;
use galfenol_control::lookahead::{MAX_HORIZON, PERIODIC_WITHIN_HORIZONS, error_period_ticks, predict_in_place};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// Which law a state or a prediction belongs to: the run, and the parameter generation it was
/// built with (what the loop knows of the law it steps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LawKey {
    pub run_id: u32,
    pub generation: u64,
}

/// The law's state after the loop stepped release `slot` in run pass `pass`.
#[derive(Clone, Copy)]
struct StateAt {
    key: LawKey,
    pass: u64,
    slot: u64,
    state: LawState,
}

/// The loop's error at release `slot` (x_d − y) in run pass `pass`, for "the error one period
/// before".
#[derive(Clone, Copy)]
struct ErrorAt {
    run_id: u32,
    pass: u64,
    slot: u64,
    error_m: f64,
}

/// Ticks predicted beyond the horizon, at most: an actuation carries the horizon's worth of what
/// lies after it of a prediction made up to `refresh_ticks` (and the helper's own delay) before.
pub const MAX_SLACK: usize = 32;
/// The most commands a prediction holds.
const PREDICTED: usize = MAX_HORIZON + MAX_SLACK;
/// The helper's expected delay, ticks, from a state's hand-over to its prediction's arrival.
const HELPER_DELAY_TICKS: usize = 16;

/// The commands predicted for releases `from_slot + 1 ..= from_slot + count`, and the measurements
/// assumed for them (what the loop steps its law with after a stall, so that its observers hold
/// the state that produced what the stage got).
#[derive(Clone, Copy)]
pub struct Prediction {
    key: LawKey,
    /// The loop's run pass it was made in (a `--forever` daemon repeats a run under one key).
    pass: u64,
    from_slot: u64,
    count: usize,
    command_v: [f64; PREDICTED],
    measured_m: [f64; PREDICTED],
}

impl Prediction {
    const EMPTY: Prediction = Prediction {
        key: LawKey { run_id: u32::MAX, generation: u64::MAX },
        pass: u64::MAX,
        from_slot: 0,
        count: 0,
        command_v: [0.0; PREDICTED],
        measured_m: [0.0; PREDICTED],
    };

    /// The predicted command and the assumed measurement of release `slot`, if this covers it.
    #[inline]
    fn at(&self, slot: u64) -> Option<(f64, f64)> {
        let j = usize::try_from(slot.checked_sub(self.from_slot + 1)?).ok()?;
        (j < self.count).then(|| (self.command_v[j], self.measured_m[j]))
    }
}

/// States in flight to the helper (it takes the newest).
const STATE_QUEUE_DEPTH: usize = 4;
/// Errors in flight: 50 ms of ticks at 10 kHz, for a helper kept off its CPU (it looks every
/// 200 µs; one kept off longer loses errors, counted, and predicts from the last error until the
/// ring fills again). Locked memory: 16 KiB (4096 cost the soak's RssAnon budget 96 KiB more).
const ERROR_QUEUE_DEPTH: usize = 512;
/// Predictions in flight back (the loop takes the newest).
const PREDICTION_QUEUE_DEPTH: usize = 4;
/// Errors the helper keeps: the longest period a prediction repeats the error of.
const ERROR_RING: usize = (PERIODIC_WITHIN_HORIZONS as usize * MAX_HORIZON).next_power_of_two();
/// Law copies the helper keeps (the runs' laws; the oldest go first).
const MAX_COPIES: usize = 64;
/// Law copies kept per run: the law the loop steps and one waiting to be switched to.
const COPIES_PER_RUN: usize = 2;
/// How often the helper looks for a new state when laws predict (a prediction made every
/// `refresh_ticks` = 10 at 10 kHz is due every 1 ms).
const POLL: Duration = Duration::from_micros(200);
/// How often a helper that has no law to predict for looks for one.
const IDLE_POLL: Duration = Duration::from_millis(5);

/// What the loop did with the look-ahead, for its counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LookaheadCounts {
    /// States or errors the helper had no room for (it was kept off its CPU).
    pub dropped: u64,
    /// Releases the loop stepped its law through after missing them, with the command the stage got.
    pub replayed_ticks: u64,
}

/// The loop's end.
pub struct LoopLookahead {
    states: rtrb::Producer<StateAt>,
    errors: rtrb::Producer<ErrorAt>,
    /// The newest prediction stays at the front of its queue, read in place (never copied).
    predictions: rtrb::Consumer<Prediction>,
    /// Run passes begun: what the predictions of an earlier pass are told apart by.
    pass: u64,
    /// The release of the last state handed over.
    last_state_slot: Option<u64>,
    /// What the last actuation carried: its release and how many predictions.
    sent: Option<(u64, usize)>,
    /// The command the last actuation (or the last tick replayed) applied.
    last_command_v: f64,
    pub counts: LookaheadCounts,
}

/// Where the side that builds laws sends a copy of each (cloneable, never used by the loop).
#[derive(Clone)]
pub struct LawCopies(mpsc::Sender<(LawKey, Box<ControlLaw>)>);

impl LawCopies {
    /// `law` may reach the loop as run `key.run_id`'s law of generation `key.generation`: if it
    /// predicts, the helper gets a copy of it (without learning: the correction is the loop's).
    pub fn send(&self, key: LawKey, law: &ControlLaw) {
        if law.params().lookahead.is_some() {
            // The helper outlives every law; if it is gone the daemon is shutting down.
            let _ = self.0.send((key, Box::new(law.without_learning())));
        }
    }
}

/// The helper's end: run it on its own thread ([`run_helper`]).
pub struct HelperEnd {
    states: rtrb::Consumer<StateAt>,
    errors: rtrb::Consumer<ErrorAt>,
    predictions: rtrb::Producer<Prediction>,
    copies: mpsc::Receiver<(LawKey, Box<ControlLaw>)>,
}

/// The three ends, allocated once.
pub fn lookahead_link() -> (LoopLookahead, LawCopies, HelperEnd) {
    let (states, states_rx) = rtrb::RingBuffer::new(STATE_QUEUE_DEPTH);
    let (errors, errors_rx) = rtrb::RingBuffer::new(ERROR_QUEUE_DEPTH);
    let (predictions_tx, predictions) = rtrb::RingBuffer::new(PREDICTION_QUEUE_DEPTH);
    let (tx, rx) = mpsc::channel();
    (
        LoopLookahead {
            states,
            errors,
            predictions,
            pass: 0,
            last_state_slot: None,
            sent: None,
            last_command_v: 0.0,
            counts: LookaheadCounts::default(),
        },
        LawCopies(tx),
        HelperEnd { states: states_rx, errors: errors_rx, predictions: predictions_tx, copies: rx },
    )
}

impl LoopLookahead {
    /// A run starts: nothing predicted, nothing sent.
    pub fn begin_run(&mut self) {
        self.pass += 1;
        self.discard_all_but_newest();
        (self.last_state_slot, self.sent, self.last_command_v) = (None, None, 0.0);
    }

    /// After `law` (run `key`) stepped release `slot` with error `error_m` (and before its
    /// actuation goes out): the error to the helper, and the state every `refresh_ticks`.
    /// Wait-free; nothing for a law that does not predict.
    #[inline]
    pub fn after_step(&mut self, key: LawKey, law: &ControlLaw, slot: u64, error_m: f64) {
        let Some(l) = law.params().lookahead else { return };
        if self.errors.push(ErrorAt { run_id: key.run_id, pass: self.pass, slot, error_m }).is_err() {
            self.counts.dropped += 1;
        }
        let due = self.last_state_slot.is_none_or(|last| slot >= last + u64::from(l.refresh_ticks.max(1)));
        if due {
            if self.states.push(StateAt { key, pass: self.pass, slot, state: law.state() }).is_err() {
                self.counts.dropped += 1;
            } else {
                self.last_state_slot = Some(slot);
            }
        }
    }

    /// The predictions the actuation of release `slot` (command `command_v`) carries: what lies
    /// after `slot` of the newest prediction for `key`, at most `horizon` (empty: none yet, or
    /// none that reaches past `slot`). Wait-free.
    #[inline]
    pub fn for_actuation(&mut self, key: LawKey, slot: u64, command_v: f64, horizon: usize) -> &[f64] {
        self.discard_all_but_newest();
        self.last_command_v = command_v;
        let (skip, count) = match self.newest(key) {
            Some(p) if slot >= p.from_slot => {
                let skip = ((slot - p.from_slot) as usize).min(p.count);
                (skip, (p.count - skip).min(horizon))
            }
            _ => (0, 0),
        };
        self.sent = Some((slot, count));
        match self.newest(key) {
            Some(p) => &p.command_v[skip..skip + count],
            None => &[],
        }
    }

    /// The newest prediction, if it is of law `key` in this run pass (in place, not copied).
    #[inline]
    fn newest(&self, key: LawKey) -> Option<&Prediction> {
        self.predictions.peek().ok().filter(|p| p.key == key && p.pass == self.pass)
    }

    /// Let the helper reuse the slots of every prediction but the newest.
    #[inline]
    fn discard_all_but_newest(&mut self) {
        let older = self.predictions.slots().saturating_sub(1);
        if older > 0
            && let Ok(chunk) = self.predictions.read_chunk(older)
        {
            chunk.commit_all();
        }
    }

    /// An actuation without predictions went out (the safe state): a stall after it is held.
    #[inline]
    pub fn sent_plain(&mut self, slot: u64, command_v: f64) {
        self.sent = Some((slot, 0));
        self.last_command_v = command_v;
    }

    /// The loop runs again at release `slot` after missing the releases since its last
    /// actuation: step `law` through each of them with the command the I/O side applied there
    /// (as the playback rule has it: the prediction the last actuation carried, else the last
    /// command held, and 0 V from `timeout_ticks` on) and the measurement the prediction assumed
    /// (else the one that keeps the last error), so that its observers hold the state that
    /// produced what the stage got. At most `max_ticks` releases (the ones closest to the last
    /// actuation). Returns how many were stepped and the learning events of those steps (a
    /// correction applied in one of them is the tick's to report). Never allocates.
    #[inline]
    pub fn resume(&mut self, key: LawKey, law: &mut ControlLaw, slot: u64, timeout_ticks: u64, max_ticks: u64) -> (u64, u32) {
        let Some((sent_slot, carried)) = self.sent else { return (0, 0) };
        if law.params().lookahead.is_none() || slot <= sent_slot + 1 {
            return (0, 0);
        }
        let mut learning_events = 0;
        let p = self.predictions.peek().ok().filter(|p| p.key == key && p.pass == self.pass);
        let mut applied_v = self.last_command_v;
        let last = (slot - 1).min(sent_slot + max_ticks);
        for missed in sent_slot + 1..=last {
            let age = missed - sent_slot;
            let (command_v, measured_m) = match p.and_then(|p| p.at(missed)) {
                Some(predicted) if age <= carried as u64 && age < timeout_ticks => predicted,
                _ if age >= timeout_ticks => (0.0, law.predicted_measurement_m(missed)),
                _ => (applied_v, law.predicted_measurement_m(missed)),
            };
            learning_events |= law.step_applied(missed, measured_m, command_v).learning_events;
            applied_v = command_v;
        }
        let stepped = last - sent_slot;
        self.counts.replayed_ticks += stepped;
        self.last_command_v = applied_v;
        (stepped, learning_events)
    }
}

/// The errors the helper has heard, by release, of one run pass (a `--forever` daemon repeats a
/// run: the last pass's errors are not this one's).
struct ErrorRing {
    run: (u32, u64),
    at: Box<[(u64, f64)]>,
}

impl ErrorRing {
    fn new() -> Self {
        Self { run: (u32::MAX, u64::MAX), at: vec![(u64::MAX, 0.0); ERROR_RING].into_boxed_slice() }
    }

    fn put(&mut self, e: ErrorAt) {
        if (e.run_id, e.pass) != self.run {
            self.at.fill((u64::MAX, 0.0));
            self.run = (e.run_id, e.pass);
        }
        self.at[(e.slot % ERROR_RING as u64) as usize] = (e.slot, e.error_m);
    }

    fn get(&self, slot: u64) -> Option<f64> {
        let (at, error_m) = self.at[(slot % ERROR_RING as u64) as usize];
        (at == slot).then_some(error_m)
    }
}

/// A law copy and the period whose error its predictions assume again.
struct LawCopy {
    key: LawKey,
    law: ControlLaw,
    period_ticks: Option<u64>,
    /// Ticks predicted: the horizon and a slack.
    horizon: usize,
}

/// The helper's state.
pub struct Helper {
    end: HelperEnd,
    copies: Vec<LawCopy>,
    errors: ErrorRing,
    out: Box<Prediction>,
    /// Predictions made (for the CPU share it costs: its bench reads this).
    pub made: Arc<AtomicU64>,
}

impl Helper {
    pub fn new(end: HelperEnd) -> Self {
        Self { end, copies: Vec::new(), errors: ErrorRing::new(), out: Box::new(Prediction::EMPTY), made: Arc::default() }
    }

    /// Take the law copies sent so far (the oldest go beyond [`MAX_COPIES`]).
    fn adopt(&mut self) {
        while let Ok((key, law)) = self.end.copies.try_recv() {
            let Some(l) = law.params().lookahead else { continue };
            self.copies.retain(|c| c.key != key);
            // A run's loop steps one law and has at most one more waiting (the law slot holds
            // one): the older generations of the run go (a stream of live sets would otherwise
            // keep up to MAX_COPIES of them).
            while self.copies.iter().filter(|c| c.key.run_id == key.run_id).count() >= COPIES_PER_RUN {
                let oldest = (0..self.copies.len())
                    .filter(|&i| self.copies[i].key.run_id == key.run_id)
                    .min_by_key(|&i| self.copies[i].key.generation)
                    .expect("a copy of this run");
                self.copies.remove(oldest);
            }
            if self.copies.len() == MAX_COPIES {
                self.copies.remove(0);
            }
            let period_ticks = error_period_ticks(law.reference(), law.params().sample_period_s, l.horizon_ticks);
            // An actuation made up to a refresh and the helper's delay after the prediction still
            // carries a whole horizon.
            let slack = (l.refresh_ticks as usize).saturating_add(HELPER_DELAY_TICKS).min(MAX_SLACK);
            let horizon = (l.horizon_ticks as usize).min(MAX_HORIZON) + slack;
            self.copies.push(LawCopy { key, law: *law, period_ticks, horizon });
        }
    }

    /// Take the errors and the newest state, and predict from it; whether there was a state.
    pub fn pump(&mut self) -> bool {
        while let Ok(e) = self.end.errors.pop() {
            self.errors.put(e);
        }
        let mut newest = None;
        while let Ok(s) = self.end.states.pop() {
            newest = Some(s);
        }
        let Some(s) = newest else { return false };
        if !self.copies.iter().any(|c| c.key == s.key) {
            // Its copy was sent before its law reached the loop.
            self.adopt();
        }
        let Some(copy) = self.copies.iter_mut().find(|c| c.key == s.key) else {
            tracing::warn!(
                run = s.key.run_id,
                generation = s.key.generation,
                "a state for a law the prediction helper does not know: no prediction"
            );
            return true;
        };
        copy.law.restore(&s.state);
        let (errors, period) = (&self.errors, copy.period_ticks);
        let assumed = |slot: u64| period.and_then(|p| slot.checked_sub(p)).and_then(|before| errors.get(before));
        let out = &mut *self.out;
        let h = copy.horizon;
        predict_in_place(&mut copy.law, s.slot, &mut out.command_v[..h], &mut out.measured_m[..h], &assumed);
        (out.key, out.pass, out.from_slot, out.count) = (s.key, s.pass, s.slot, h);
        // No room: the loop has not taken the last ones (it is stalled); it takes the newest of
        // what is queued when it returns.
        let _ = self.end.predictions.push(*out);
        self.made.fetch_add(1, Ordering::Relaxed);
        true
    }
}

/// The helper thread's body: predict from every state that comes, until `done`.
pub fn run_helper(mut helper: Helper, done: Arc<AtomicBool>) {
    while !done.load(Ordering::Relaxed) {
        if !helper.pump() {
            helper.adopt();
            std::thread::sleep(if helper.copies.is_empty() { IDLE_POLL } else { POLL });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::lookahead::{LookaheadParams, predict};
    use galfenol_control::{ControlLawParams, ControllerKind};

    fn law(refresh_ticks: u32) -> ControlLaw {
        let config = galfenol_settings::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml")).unwrap();
        let scenario = config.scenario("100hz").unwrap();
        let params = ControlLawParams {
            kind: ControllerKind::HobDob,
            lookahead: Some(LookaheadParams { horizon_ticks: 50, refresh_ticks }),
            ..config.controller
        };
        ControlLaw::new(scenario.law_params(params), scenario.reference.clone()).unwrap()
    }

    const KEY: LawKey = LawKey { run_id: 1, generation: 0 };

    #[test]
    fn the_helper_predicts_what_the_law_would_from_the_loops_state() {
        let mut loop_law = law(1);
        let (mut lp, copies, end) = lookahead_link();
        copies.send(KEY, &loop_law);
        let mut helper = Helper::new(end);
        let mut errors = Vec::new();
        for slot in 0..400u64 {
            let y = 0.98 * loop_law.reference_at_tick_m(slot);
            let out = loop_law.step(slot, y);
            errors.push(out.error_m);
            lp.after_step(KEY, &loop_law, slot, out.error_m);
            assert!(helper.pump(), "a state every tick at refresh 1");
            // The loop takes the newest prediction as it sends the next actuation.
            if slot < 399 {
                lp.for_actuation(KEY, slot + 1, 0.0, 50);
            }
        }
        // The prediction from the state after slot 399, with the error one period (100 ticks at
        // 100 Hz) before assumed again, equals the law's own on a clone.
        // 50 ticks and the slack (a refresh and the helper's delay).
        let mut expected = [0.0; 50 + 1 + HELPER_DELAY_TICKS];
        predict(&loop_law, 399, &mut expected, &|k| errors.get((k - 100) as usize).copied());
        let carried = lp.for_actuation(KEY, 399, 0.0, 50).to_vec();
        assert_eq!(carried, expected[..50].to_vec(), "the horizon's worth");
        // The next actuation carries what lies after it; another law's prediction is never used.
        assert_eq!(lp.for_actuation(KEY, 402, 0.0, 50), &expected[3..53], "still a horizon's worth, from the slack");
        assert!(lp.for_actuation(LawKey { run_id: 1, generation: 1 }, 402, 0.0, 50).is_empty());
        assert_eq!(lp.counts.dropped, 0);
    }

    #[test]
    fn a_state_goes_every_refresh_ticks_and_a_full_queue_drops_without_waiting() {
        let loop_law = law(10);
        let (mut lp, _copies, mut end) = lookahead_link();
        for slot in 0..25u64 {
            lp.after_step(KEY, &loop_law, slot, 0.0);
        }
        let slots: Vec<u64> = std::iter::from_fn(|| end.states.pop().ok()).map(|s| s.slot).collect();
        assert_eq!(slots, vec![0, 10, 20]);
        // Nobody takes them: the loop never waits, it drops and counts.
        let (mut lp, _copies, _end) = lookahead_link();
        for slot in 0..100u64 {
            lp.after_step(KEY, &loop_law, slot * 10, 0.0);
        }
        assert_eq!(lp.counts.dropped, 100 - STATE_QUEUE_DEPTH as u64);
    }

    #[test]
    fn the_resume_steps_the_missed_releases_with_what_the_stage_got() {
        let mut loop_law = law(1);
        let (mut lp, copies, end) = lookahead_link();
        copies.send(KEY, &loop_law);
        let mut helper = Helper::new(end);
        for slot in 0..=300u64 {
            let y = 0.98 * loop_law.reference_at_tick_m(slot);
            let out = loop_law.step(slot, y);
            lp.after_step(KEY, &loop_law, slot, out.error_m);
            helper.pump();
            if slot < 300 {
                lp.for_actuation(KEY, slot, out.command_v, 20);
            }
        }
        let mut twin = loop_law.clone();
        let carried: Vec<f64> = lp.for_actuation(KEY, 300, 0.0, 20).to_vec();
        assert_eq!(carried.len(), 20);
        // Releases 301..=329 missed: 20 predicted, then 9 held; the timeout (100) not reached.
        let p = *lp.predictions.peek().unwrap();
        assert_eq!(lp.resume(KEY, &mut loop_law, 330, 100, 100).0, 29);
        for missed in 301..=320u64 {
            let (u, y) = p.at(missed).unwrap();
            assert_eq!(u, carried[(missed - 301) as usize]);
            twin.step_applied(missed, y, u);
        }
        for missed in 321..=329u64 {
            let y = twin.predicted_measurement_m(missed);
            twin.step_applied(missed, y, carried[19]);
        }
        assert_eq!(loop_law.state(), twin.state(), "the loop's law stepped what the stage got");
        assert_eq!(lp.counts.replayed_ticks, 29);
        // Consecutive releases: nothing to step.
        lp.for_actuation(KEY, 330, 0.0, 20);
        assert_eq!(lp.resume(KEY, &mut loop_law, 331, 100, 100).0, 0);
    }

    #[test]
    fn a_stream_of_live_sets_keeps_two_copies_per_run() {
        let law = law(10);
        let (_lp, copies, end) = lookahead_link();
        let mut helper = Helper::new(end);
        for generation in 0..50u64 {
            copies.send(LawKey { run_id: 1, generation }, &law);
            copies.send(LawKey { run_id: 2, generation: generation / 10 }, &law);
        }
        helper.adopt();
        let mut keys: Vec<(u32, u64)> = helper.copies.iter().map(|c| (c.key.run_id, c.key.generation)).collect();
        keys.sort();
        assert_eq!(keys, vec![(1, 48), (1, 49), (2, 3), (2, 4)]);
    }

    #[test]
    fn past_the_timeout_the_resume_steps_the_safe_state() {
        let mut a = law(1);
        let (mut lp, _copies, _end) = lookahead_link();
        a.step(0, 0.0);
        lp.sent_plain(0, 1.5);
        let mut b = a.clone();
        assert_eq!(lp.resume(KEY, &mut a, 8, 5, 100).0, 7);
        for missed in 1..=7u64 {
            let y = b.predicted_measurement_m(missed);
            b.step_applied(missed, y, if missed < 5 { 1.5 } else { 0.0 });
        }
        assert_eq!(a.state(), b.state());
    }
}
