//! The assembled control law (DESIGN §4): reference with half-sample preview, feedforward G_s⁻¹,
//! DOB, force-domain HOB, inverse amplifier, clamp with observer anti-windup; and the `nocomp` and
//! `pid` baselines. One `step()` per sample turns y[k] into u_c[k].
//!
//! `ControlLaw::new` discretizes everything; `step()` never allocates, never fails and never reads a
//! clock (time is the tick index times the sample period).

pub use crate::dob::QFilter as QFilterKind;
use crate::dob::{DisturbanceObserver, DobOutput};
use crate::hysteresis_observer::{HobState, HysteresisObserver};
use crate::model::NominalModel;
use crate::pid::Pid;
pub use crate::pid::PidParams;
use crate::reference::{Lead, Reference, TickPhases};
use crate::tustin::TustinError;

/// Which controller runs (DESIGN §4.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ControllerKind {
    /// Inverse linear model only (G_s⁻¹, F/K_l, G_p⁻¹), K_h ignored.
    NoComp,
    /// Feedback only, the PID baseline.
    Pid,
    /// Feedforward with the hysteresis observer.
    Hob,
    /// Feedforward with the hysteresis observer plus the disturbance observer.
    HobDob,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 4] = [Self::NoComp, Self::Pid, Self::Hob, Self::HobDob];

    /// The configuration and CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::NoComp => "nocomp",
            Self::Pid => "pid",
            Self::Hob => "hob",
            Self::HobDob => "hobdob",
        }
    }

    /// Parse a configuration or CLI name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Disturbance-observer settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DobParams {
    /// The Q filter.
    pub q: QFilterKind,
    /// DESIGN §4.7 back-calculation: drive the DOB with d_app = F_app − F_ff (off by default).
    pub back_calculation: bool,
}

/// Everything `ControlLaw::new` needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlLawParams {
    pub kind: ControllerKind,
    /// T in s.
    pub sample_period_s: f64,
    /// What the controller believes about the stage.
    pub model: NominalModel,
    /// ±U_lim, the DAC range in V.
    pub command_limit_v: f64,
    pub dob: DobParams,
    pub pid: PidParams,
    /// DESIGN §4.7: make the observers follow the current the clamped command really produces.
    pub observer_anti_windup: bool,
    /// RK4 substeps of the hysteresis observer per sample (DESIGN: 2).
    pub hob_substeps: u32,
    /// Floor of K_l + K_h·f as a fraction of K_l (DESIGN: 0.05).
    pub slope_floor_fraction: f64,
}

/// What one step produced (for the actuator and for telemetry).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutput {
    /// x_d(t_k) in m (no preview).
    pub reference_m: f64,
    /// e[k] = x_d(t_k) − y[k] in m.
    pub error_m: f64,
    /// u_c[k], the clamped command in V: what goes to the DAC.
    pub command_v: f64,
    /// u[k] before the clamp, in V.
    pub requested_command_v: f64,
    /// Whether the clamp changed the command.
    pub clamped: bool,
    /// d̂ in N (0 without a DOB).
    pub disturbance_estimate_n: f64,
    /// ĥ in A after the step (after anti-windup).
    pub hysteresis_state_a: f64,
    /// Î, the commanded current estimate in A.
    pub current_estimate_a: f64,
    /// F = F_ff + d̂, the commanded force in N.
    pub force_command_n: f64,
}

/// Why a control law could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlLawError {
    /// A filter could not be discretized.
    #[error("cannot discretize a filter: {0}")]
    Tustin(#[from] TustinError),
}

/// The control law of DESIGN §4.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlLaw {
    params: ControlLawParams,
    reference: Reference,
    /// The half-sample preview of the feedforward (DESIGN §4.2).
    preview: Lead,
    /// The reference's phases at t_k + T/2, advanced tick by tick.
    phases: TickPhases,
    dob: Option<DisturbanceObserver>,
    hob: HysteresisObserver,
    pid: Pid,
    /// δI, the clamp-induced current deviation in A (DESIGN §4.7).
    current_deviation_a: f64,
    /// e^(−T/2τ) and e^(−T/τ).
    decay_half: f64,
    decay_full: f64,
    /// The clamp's bound now, V: `command_limit_v` unless a resume ramp lowered it.
    ceiling_v: f64,
}

/// δI below this is reset to zero (DESIGN §4.7).
const DEVIATION_RESET_A: f64 = 1e-9;

impl ControlLaw {
    pub fn new(params: ControlLawParams, reference: Reference) -> Result<Self, ControlLawError> {
        let t = params.sample_period_s;
        let dob = match params.kind {
            ControllerKind::HobDob => Some(DisturbanceObserver::new(params.dob.q, &params.model.mechanics, t)?),
            _ => None,
        };
        let tau = params.model.amplifier.time_constant_s;
        Ok(Self {
            preview: reference.lead(0.5 * t),
            phases: TickPhases::new(&reference, t, 0.5 * t),
            reference,
            dob,
            hob: HysteresisObserver::new(params.model.hysteresis, params.hob_substeps, params.slope_floor_fraction),
            pid: Pid::new(&params.pid, t)?,
            current_deviation_a: 0.0,
            decay_half: (-t / (2.0 * tau)).exp(),
            decay_full: (-t / tau).exp(),
            ceiling_v: params.command_limit_v,
            params,
        })
    }

    pub fn params(&self) -> &ControlLawParams {
        &self.params
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Forget every observer and filter state (the stage is assumed at rest, unenergized).
    pub fn reset(&mut self) {
        if let Some(dob) = &mut self.dob {
            dob.reset();
        }
        self.hob.set_state(HobState::default());
        self.pid.reset();
        self.current_deviation_a = 0.0;
        self.ceiling_v = self.params.command_limit_v;
        self.phases.reset();
    }

    /// Lower the clamp's bound to `ceiling_v` (within 0..=`command_limit_v`): a bumpless resume
    /// ramps it up from 0 V. The observers' anti-windup treats it like the DAC range, so they follow
    /// the command really applied.
    pub fn set_command_ceiling_v(&mut self, ceiling_v: f64) {
        // NaN is 0 V, never "unbounded"; +∞ is the full range.
        self.ceiling_v = if ceiling_v.is_nan() { 0.0 } else { ceiling_v.clamp(0.0, self.params.command_limit_v) };
    }

    /// x_d(t_k) for tick k (no preview).
    #[inline]
    pub fn reference_at_tick_m(&self, tick: u64) -> f64 {
        self.reference.value(tick as f64 * self.params.sample_period_s)
    }

    /// x_d(t_k), and the feedforward G_s⁻¹ at the half-sample preview t_k + T/2 (DESIGN §4.2):
    /// (x_d, F_ff, dF_ff/dt).
    #[inline]
    fn reference_and_feedforward(&mut self, tick: u64) -> (f64, f64, f64) {
        let m = &self.params.model.mechanics;
        let t_s = tick as f64 * self.params.sample_period_s;
        let phases = self.phases.at(&self.reference, tick);
        let (now, r) = self.reference.value_and_lead_derivatives_from(t_s, &self.preview, phases);
        (now, (r.ddx + m.a1 * r.dx + m.a0 * r.x) / m.b0, (r.dddx + m.a1 * r.ddx + m.a0 * r.dx) / m.b0)
    }

    /// Clip to ±U_lim. A non-finite request (which only a non-finite measurement can cause) gives
    /// 0 V, never NaN: the DAC must always receive a number inside its range.
    #[inline]
    fn clamp(&self, requested_v: f64) -> f64 {
        if requested_v.is_finite() { requested_v.clamp(-self.ceiling_v, self.ceiling_v) } else { 0.0 }
    }

    /// One sample: u_c[k] from the measured displacement y[k] (m) at tick k.
    #[inline]
    pub fn step(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let t_s = tick as f64 * self.params.sample_period_s;
        match self.params.kind {
            ControllerKind::Pid => self.step_pid(t_s, measured_m),
            ControllerKind::NoComp => self.step_nocomp(tick, measured_m),
            ControllerKind::Hob | ControllerKind::HobDob => self.step_observers(tick, measured_m),
        }
    }

    /// `pid`: feedback only.
    #[inline]
    fn step_pid(&mut self, t_s: f64, measured_m: f64) -> StepOutput {
        let reference_m = self.reference.value(t_s);
        let error_m = reference_m - measured_m;
        let requested = self.pid.command(error_m);
        let command = self.clamp(requested);
        self.pid.commit(error_m, command);
        StepOutput {
            reference_m,
            error_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            ..StepOutput::default()
        }
    }

    /// `nocomp`: G_s⁻¹, then the linear force law and G_p⁻¹, K_h ignored.
    #[inline]
    fn step_nocomp(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let (reference_m, force, force_rate) = self.reference_and_feedforward(tick);
        let (amp, bw) = (self.params.model.amplifier, self.params.model.hysteresis);
        let current = force / bw.k_l_n_per_a;
        let current_rate = force_rate / bw.k_l_n_per_a;
        let requested = (current + amp.time_constant_s * current_rate) / amp.gain_a_per_v;
        let command = self.clamp(requested);
        StepOutput {
            reference_m,
            error_m: reference_m - measured_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            current_estimate_a: current,
            force_command_n: force,
            ..StepOutput::default()
        }
    }

    /// `hob` and `hobdob`: DESIGN §4.2–4.7.
    #[inline]
    fn step_observers(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let (reference_m, ff, ff_rate) = self.reference_and_feedforward(tick);
        let error_m = reference_m - measured_m;
        let amp = self.params.model.amplifier;
        let dist = match &self.dob {
            Some(dob) => dob.estimate(error_m),
            None => DobOutput::default(),
        };
        let force = ff + dist.force_n;
        let force_rate = ff_rate + dist.force_rate_n_per_s;
        // Eq. (7)–(9), then eq. (2) inverted: u = (Î + τ·dÎ)/K1.
        let inverse = self.hob.invert(force, force_rate);
        let requested = (inverse.current_a + amp.time_constant_s * inverse.current_rate_a_per_s) / amp.gain_a_per_v;
        let command = self.clamp(requested);

        // DESIGN §4.7: the observer follows the current the plant will really see.
        let mut applied = None;
        if self.params.observer_anti_windup {
            let excess_v = command - requested;
            let deviation = self.current_deviation_a;
            if excess_v != 0.0 || deviation != 0.0 {
                let k1 = amp.gain_a_per_v;
                let applied_a = inverse.current_a + deviation * self.decay_half + k1 * excess_v * (1.0 - self.decay_half);
                applied = Some(self.hob.advance_by_current(applied_a));
            }
            let next = deviation * self.decay_full + amp.gain_a_per_v * excess_v * (1.0 - self.decay_full);
            self.current_deviation_a = if next.abs() < DEVIATION_RESET_A { 0.0 } else { next };
        }
        let state = match applied {
            Some(state) => {
                self.hob.commit(state);
                state
            }
            None => {
                self.hob.commit_inverse(&inverse, force);
                self.hob.state()
            }
        };

        if let Some(dob) = &mut self.dob {
            let applied = if self.params.dob.back_calculation { state.force_n - ff } else { dist.force_n };
            dob.commit(error_m, dist.force_n, applied);
        }
        StepOutput {
            reference_m,
            error_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            disturbance_estimate_n: dist.force_n,
            hysteresis_state_a: state.h_a,
            current_estimate_a: inverse.current_a,
            force_command_n: force,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::Sine;

    pub(crate) fn params(kind: ControllerKind) -> ControlLawParams {
        ControlLawParams {
            kind,
            sample_period_s: 1e-4,
            model: NominalModel::PAPER,
            command_limit_v: 100.0,
            dob: DobParams { q: QFilterKind::FourthOrder { bandwidth_hz: 800.0, damping: 0.8 }, back_calculation: false },
            pid: PidParams::DESIGN,
            observer_anti_windup: true,
            hob_substeps: 2,
            slope_floor_fraction: 0.05,
        }
    }

    fn sine_100hz() -> Reference {
        Reference::new(&[Sine { amplitude: 2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap()
    }

    #[test]
    fn zero_reference_and_zero_error_give_zero_command() {
        for kind in ControllerKind::ALL {
            let mut law = ControlLaw::new(params(kind), Reference::zero()).unwrap();
            for k in 0..100 {
                let out = law.step(k, 0.0);
                assert_eq!(out.command_v, 0.0, "{kind}");
            }
        }
    }

    #[test]
    fn first_golden_sample_of_paper_100hz_hobdob() {
        // ../shared/golden/paper-100hz-hobdob.csv, k = 0: u = 0.0030916080545833565 V,
        // ĥ = -3.0565722076786692e-06 A, from y = 0.
        let mut law = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        let out = law.step(0, 0.0);
        assert!((out.command_v - 0.0030916080545833565).abs() < 1e-12, "{}", out.command_v);
        assert!((out.hysteresis_state_a + 3.0565722076786692e-06).abs() < 1e-15, "{}", out.hysteresis_state_a);
    }

    #[test]
    fn clamp_limits_the_command_and_is_reported() {
        let mut p = params(ControllerKind::Hob);
        p.command_limit_v = 1.0;
        let mut law = ControlLaw::new(p, sine_100hz()).unwrap();
        let mut clamped = 0;
        for k in 0..2500 {
            let out = law.step(k, 0.0);
            assert!(out.command_v.abs() <= 1.0);
            if out.clamped {
                clamped += 1;
                assert!(out.requested_command_v.abs() > 1.0);
            }
        }
        assert!(clamped > 100, "a 2 µm 100 Hz sine needs ~44 V; {clamped} clamped samples");
    }

    #[test]
    fn a_ramped_ceiling_bounds_the_command_and_reset_lifts_it() {
        let mut law = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        let ramp = 500u64;
        let mut previous = 0.0f64;
        for k in 0..ramp {
            let ceiling = 100.0 * k as f64 / ramp as f64;
            law.set_command_ceiling_v(ceiling);
            let out = law.step(1000 + k, 0.0);
            assert!(out.command_v.abs() <= ceiling + 1e-12, "tick {k}: {} V over {ceiling} V", out.command_v);
            // The command can move by at most the ceiling's own step per tick while it is bounded.
            if out.clamped {
                assert!(
                    (out.command_v.abs() - previous.abs()).abs() <= 100.0 / ramp as f64 + 1e-9
                        || previous.signum() != out.command_v.signum()
                );
            }
            previous = out.command_v;
        }
        law.set_command_ceiling_v(f64::NAN);
        assert_eq!(law.step(2000, 0.0).command_v, 0.0, "a NaN ceiling is 0 V, never unbounded");
        law.reset();
        let out = law.step(1025, 0.0);
        assert!(out.command_v.abs() > 10.0, "after reset the full range is back: {} V", out.command_v);
    }

    #[test]
    fn anti_windup_changes_nothing_without_clamping() {
        let mut with = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        let mut p = params(ControllerKind::HobDob);
        p.observer_anti_windup = false;
        let mut without = ControlLaw::new(p, sine_100hz()).unwrap();
        for k in 0..2500 {
            let y = with.reference_at_tick_m(k) + 1e-9 * (k as f64 * 0.01).sin();
            let (a, b) = (with.step(k, y), without.step(k, y));
            assert!(!a.clamped);
            assert_eq!(a, b, "k = {k}");
        }
    }

    #[test]
    fn non_finite_measurement_never_reaches_the_dac() {
        for kind in ControllerKind::ALL {
            let mut law = ControlLaw::new(params(kind), sine_100hz()).unwrap();
            law.step(0, 0.0);
            let out = law.step(1, f64::NAN);
            if matches!(kind, ControllerKind::NoComp | ControllerKind::Hob) {
                // Feedforward only: the measurement is not used at all.
                assert!(out.command_v.is_finite() && out.command_v != 0.0);
            } else {
                assert_eq!(out.command_v, 0.0, "{kind}");
            }
        }
    }

    #[test]
    fn controller_names_round_trip() {
        for k in ControllerKind::ALL {
            assert_eq!(ControllerKind::from_name(k.name()), Some(k));
        }
        assert_eq!(ControllerKind::from_name("lqr"), None);
    }
}
