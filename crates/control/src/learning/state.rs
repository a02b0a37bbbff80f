//! The loop's side of learning ([`LearningState`]): the period's error gathered tick by tick,
//! the correction applied, the schedule, the safety limits (freeze and withdraw). Allocates at
//! construction only; called from the real-time thread.

use super::engine::{CORRECTIONS, Outbox};
use super::*;
use std::sync::atomic::{AtomicU64, Ordering};

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// Learning control's state in the law (the loop's side): the correction in use, the period's
/// error being recorded, its figures, and the safety checks. The correction learned from period
/// j's error takes effect at the start of period j + 2, one period later (DESIGN §9: the update
/// has a whole period to run; converges at γ ≤ 0.3). Before the first boundary after the
/// reference's fade-in (and `start_s`) nothing is learned.
///
/// The update runs inline (in `record`, at a period's last tick) while the state holds its
/// [`LearningEngine`]; once the daemon [detaches](Self::detach_engine) it, the period's error goes
/// out through [`take_outgoing`](Self::take_outgoing) and the correction comes back through
/// [`deliver`](Self::deliver): buffers move, nothing is allocated, freed or waited for.
#[derive(Debug, Clone)]
pub struct LearningState {
    id: u64,
    params: LearningParams,
    period: usize,
    /// The first tick of the first learned period.
    start_tick: u64,
    active: Correction,
    /// The active correction counts (false: nothing learned yet, or reset).
    active_valid: bool,
    pending: Option<LearnedCorrection>,
    /// The period's error (empty: no buffer in hand), and one more.
    recording: Box<[f64]>,
    spare_error: Option<Box<[f64]>>,
    /// A period is being measured (false until the first boundary after a reset), and its error
    /// is kept for the update (every tick usable, a buffer in hand, not frozen).
    in_period: bool,
    keep: bool,
    sum_sq_m2: f64,
    max_abs_m: f64,
    /// The period whose correction must be ready at the end of the next one.
    due: Option<u64>,
    epoch: u64,
    min_rms_m: f64,
    /// The rms error of the last period before any correction applied (the plain law's).
    baseline_rms_m: f64,
    /// Learned-from periods in a row whose rms error is above the plain law's.
    worse_periods: u32,
    near_min: u32,
    /// Withdrawal after a freeze: the correction fades to zero over one period from this tick.
    withdraw_from: Option<u64>,
    last_tick: u64,
    outbox: Outbox,
    engine: Option<Box<LearningEngine>>,
    status: LearningStatus,
    events: u32,
}

impl PartialEq for LearningState {
    fn eq(&self, other: &Self) -> bool {
        self.params == other.params && self.period == other.period && self.start_tick == other.start_tick
    }
}

impl LearningState {
    /// Learning `reference` (exactly periodic in samples) at `sample_period_s`, with its update
    /// inline. Allocates its buffers (four corrections, two error buffers) here, never later.
    pub fn new(reference: &Reference, sample_period_s: f64, params: LearningParams) -> Result<Self, LearningError> {
        let (n, start_tick) = schedule(reference, sample_period_s, &params)?;
        let learner = Learner::new(n, sample_period_s, params)?;
        if !(params.limit_m.is_finite() && params.limit_m > 0.0) {
            return Err(LearningError::Limit(params.limit_m));
        }
        if params.divergence_periods < 2 {
            return Err(LearningError::DivergencePeriods(params.divergence_periods));
        }
        let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        let mut spares = Vec::with_capacity(CORRECTIONS);
        spares.extend((1..CORRECTIONS).map(|_| Correction::zero(n)));
        Ok(Self {
            id,
            params,
            period: n,
            start_tick,
            active: Correction::zero(n),
            active_valid: false,
            pending: None,
            recording: vec![0.0; n].into_boxed_slice(),
            spare_error: Some(vec![0.0; n].into_boxed_slice()),
            in_period: false,
            keep: false,
            sum_sq_m2: 0.0,
            max_abs_m: 0.0,
            due: None,
            epoch: 0,
            min_rms_m: f64::INFINITY,
            baseline_rms_m: f64::INFINITY,
            worse_periods: 0,
            near_min: 0,
            withdraw_from: None,
            last_tick: 0,
            outbox: Outbox::new(),
            engine: Some(Box::new(LearningEngine { id, learner, epoch: 0, latest_m: vec![0.0; n].into_boxed_slice(), spares, updates: 0 })),
            status: LearningStatus::default(),
            events: 0,
        })
    }

    pub fn period_samples(&self) -> usize {
        self.period
    }

    /// The first tick of the first learned period.
    pub fn start_tick(&self) -> u64 {
        self.start_tick
    }

    pub fn params(&self) -> &LearningParams {
        &self.params
    }

    pub fn status(&self) -> &LearningStatus {
        &self.status
    }

    /// The identity of this state: jobs, corrections and buffers carry it.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Take the update out, to run it elsewhere (a helper thread); from then on the loop moves the
    /// messages ([`take_outgoing`](Self::take_outgoing), [`deliver`](Self::deliver)). Call before
    /// the law runs.
    pub fn detach_engine(&mut self) -> Option<Box<LearningEngine>> {
        self.engine.take()
    }

    /// The next message for the update (a period's error, a spent correction), if any.
    #[inline]
    pub fn take_outgoing(&mut self) -> Option<ToEngine> {
        self.outbox.pop()
    }

    /// A message from the update. One that belongs to another learning state is handed back
    /// (the caller returns it to the update, to be dropped there). Does not allocate or free.
    pub fn deliver(&mut self, message: FromEngine) -> Result<(), FromEngine> {
        match message {
            FromEngine::Learned(c) if c.id == self.id => {
                if c.epoch != self.epoch || self.status.phase.is_frozen() {
                    self.retire(c.correction);
                } else if c.max_abs_m.is_nan() || c.max_abs_m > self.params.limit_m {
                    self.retire(c.correction);
                    self.freeze(LearningPhase::FrozenBound);
                } else if let Some(old) = self.pending.replace(c) {
                    self.retire(old.correction);
                }
                Ok(())
            }
            FromEngine::Buffer { id, error_m } if id == self.id && error_m.len() == self.period => {
                if self.recording.is_empty() {
                    self.recording = error_m;
                } else if self.spare_error.is_none() {
                    self.spare_error = Some(error_m);
                } else {
                    return Err(FromEngine::Buffer { id, error_m });
                }
                Ok(())
            }
            other => Err(other),
        }
    }

    /// Whether the correction due at the end of tick `tick` has not arrived yet: a loop that may
    /// wait (lockstep) waits for it before stepping `tick`, so that it runs exactly as the inline
    /// update does; a real-time loop never waits (the correction is counted late and applied a
    /// period later).
    #[inline]
    pub fn awaiting(&self, tick: u64) -> bool {
        tick >= self.start_tick
            && (tick - self.start_tick) % self.period as u64 == self.period as u64 - 1
            && self.due.is_some()
            && self.pending.as_ref().is_none_or(|p| Some(p.index) != self.due)
    }

    /// Δ at tick `tick`, and Δ with its first three derivatives at the tick's half-sample preview
    /// (all zero before learning, after a reset, and once a withdrawal is over).
    #[inline]
    pub fn correction(&self, tick: u64) -> (f64, [f64; 4]) {
        if !self.active_valid || tick < self.start_tick {
            return (0.0, [0.0; 4]);
        }
        let n = ((tick - self.start_tick) % self.period as u64) as usize;
        let (d, p) = (self.active.at_tick_m[n], self.active.preview[n]);
        match self.withdraw_from {
            None => (d, p),
            Some(from) => {
                let s = (1.0 - tick.saturating_sub(from) as f64 / self.period as f64).max(0.0);
                (s * d, [s * p[0], s * p[1], s * p[2], s * p[3]])
            }
        }
    }

    /// The events since the last call ([`LearningEvents`] bits), cleared.
    #[inline]
    pub fn take_events(&mut self) -> u32 {
        std::mem::take(&mut self.events)
    }

    /// Record e = x_d − y_meas of tick `tick` (`usable`: the tick ran the full law, not a resume
    /// ramp). At a period's last tick the period's figures are computed, the correction learned
    /// from the previous period takes effect for the next tick, and this period's error goes to
    /// the update.
    #[inline]
    pub fn record(&mut self, tick: u64, error_m: f64, usable: bool) {
        if tick < self.start_tick {
            return;
        }
        self.last_tick = tick;
        let rel = tick - self.start_tick;
        let (n, index) = ((rel % self.period as u64) as usize, rel / self.period as u64);
        if n == 0 {
            self.begin_period();
        }
        if !self.in_period {
            return;
        }
        self.sum_sq_m2 += error_m * error_m;
        self.max_abs_m = self.max_abs_m.max(error_m.abs());
        if self.keep {
            self.recording[n] = error_m;
            self.keep = usable && error_m.is_finite();
        }
        if n + 1 == self.period {
            self.end_period(index);
        }
    }

    fn begin_period(&mut self) {
        self.in_period = true;
        self.sum_sq_m2 = 0.0;
        self.max_abs_m = 0.0;
        if self.recording.is_empty()
            && let Some(b) = self.spare_error.take()
        {
            self.recording = b;
        }
        self.keep = !self.status.phase.is_frozen() && !self.recording.is_empty();
    }

    fn end_period(&mut self, index: u64) {
        self.in_period = false;
        // The correction learned from the previous period takes effect now.
        if !self.status.phase.is_frozen() {
            match self.pending.take() {
                Some(p) => {
                    let old = std::mem::replace(&mut self.active, p.correction);
                    self.retire(old);
                    self.active_valid = true;
                    self.status.correction_max_m = p.max_abs_m;
                    self.status.iteration += 1;
                    self.events |= LearningEvents::APPLIED;
                    if self.due == Some(p.index) {
                        self.due = None;
                    }
                }
                None if self.due.is_some() => {
                    self.status.late_updates += 1;
                    self.due = None;
                }
                None => {}
            }
        }
        // The period's figures, and the safety checks on them.
        let rms_m = (self.sum_sq_m2 / self.period as f64).sqrt();
        self.status.last_rms_error_m = rms_m;
        self.status.last_max_error_m = self.max_abs_m;
        self.status.periods += 1;
        self.events |= LearningEvents::PERIOD_END;
        if self.status.iteration == 0 || (self.status.iteration == 1 && self.events & LearningEvents::APPLIED != 0) {
            // No correction acted on this period yet: the plain law's error (from a clean period
            // where there is one).
            if self.keep || self.baseline_rms_m.is_infinite() {
                self.baseline_rms_m = rms_m;
            }
        } else if !self.status.phase.is_frozen() && self.keep {
            // (A period not learned from, a stall or a missing sample in it, says nothing about
            // learning: it neither counts nor breaks a run of worse periods.)
            self.worse_periods = if rms_m > self.baseline_rms_m { self.worse_periods + 1 } else { 0 };
            self.min_rms_m = self.min_rms_m.min(rms_m);
            self.near_min = if rms_m <= 1.2 * self.min_rms_m { self.near_min + 1 } else { 0 };
            if self.worse_periods >= self.params.divergence_periods {
                self.freeze(LearningPhase::FrozenDivergence);
            } else {
                self.status.phase =
                    if self.status.iteration >= 5 && self.near_min >= 5 { LearningPhase::Converged } else { LearningPhase::Learning };
            }
        }
        // This period's error goes to the update.
        if self.keep && !self.status.phase.is_frozen() {
            let error_m = std::mem::take(&mut self.recording);
            self.send(ToEngine::Period(PeriodJob { id: self.id, epoch: self.epoch, index, error_m }));
            self.due = Some(index);
            if self.status.phase == LearningPhase::Waiting {
                self.status.phase = LearningPhase::Learning;
            }
        } else if !self.status.phase.is_frozen() {
            self.status.skipped_periods += 1;
        }
        self.keep = false;
        self.pump();
    }

    /// Stop learning and withdraw the correction over one period.
    fn freeze(&mut self, phase: LearningPhase) {
        self.status.phase = phase;
        self.events |= LearningEvents::FROZEN;
        if let Some(p) = self.pending.take() {
            self.retire(p.correction);
        }
        self.due = None;
        if self.active_valid && self.withdraw_from.is_none() {
            self.withdraw_from = Some(self.last_tick + 1);
        }
    }

    /// The period in progress is not to be learned from (a tick without a fresh sample, a skipped
    /// release: its error is not the repeating one). Its figures still count.
    #[inline]
    pub fn spoil_period(&mut self) {
        self.keep = false;
    }

    /// Forget everything learned (a new run, a fault's recovery): the correction is zero at once,
    /// learning starts again at the next period boundary, a freeze is lifted.
    pub fn reset(&mut self) {
        self.epoch += 1;
        self.active_valid = false;
        self.withdraw_from = None;
        if let Some(p) = self.pending.take() {
            self.retire(p.correction);
        }
        self.due = None;
        self.in_period = false;
        self.keep = false;
        self.min_rms_m = f64::INFINITY;
        self.baseline_rms_m = f64::INFINITY;
        self.worse_periods = 0;
        self.near_min = 0;
        self.status = LearningStatus {
            resets: self.status.resets + 1,
            late_updates: self.status.late_updates,
            skipped_periods: self.status.skipped_periods,
            leaked_messages: self.status.leaked_messages,
            ..LearningStatus::default()
        };
        self.events |= LearningEvents::RESET;
    }

    fn retire(&mut self, correction: Correction) {
        self.send(ToEngine::Spare { id: self.id, correction });
    }

    fn send(&mut self, message: ToEngine) {
        if let Err(m) = self.outbox.push(message) {
            self.status.leaked_messages += 1;
            std::mem::forget(m);
        }
    }

    /// With the update inline: run it on what is queued.
    fn pump(&mut self) {
        let Some(mut engine) = self.engine.take() else { return };
        while let Some(m) = self.outbox.pop() {
            let mut back: [Option<FromEngine>; 2] = [None, None];
            let mut k = 0;
            engine.handle(m, |r| {
                back[k] = Some(r);
                k += 1;
            });
            for r in back.into_iter().flatten() {
                // Inline, everything is this state's.
                let _ = self.deliver(r);
            }
        }
        self.engine = Some(engine);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learning::update::tests::reference;
    use crate::reference::Sine;
    use std::f64::consts::PI;

    const T: f64 = 1e-4;

    /// A loop whose error is a repeating disturbance minus `sign`·Δ (the ideal x_d' → y = 1 loop
    /// for sign 1), through `state`; returns Δ at every tick. `engine`: the update detached,
    /// its messages moved by hand, each result delivered `delay` ticks after its job left.
    fn run_loop(state: &mut LearningState, ticks: u64, sign: f64, mut engine: Option<(&mut LearningEngine, u64)>) -> Vec<f64> {
        let n = state.period_samples() as f64;
        let mut in_flight: Vec<(u64, FromEngine)> = Vec::new();
        let mut deltas = Vec::new();
        for tick in 0..ticks {
            if let Some((engine, delay)) = &mut engine {
                while let Some(m) = state.take_outgoing() {
                    engine.handle(m, |r| in_flight.push((tick + *delay, r)));
                }
                while let Some(i) = in_flight.iter().position(|(at, _)| *at <= tick) {
                    let (_, r) = in_flight.remove(i);
                    state.deliver(r).unwrap();
                }
            }
            let phase = 2.0 * PI * tick as f64 / n;
            let disturbance_m = 1e-8 * phase.sin() + 4e-9 * (3.0 * phase + 0.4).cos();
            let (delta_m, _) = state.correction(tick);
            deltas.push(delta_m);
            state.record(tick, disturbance_m - sign * delta_m, true);
        }
        deltas
    }

    fn learning_state(params: LearningParams) -> LearningState {
        // 100 Hz at 10 kHz, no fade-in: periods of 100 ticks from tick 0.
        LearningState::new(&reference(&[(1e-6, 100.0)]), T, params).unwrap()
    }

    #[test]
    fn the_detached_update_gives_the_inline_corrections_exactly_and_converges() {
        let p = LearningParams::new(0.3, 1000.0);
        let mut inline = learning_state(p);
        let a = run_loop(&mut inline, 6000, 1.0, None);
        let mut detached = learning_state(p);
        let mut engine = detached.detach_engine().expect("inline until detached");
        assert!(detached.detach_engine().is_none());
        // Each result arrives 60 ticks after its job: before its period's end, as a helper does.
        let b = run_loop(&mut detached, 6000, 1.0, Some((&mut engine, 60)));
        assert_eq!(a, b, "the hand-over changes nothing");
        assert_eq!(inline.status().iteration, 59, "job j applies from period j + 2");
        assert_eq!(inline.status().late_updates + detached.status().late_updates, 0);
        // e = d − Δ → (1 − Q)·d: the last period's error is far below the disturbance.
        assert!(inline.status().last_max_error_m < 1e-11, "{}", inline.status().last_max_error_m);
        assert_eq!(inline.status().phase, LearningPhase::Converged);
        assert!(a[..200].iter().all(|&d| d == 0.0), "nothing applied before period 2");
    }

    #[test]
    fn a_late_correction_is_counted_and_applied_a_period_later() {
        let p = LearningParams::new(0.3, 1000.0);
        let mut state = learning_state(p);
        let mut engine = state.detach_engine().unwrap();
        // 150 ticks: every result misses its period's end by 50 ticks.
        run_loop(&mut state, 1000, 1.0, Some((&mut engine, 150)));
        let s = state.status();
        assert!(s.late_updates >= 3, "{s:?}");
        assert!(s.iteration >= 3, "late corrections are still applied: {s:?}");
        assert!(!state.awaiting(0));
    }

    #[test]
    fn awaiting_says_when_a_lockstep_loop_must_wait_for_the_update() {
        let mut state = learning_state(LearningParams::new(0.3, 1000.0));
        let mut engine = state.detach_engine().unwrap();
        for tick in 0..199 {
            assert!(!state.awaiting(tick), "tick {tick}");
            state.record(tick, 1e-9, true);
        }
        // Period 0's job is out; its correction is due at the end of tick 199.
        assert!(state.awaiting(199));
        while let Some(m) = state.take_outgoing() {
            let mut back = Vec::new();
            engine.handle(m, |r| back.push(r));
            for r in back {
                state.deliver(r).unwrap();
            }
        }
        assert!(!state.awaiting(199));
    }

    #[test]
    fn a_diverging_loop_freezes_and_withdraws_the_correction() {
        // The wrong sign: Δ adds to the error, which grows period after period.
        let mut state = learning_state(LearningParams::new(0.5, 1000.0));
        let deltas = run_loop(&mut state, 5000, -1.0, None);
        let s = *state.status();
        assert_eq!(s.phase, LearningPhase::FrozenDivergence, "{s:?}");
        assert!(s.iteration < 12, "froze within a few periods: {s:?}");
        assert!(deltas[4900..].iter().all(|&d| d == 0.0), "withdrawn");
        assert!(deltas.iter().map(|d| d.abs()).fold(0.0, f64::max) < 1e-7, "never grew without bound");
    }

    #[test]
    fn a_correction_beyond_the_bound_is_never_applied() {
        let mut state = learning_state(LearningParams { limit_m: 5e-9, ..LearningParams::new(0.3, 1000.0) });
        let deltas = run_loop(&mut state, 3000, 1.0, None);
        assert_eq!(state.status().phase, LearningPhase::FrozenBound);
        assert!(deltas.iter().all(|d| d.abs() <= 5e-9 * (1.0 + 1e-12)), "bounded");
    }

    #[test]
    fn a_reset_forgets_the_correction_and_learning_restarts_at_the_next_boundary() {
        let mut state = learning_state(LearningParams::new(0.3, 1000.0));
        run_loop(&mut state, 1000, 1.0, None);
        assert!(state.correction(1000).0 != 0.0);
        state.take_events();
        state.reset();
        assert_eq!(state.take_events() & LearningEvents::RESET, LearningEvents::RESET);
        assert_eq!(state.correction(1000).0, 0.0);
        assert_eq!((state.status().iteration, state.status().resets, state.status().phase), (0, 1, LearningPhase::Waiting));
        // Mid-period: that period is not measured; the next one is.
        for tick in 1050..1100 {
            state.record(tick, 1e-9, true);
        }
        assert_eq!(state.status().periods, 0);
        for tick in 1100..1400 {
            state.record(tick, 1e-9, true);
        }
        assert_eq!((state.status().periods, state.status().iteration), (3, 2));
        // A period with a resume ramp in it is measured, not learned from.
        let skipped = state.status().skipped_periods;
        for tick in 1400..1500 {
            state.record(tick, 1e-9, tick != 1450);
        }
        assert_eq!(state.status().skipped_periods, skipped + 1);
    }

    #[test]
    fn a_start_time_and_a_fade_in_delay_learning_to_a_period_boundary() {
        let r = Reference::sines(&[Sine { amplitude: 1e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.025).unwrap();
        assert_eq!(LearningState::new(&r, T, LearningParams::new(0.3, 350.0)).unwrap().start_tick(), 300);
        let p = LearningParams { start_s: 0.1, ..LearningParams::new(0.3, 350.0) };
        assert_eq!(LearningState::new(&r, T, p).unwrap().start_tick(), 1000);
        for (bad, e) in [
            (LearningParams { start_s: -1.0, ..p }, LearningError::Start(-1.0)),
            (LearningParams { limit_m: 0.0, ..p }, LearningError::Limit(0.0)),
            (LearningParams { divergence_periods: 1, ..p }, LearningError::DivergencePeriods(1)),
        ] {
            assert_eq!(LearningState::new(&r, T, bad).unwrap_err(), e);
        }
    }
}
