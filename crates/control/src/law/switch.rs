//! Bumpless switching between laws (DESIGN §11): a new law takes over a running one's state
//! ([`ControlLaw::take_over`]: the HOB's state, the DOB's estimate, the PID's history, the
//! probe), and its command is offset to the old law's on the switch tick, the offset fading out
//! ([`ControlLaw::switch_from`]). Also the history of the last steps and the fade of a dropped
//! disturbance estimate that the switch needs. Never allocates.

use super::*;

/// The bumpless-transfer offset of a switch (DESIGN §11): on the switch tick the new law's
/// command is made equal to the old law's for the same tick and measurement, and the difference
/// fades linearly to zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Offset {
    /// The switch tick: the old law commanded `target_v`.
    Pending { target_v: f64, ticks_total: u64 },
    /// `from_v` fading over the remaining ticks.
    Active { from_v: f64, ticks_left: u64, ticks_total: u64 },
}

/// Steps kept for a bumpless take-over: as many as the longest filter's order.
pub(super) const HISTORY: usize = crate::tustin::MAX_ORDER;

/// What the last steps produced, most recent first: what a new PID needs to continue (errors and
/// applied commands), and the last d̂ and dd̂ a new DOB continues from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct History {
    pub(super) error_m: [f64; HISTORY],
    /// The command applied (after the clamp).
    pub(super) command_v: [f64; HISTORY],
    /// The last step's d̂ and dd̂.
    pub(super) disturbance: DobOutput,
}

impl History {
    #[inline]
    pub(super) fn push(&mut self, error_m: f64, command_v: f64, d: DobOutput) {
        fn shift(a: &mut [f64; HISTORY], v: f64) {
            a.copy_within(0..HISTORY - 1, 1);
            a[0] = v;
        }
        shift(&mut self.error_m, error_m);
        shift(&mut self.command_v, command_v);
        self.disturbance = d;
    }
}

/// A disturbance estimate fading linearly to zero (`hobdob` → `hob`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Fade {
    pub(super) from_n: f64,
    pub(super) ticks_left: u64,
    pub(super) ticks_total: u64,
}

impl Fade {
    /// The fading d̂ and its rate now.
    #[inline]
    pub(super) fn output(&self, period_s: f64) -> DobOutput {
        let total = self.ticks_total as f64;
        DobOutput { force_n: self.from_n * self.ticks_left as f64 / total, force_rate_n_per_s: -self.from_n / (total * period_s) }
    }
}

impl ControlLaw {
    /// Switch to this law from `old` at tick `tick` (measurement `measured_m`), bumplessly:
    /// [`Self::take_over`], then the old law is stepped once more for this tick and this law's
    /// command is offset to match it, the offset fading out over `fade_ticks` (0: no offset, the
    /// new command applies at once). Returns this law's step. `old` is left spent. Does not
    /// allocate.
    pub fn switch_from(&mut self, old: &mut ControlLaw, tick: u64, measured_m: f64, fade_ticks: u64) -> StepOutput {
        self.take_over(old, fade_ticks);
        // What the old law asks for before the clamp: the clamp then gives the command it would
        // have applied (an identical law's offset is exactly zero, clamped or not).
        let target_v = old.step(tick, measured_m).requested_command_v;
        self.offset = (fade_ticks > 0 && target_v.is_finite()).then_some(Offset::Pending { target_v, ticks_total: fade_ticks });
        self.step(tick, measured_m)
    }

    /// The requested command with the switch offset added (and the offset advanced).
    #[inline]
    pub(super) fn with_offset(&mut self, requested_v: f64) -> f64 {
        match self.offset {
            None => requested_v,
            Some(Offset::Pending { target_v, ticks_total }) => {
                let from_v = target_v - requested_v;
                self.offset = if ticks_total > 1 && from_v.is_finite() {
                    Some(Offset::Active { from_v, ticks_left: ticks_total - 1, ticks_total })
                } else {
                    None
                };
                if from_v.is_finite() { target_v } else { requested_v }
            }
            Some(Offset::Active { from_v, ticks_left, ticks_total }) => {
                self.offset = (ticks_left > 1).then_some(Offset::Active { from_v, ticks_left: ticks_left - 1, ticks_total });
                requested_v + from_v * ticks_left as f64 / ticks_total as f64
            }
        }
    }

    /// Take over from `old`, the law that ran until the previous tick, bumplessly (DESIGN §11):
    /// the hysteresis observer's state, the clamp's deviation and ceiling (a resume ramp goes on)
    /// and the reference's phases are carried over; a new DOB is preset so that d̂ and dd̂
    /// continue (from `hob`, `pid` or `nocomp` it starts from zero disturbance); `hobdob` → `hob`
    /// fades the old d̂ out over `fade_ticks` ticks (0: dropped at once); → `pid` presets the
    /// integrator so that the next command is the current one. Call between two steps, never in
    /// one; it does not allocate.
    pub fn take_over(&mut self, old: &ControlLaw, fade_ticks: u64) {
        let observers = |k: ControllerKind| matches!(k, ControllerKind::Hob | ControllerKind::HobDob);
        if observers(self.params.kind) && observers(old.params.kind) {
            self.hob.set_state(old.hob.state());
            self.current_deviation_a = old.current_deviation_a;
        }
        self.ceiling_v = old.ceiling_v.min(self.params.command_limit_v);
        if self.reference == old.reference && self.params.sample_period_s == old.params.sample_period_s {
            self.cursor = old.cursor;
        }
        // The d̂ the stage has been getting: the old observer's, or a fade in progress.
        let h = &old.history;
        let old_disturbance = match (&old.dob, &old.fade) {
            (Some(_), _) => Some(h.disturbance),
            (None, Some(f)) => Some(f.output(old.params.sample_period_s)),
            (None, None) => None,
        };
        self.fade = None;
        let same_dob = old.params.dob == self.params.dob && old.params.model.mechanics == self.params.model.mechanics;
        match (&mut self.dob, old_disturbance) {
            // The same filters: their whole state carries over.
            (Some(dob), Some(_)) if same_dob && old.dob.is_some() => *dob = old.dob.expect("checked"),
            // New filters: preset so that d̂ and dd̂ continue. (Not from the old observer's
            // history: the state a different filter would need to have produced a noisy d̂
            // history is far from any it reaches by itself, and its first steps jump.)
            (Some(dob), Some(d)) => dob.preset(h.error_m[0], d),
            (Some(dob), None) => dob.reset(),
            (None, Some(d)) if self.params.kind == ControllerKind::Hob && fade_ticks > 0 => {
                let ticks_left = match &old.fade {
                    Some(f) if old.dob.is_none() => f.ticks_left.min(fade_ticks),
                    _ => fade_ticks,
                };
                if ticks_left > 0 && d.force_n != 0.0 {
                    let from_n = d.force_n * fade_ticks as f64 / ticks_left as f64;
                    self.fade = Some(Fade { from_n, ticks_left, ticks_total: fade_ticks });
                }
            }
            (None, _) => {}
        }
        if self.params.kind == ControllerKind::Pid {
            if old.params.kind == ControllerKind::Pid && old.params.pid == self.params.pid {
                self.pid = old.pid;
            } else {
                self.pid.preset_from_history(&h.error_m, &h.command_v);
            }
        }
        self.history = old.history;
        // A new parameter set learns afresh (DESIGN §9, issue 15): the trace says so.
        if let Some(l) = &mut self.learning {
            l.reset();
        }
        // The same probe goes on where it was (a set of other keys neither restarts nor repeats
        // it); a new one starts on this tick.
        self.probe_tick = if old.params.probe == self.params.probe { old.probe_tick.min(self.probe_v.len()) } else { 0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::tests::{params, sine_100hz};

    /// A crude plant for the switch tests: y follows the command through a first-order lag, with
    /// a hysteresis-free gain (enough to give every law a realistic error signal).
    fn run(law: &mut ControlLaw, ticks: std::ops::Range<u64>, y: &mut f64) -> Vec<StepOutput> {
        ticks
            .map(|k| {
                let out = law.step(k, *y);
                *y += 0.05 * (out.command_v * 0.4e-6 - *y);
                out
            })
            .collect()
    }

    #[test]
    fn switching_to_an_identical_law_changes_nothing() {
        for kind in [ControllerKind::Hob, ControllerKind::HobDob, ControllerKind::Pid, ControllerKind::NoComp] {
            let (mut a, mut y_a) = (ControlLaw::new(params(kind), sine_100hz()).unwrap(), 0.0);
            let whole = run(&mut a, 0..400, &mut y_a);
            let (mut old, mut y) = (ControlLaw::new(params(kind), sine_100hz()).unwrap(), 0.0);
            let mut before = run(&mut old, 0..200, &mut y);
            let mut new = ControlLaw::new(params(kind), sine_100hz()).unwrap();
            let out = new.switch_from(&mut old, 200, y, 200);
            y += 0.05 * (out.command_v * 0.4e-6 - y);
            before.push(out);
            before.extend(run(&mut new, 201..400, &mut y));
            // The same parameters: every state carries over, the offset is zero, bit for bit.
            for (k, (x, z)) in whole.iter().zip(&before).enumerate() {
                assert_eq!(x.command_v.to_bits(), z.command_v.to_bits(), "{kind} tick {k}: {} vs {}", x.command_v, z.command_v);
            }
            assert_eq!(whole[200].command_v, before[200].command_v, "{kind}: the switch tick commands what the old law would have");
        }
    }

    #[test]
    fn hob_carries_its_state_exactly() {
        let (mut a, mut y_a) = (ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap(), 0.0);
        let whole = run(&mut a, 0..300, &mut y_a);
        let (mut old, mut y) = (ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap(), 0.0);
        run(&mut old, 0..150, &mut y);
        let mut new = ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap();
        new.take_over(&old, 0);
        let rest = run(&mut new, 150..300, &mut y);
        for (x, z) in whole[150..].iter().zip(&rest) {
            assert_eq!(x.command_v.to_bits(), z.command_v.to_bits());
            assert_eq!(x.hysteresis_state_a.to_bits(), z.hysteresis_state_a.to_bits());
        }
    }

    #[test]
    fn hobdob_to_hob_fades_the_disturbance_estimate_out() {
        let (mut old, mut y) = (ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap(), 0.0);
        let before = run(&mut old, 0..300, &mut y);
        let d_last = before.last().unwrap().disturbance_estimate_n;
        assert!(d_last.abs() > 0.0);
        let mut new = ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap();
        new.take_over(&old, 10);
        let after = run(&mut new, 300..320, &mut y);
        for (i, out) in after.iter().enumerate().take(10) {
            let expected = d_last * (10 - i) as f64 / 10.0;
            assert!(
                (out.disturbance_estimate_n - expected).abs() <= 1e-12 * d_last.abs().max(1.0),
                "tick {i}: {}",
                out.disturbance_estimate_n
            );
        }
        assert!(after[10..].iter().all(|o| o.disturbance_estimate_n == 0.0), "faded out after 10 ticks");
    }

    #[test]
    fn a_new_dob_continues_the_old_estimate_and_a_pid_takes_over_finite() {
        let (mut old, mut y) = (ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap(), 0.0);
        let before = run(&mut old, 0..300, &mut y);
        let last = before.last().unwrap();
        let mut p = params(ControllerKind::HobDob);
        p.dob.q = QFilterKind::FourthOrder { bandwidth_hz: 300.0, damping: 0.8 };
        let mut new = ControlLaw::new(p, sine_100hz()).unwrap();
        new.take_over(&old, 0);
        // The same error as the last tick: d̂ continues exactly.
        let est = new.dob.as_ref().unwrap().estimate(last.error_m);
        assert!((est.force_n - last.disturbance_estimate_n).abs() <= 1e-9 * last.disturbance_estimate_n.abs().max(1e-9));
        // From hob (no DOB), hobdob starts from zero disturbance.
        let mut hob = ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap();
        run(&mut hob, 0..300, &mut 0.0);
        let mut fresh = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        fresh.take_over(&hob, 0);
        assert_eq!(fresh.dob.as_ref().unwrap().estimate(0.0).force_n, 0.0);
        // → pid: the PID filter is put where it would be had it commanded the old law's last
        // commands (`Tdf2::preset_from_history`, tested exact in `filter`); its next command is
        // finite and the switch tick's offset makes the first one the old law's.
        let mut pid = ControlLaw::new(params(ControllerKind::Pid), sine_100hz()).unwrap();
        pid.take_over(&old, 0);
        assert!(pid.pid.command(last.error_m).is_finite());
    }

    #[test]
    fn a_switch_offset_fades_out_and_never_gives_nan() {
        let (mut old, mut y) = (ControlLaw::new(params(ControllerKind::Pid), sine_100hz()).unwrap(), 0.0);
        run(&mut old, 0..300, &mut y);
        let mut new = ControlLaw::new(params(ControllerKind::NoComp), sine_100hz()).unwrap();
        let mut reference = old.clone();
        let target = reference.step(300, y).command_v;
        let first = new.switch_from(&mut old, 300, y, 5);
        assert_eq!(first.command_v, target, "the switch tick commands the old law's command");
        let mut plain = ControlLaw::new(params(ControllerKind::NoComp), sine_100hz()).unwrap();
        plain.step(300, y);
        for k in 301..306 {
            let (a, b) = (new.step(k, y), plain.step(k, y));
            assert!(a.command_v.is_finite());
            if k == 305 {
                assert_eq!(a.command_v, b.command_v, "after 5 ticks the offset is gone");
            }
        }
        let mut nan = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        let out = nan.switch_from(&mut ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap(), 0, f64::NAN, 20);
        assert!(out.command_v.is_finite());
    }

    #[test]
    fn a_spoiled_tick_keeps_its_period_out_of_learning_and_a_take_over_learns_afresh() {
        let p = ControlLawParams { learning: Some(crate::learning::LearningParams::new(0.3, 350.0)), ..params(ControllerKind::HobDob) };
        let mut law = ControlLaw::new(p, sine_100hz()).unwrap();
        // 100 Hz, fade-in 0.02 s: periods of 100 ticks from tick 200.
        for k in 0..1000u64 {
            if k == 555 {
                law.spoil_learning_period();
            }
            law.step(k, 0.97 * law.reference_at_tick_m(k));
        }
        let s = *law.learning().unwrap().status();
        assert_eq!((s.periods, s.skipped_periods, s.resets), (8, 1, 0), "{s:?}");
        assert_eq!(s.iteration, 6, "period 3 was not learned from, the others were");
        let mut next = ControlLaw::new(p, sine_100hz()).unwrap();
        let out = next.switch_from(&mut law, 1000, 0.0, 0);
        assert_eq!(out.learning_events & crate::learning::LearningEvents::RESET, crate::learning::LearningEvents::RESET);
        assert_eq!(next.learning().unwrap().status().resets, 1);
    }
}
