//! The law's state that changes tick by tick, as one fixed-size value ([`LawState`]), and a step
//! with the command the stage really got ([`ControlLaw::step_applied`]): what riding through a
//! stall needs (DESIGN §13). The daemon's loop copies the state out after a step and hands it to
//! its prediction helper, which restores it into its own copy of the law and steps that ahead;
//! after a stall the loop steps through the ticks it missed with the commands the I/O side
//! applied. Neither ever allocates; what a law builds once (its parameters, reference, excitation
//! and probe programs, learning's correction) is not part of the state.

use super::*;

/// The tick-by-tick state of a [`ControlLaw`]: observers, filters, the reference's phases, the
/// clamp's ceiling, the switch's fades and the probe's position. Learning control's correction
/// and recorded period are not in it (a law restored from it keeps its own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawState {
    cursor: ReferenceCursor,
    dob: Option<DisturbanceObserver>,
    hob: HobState,
    pid: Pid,
    current_deviation_a: f64,
    ceiling_v: f64,
    history: History,
    fade: Option<Fade>,
    offset: Option<Offset>,
    probe_tick: usize,
}

impl ControlLaw {
    /// The state after the last step (a copy of a few hundred bytes; no allocation).
    #[inline]
    pub fn state(&self) -> LawState {
        LawState {
            cursor: self.cursor,
            dob: self.dob,
            hob: self.hob.state(),
            pid: self.pid,
            current_deviation_a: self.current_deviation_a,
            ceiling_v: self.ceiling_v,
            history: self.history,
            fade: self.fade,
            offset: self.offset,
            probe_tick: self.probe_tick,
        }
    }

    /// Continue from `state`, taken from this law or from a copy of it (a law of other
    /// parameters would be given observers that do not fit it: the caller matches laws).
    pub fn restore(&mut self, state: &LawState) {
        self.cursor = state.cursor;
        self.dob = state.dob;
        self.hob.set_state(state.hob);
        self.pid = state.pid;
        self.current_deviation_a = state.current_deviation_a;
        self.ceiling_v = state.ceiling_v;
        self.history = state.history;
        self.fade = state.fade;
        self.offset = state.offset;
        self.probe_tick = state.probe_tick.min(self.probe_v.len());
    }

    /// A copy of this law without learning control (the prediction helper's: the correction is
    /// the loop's alone, and the copy must not record periods or send messages).
    pub fn without_learning(&self) -> ControlLaw {
        let mut copy = self.clone();
        copy.learning = None;
        copy.params.learning = None;
        copy
    }

    /// One step at tick `tick` with measurement `measured_m`, whose command is `applied_v`, the
    /// command the stage really got (a prediction or a held command played while the loop
    /// stalled), whatever the law would have asked for: the observers follow the current it
    /// produces as they follow a clamped command (DESIGN §4.7), the DOB and the history record it.
    #[inline]
    pub fn step_applied(&mut self, tick: u64, measured_m: f64, applied_v: f64) -> StepOutput {
        self.forced_command_v = Some(applied_v);
        let out = self.step(tick, measured_m);
        self.forced_command_v = None;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law(kind: ControllerKind) -> ControlLaw {
        let reference = Reference::sines(&[crate::Sine { amplitude: 0.5e-6, frequency_hz: 20.0, phase_rad: 0.0 }], 0.01).unwrap();
        ControlLaw::new(ControlLawParams::design(kind, 1e-4), reference).unwrap()
    }

    #[test]
    fn a_copy_restored_from_the_state_steps_as_the_law_does() {
        for kind in ControllerKind::ALL {
            let mut a = law(kind);
            let mut b = a.without_learning();
            for k in 0..700u64 {
                a.step(k, 0.9 * a.reference_at_tick_m(k));
            }
            // The copy ran elsewhere, then takes the state.
            for k in 0..50u64 {
                b.step(k, 0.0);
            }
            b.restore(&a.state());
            for k in 700..1000u64 {
                let y = 0.95 * a.reference_at_tick_m(k);
                assert_eq!(a.step(k, y), b.step(k, y), "{kind} at tick {k}");
            }
            assert_eq!(a.state(), b.state(), "{kind}");
        }
    }

    #[test]
    fn a_step_with_the_laws_own_command_is_the_plain_step_and_another_is_followed() {
        let (mut a, mut b, mut c) = (law(ControllerKind::HobDob), law(ControllerKind::HobDob), law(ControllerKind::HobDob));
        for k in 0..500u64 {
            let y = a.reference_at_tick_m(k);
            let out = a.step(k, y);
            assert_eq!(b.step_applied(k, y, out.command_v), out, "tick {k}");
            c.step(k, y);
        }
        assert_eq!(a.state(), b.state());
        // A command other than the law's: recorded as applied, and the observers follow it (the
        // next step differs from the law's that applied its own).
        let y = a.reference_at_tick_m(500);
        let own = a.step(500, y);
        assert!(!own.clamped && own.command_v.abs() < 9.0, "{own:?}");
        let forced = c.step_applied(500, y, own.command_v + 0.5);
        assert_eq!(forced.command_v, own.command_v + 0.5);
        assert_eq!(c.history.command_v[0], own.command_v + 0.5);
        assert_ne!(a.hob.state(), c.hob.state(), "the observer follows the current of the command applied");
        let y = a.reference_at_tick_m(501);
        assert_ne!(a.step(501, y).command_v, c.step(501, y).command_v);
        assert_eq!(c.forced_command_v, None, "the forcing is for that step only");
    }
}
