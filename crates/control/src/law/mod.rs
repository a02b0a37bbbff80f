//! The assembled control law (DESIGN §4): reference with half-sample preview, feedforward G_s⁻¹,
//! DOB, force-domain HOB, inverse amplifier, clamp with observer anti-windup; and the `nocomp` and
//! `pid` baselines. One `step()` per sample turns y[k] into u_c[k].
//!
//! `ControlLaw::new` discretizes everything; `step()` never allocates, never fails and never reads a
//! clock (time is the tick index times the sample period). Bumpless switching between laws is in
//! [`switch`].

pub use crate::dob::QFilter as QFilterKind;
use crate::dob::{DisturbanceObserver, DobOutput};
use crate::hysteresis_observer::{HobState, HysteresisObserver};
use crate::learning::{LearningError, LearningParams, LearningState};
use crate::model::NominalModel;
use crate::pid::Pid;
pub use crate::pid::PidParams;
use crate::program::{ExcitationParams, MultisineSegment, Program, ProgramError};
use crate::reference::{Reference, ReferenceCursor};
use crate::tustin::TustinError;
use switch::{Fade, History, Offset};

mod state;
mod switch;
pub use state::LawState;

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
    /// No control: plays an excitation program open loop (identification, DESIGN §10), with the
    /// clamp and the command ceiling of every other kind. Not among [`Self::ALL`].
    Excite,
}

impl ControllerKind {
    /// The closed-loop controllers (what experiments compare and the daemon may switch to).
    pub const ALL: [ControllerKind; 4] = [Self::NoComp, Self::Pid, Self::Hob, Self::HobDob];
    /// Every kind a configuration may name.
    pub const NAMED: [ControllerKind; 5] = [Self::NoComp, Self::Pid, Self::Hob, Self::HobDob, Self::Excite];

    /// The configuration and CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::NoComp => "nocomp",
            Self::Pid => "pid",
            Self::Hob => "hob",
            Self::HobDob => "hobdob",
            Self::Excite => "excite",
        }
    }

    /// Parse a configuration or CLI name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::NAMED.into_iter().find(|k| k.name() == name)
    }

    /// `name` if it is one of `kinds` ([`Self::ALL`] or [`Self::NAMED`]), or an error naming it
    /// and listing them: the one wording of every place that takes a controller's name.
    pub fn parse_among(name: &str, kinds: &[ControllerKind]) -> Result<Self, UnknownController> {
        kinds.iter().copied().find(|k| k.name() == name).ok_or_else(|| UnknownController {
            name: name.to_owned(),
            expected: kinds.iter().map(|k| k.name()).collect::<Vec<_>>().join(", "),
        })
    }
}

/// A controller name that is none of the kinds a place accepts.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown controller \"{name}\"; expected one of {expected}")]
pub struct UnknownController {
    pub name: String,
    /// The accepted names, comma-separated.
    pub expected: String,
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
    /// What the `excite` kind plays (ignored by the others).
    pub excitation: ExcitationParams,
    /// The live FRF's probe (issue 14): a multisine added to the command of a closed-loop kind
    /// once, from the tick this law takes over a running loop (a live parameter set), for its
    /// transient, measured and fade-out periods; [`ControlLaw::reset`] (a run's start, a fault's
    /// recovery) ends it. `None`: no probe. The `excite` kind refuses one.
    pub probe: Option<MultisineSegment>,
    /// Learning control (DESIGN §9, issue 15): `hob` and `hobdob` learn the repeating error of an
    /// exactly periodic reference. `None`: off.
    pub learning: Option<LearningParams>,
    /// Riding through a stall (DESIGN §13): the commands predicted ahead of each actuation.
    /// `None`: off (the I/O side holds the last command, as without it). The law's step ignores
    /// it; what runs the law makes the predictions ([`crate::lookahead::predict`]).
    pub lookahead: Option<crate::lookahead::LookaheadParams>,
}

impl ControlLawParams {
    /// DESIGN's law of `kind` at `sample_period_s` on the paper's nominal model, for tests,
    /// benches and tools that build a law without a configuration: a ±10 V DAC, the fourth-order
    /// Q filter at 600 Hz (ζ 0.8) without back-calculation, DESIGN's PID, observer anti-windup,
    /// 2 RK4 substeps, a slope floor of 5 %, the standard excitation, no probe, no learning. A
    /// configuration's law comes from `galfenol-settings`, never from here.
    pub fn design(kind: ControllerKind, sample_period_s: f64) -> Self {
        let command_limit_v = 10.0;
        Self {
            kind,
            sample_period_s,
            model: NominalModel::PAPER,
            command_limit_v,
            dob: DobParams { q: QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, back_calculation: false },
            pid: PidParams::DESIGN,
            observer_anti_windup: true,
            hob_substeps: 2,
            slope_floor_fraction: 0.05,
            excitation: crate::program::ExcitationParams::standard(sample_period_s, command_limit_v),
            probe: None,
            learning: None,
            lookahead: None,
        }
    }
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
    /// The probe's value this tick, V (0 without one): included in `requested_command_v`.
    pub probe_v: f64,
    /// The learned correction Δ added to the reference this tick, m (0 without learning).
    pub learned_correction_m: f64,
    /// What happened to learning since the previous step: [`LearningEvents`](crate::learning::LearningEvents) bits.
    pub learning_events: u32,
}

/// Why a control law could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlLawError {
    /// A filter could not be discretized.
    #[error("cannot discretize a filter: {0}")]
    Tustin(#[from] TustinError),
    /// The `excite` kind's program was refused.
    #[error("excitation refused: {0}")]
    Excitation(#[from] ProgramError),
    /// The probe was refused.
    #[error("probe refused: {0}")]
    Probe(ProgramError),
    /// Learning was refused (the reference is not periodic, a bad gain or cut-off).
    #[error("learning refused: {0}")]
    Learning(LearningError),
    /// Learning needs the feedforward: `hob` or `hobdob`.
    #[error("learning refused: it works with hob and hobdob, not {0}")]
    LearningWithKind(ControllerKind),
    /// The `excite` kind plays its own program: a probe on top of it is refused.
    #[error("probe refused: the excite kind plays its own program (a probe adds to a closed-loop controller)")]
    ProbeWithExcite,
}

/// The control law of DESIGN §4.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlLaw {
    params: ControlLawParams,
    reference: Reference,
    /// The reference's evaluation at t_k and, for the feedforward, at the half-sample preview
    /// t_k + T/2 (DESIGN §4.2), advanced tick by tick.
    cursor: ReferenceCursor,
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
    /// What the last steps produced (most recent first), for a law that takes over from this one.
    history: History,
    /// `hob` after `hobdob`: the old d̂ fading out.
    fade: Option<Fade>,
    /// After a switch: the difference between the old law's command and this one's, fading out.
    offset: Option<Offset>,
    /// The `excite` kind's command, one value per tick (empty for the other kinds).
    excitation_v: Box<[f64]>,
    /// The probe's command, one value per tick of its program (empty: no probe).
    probe_v: Box<[f64]>,
    /// The probe's next tick (`probe_v.len()`: played out or ended).
    probe_tick: usize,
    /// Learning control's correction and the period being recorded.
    learning: Option<LearningState>,
    /// The next step's period is not to be learned from ([`Self::spoil_learning_period`]).
    learning_spoiled: bool,
    /// The command of the next step, whatever the law asks for ([`Self::step_applied`]).
    forced_command_v: Option<f64>,
}

/// δI below this is reset to zero (DESIGN §4.7).
const DEVIATION_RESET_A: f64 = 1e-9;

impl ControlLaw {
    pub fn new(params: ControlLawParams, reference: Reference) -> Result<Self, ControlLawError> {
        if params.kind == ControllerKind::Excite {
            let program = Program::build(&params.excitation.spec(params.sample_period_s, params.command_limit_v))?;
            return Self::excite(params, reference, &program);
        }
        Self::build(params, reference, Box::default())
    }

    /// The `excite` kind playing `program` (which may hold a user's command), clamped at the
    /// command limit like every law. After the program's end it commands 0 V.
    pub fn excite(params: ControlLawParams, reference: Reference, program: &Program) -> Result<Self, ControlLawError> {
        Self::build(ControlLawParams { kind: ControllerKind::Excite, ..params }, reference, program.command_v.clone().into_boxed_slice())
    }

    fn build(params: ControlLawParams, reference: Reference, excitation_v: Box<[f64]>) -> Result<Self, ControlLawError> {
        let t = params.sample_period_s;
        let probe_v: Box<[f64]> = match (&params.probe, params.kind) {
            (None, _) => Box::default(),
            (Some(_), ControllerKind::Excite) => return Err(ControlLawError::ProbeWithExcite),
            (Some(segment), _) => {
                Program::probe(segment, t, params.command_limit_v).map_err(ControlLawError::Probe)?.command_v.into_boxed_slice()
            }
        };
        let dob = match params.kind {
            ControllerKind::HobDob => Some(DisturbanceObserver::new(params.dob.q, &params.model.mechanics, t)?),
            _ => None,
        };
        let learning = match (params.learning, params.kind) {
            (None, _) => None,
            (Some(p), ControllerKind::Hob | ControllerKind::HobDob) => {
                Some(LearningState::new(&reference, t, p).map_err(ControlLawError::Learning)?)
            }
            (Some(_), kind) => return Err(ControlLawError::LearningWithKind(kind)),
        };
        let tau = params.model.amplifier.time_constant_s;
        Ok(Self {
            cursor: reference.cursor(t, 0.5 * t),
            reference,
            dob,
            hob: HysteresisObserver::new(params.model.hysteresis, params.hob_substeps, params.slope_floor_fraction),
            pid: Pid::new(&params.pid, t)?,
            current_deviation_a: 0.0,
            decay_half: (-t / (2.0 * tau)).exp(),
            decay_full: (-t / tau).exp(),
            ceiling_v: params.command_limit_v,
            history: History::default(),
            fade: None,
            offset: None,
            excitation_v,
            probe_v,
            probe_tick: 0,
            learning,
            learning_spoiled: false,
            forced_command_v: None,
            params,
        })
    }

    pub fn params(&self) -> &ControlLawParams {
        &self.params
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Forget every observer and filter state (the stage is assumed at rest, unenergized), and end
    /// a probe: it plays only from a take-over in a running loop (`galfenol frf` sets it there,
    /// after the run's start has settled), never from a new run's start or a fault's recovery.
    pub fn reset(&mut self) {
        if let Some(dob) = &mut self.dob {
            dob.reset();
        }
        self.hob.set_state(HobState::default());
        self.pid.reset();
        self.current_deviation_a = 0.0;
        self.ceiling_v = self.params.command_limit_v;
        self.cursor.reset();
        self.history = History::default();
        self.fade = None;
        self.offset = None;
        self.probe_tick = self.probe_v.len();
        if let Some(l) = &mut self.learning {
            l.reset();
        }
    }

    /// Learning control's state, when it runs.
    pub fn learning(&self) -> Option<&LearningState> {
        self.learning.as_ref()
    }

    /// Learning control: the period of the next step is not to be learned from (the loop has no
    /// fresh sample for it, or skipped releases before it). Nothing without learning.
    #[inline]
    pub fn spoil_learning_period(&mut self) {
        self.learning_spoiled = true;
    }

    /// Learning control's state, to move its hand-over messages (the daemon's helper thread).
    pub fn learning_mut(&mut self) -> Option<&mut LearningState> {
        self.learning.as_mut()
    }

    /// Ticks of the probe still to play (0: none, or played out).
    pub fn probe_ticks_left(&self) -> usize {
        self.probe_v.len() - self.probe_tick
    }

    /// The probe's value for this tick (0 V when there is none or it is over), advanced.
    #[inline]
    fn next_probe_v(&mut self) -> f64 {
        match self.probe_v.get(self.probe_tick) {
            Some(&v) => {
                self.probe_tick += 1;
                v
            }
            None => 0.0,
        }
    }

    /// Lower the clamp's bound to `ceiling_v` (within 0..=`command_limit_v`): a bumpless resume
    /// ramps it up from 0 V. The observers' anti-windup treats it like the DAC range, so they follow
    /// the command really applied.
    pub fn set_command_ceiling_v(&mut self, ceiling_v: f64) {
        // NaN is 0 V, never "unbounded"; +∞ is the full range.
        self.ceiling_v = if ceiling_v.is_nan() { 0.0 } else { ceiling_v.clamp(0.0, self.params.command_limit_v) };
    }

    /// The measurement to step tick `tick` with when the loop has no sample for it: the one that
    /// keeps the last step's error (the stage is assumed to track as it did). Holding the last
    /// position instead reads, on a moving reference, as an error jump of the reference's whole
    /// step since: on lab 100 Hz with learning one such tick in 97 costs +41 % of true error,
    /// this +4 % (`crates/experiment/tests/learning.rs`). `excite` (open loop, reference 0) gets the last
    /// measurement.
    #[inline]
    pub fn predicted_measurement_m(&self, tick: u64) -> f64 {
        let last_error_m = self.history.error_m[0];
        match self.params.kind {
            ControllerKind::Excite => -last_error_m,
            _ => self.reference_at_tick_m(tick) - last_error_m,
        }
    }

    /// x_d(t_k) for tick k (no preview).
    #[inline]
    pub fn reference_at_tick_m(&self, tick: u64) -> f64 {
        self.reference.value(tick as f64 * self.params.sample_period_s)
    }

    /// x_d(t_k), the learned correction Δ(t_k) (0 without learning), and the feedforward G_s⁻¹ of
    /// x_d + Δ at the half-sample preview t_k + T/2 (DESIGN §4.2, §9): (x_d, Δ, F_ff, dF_ff/dt).
    #[inline]
    fn reference_and_feedforward(&mut self, tick: u64) -> (f64, f64, f64, f64) {
        let m = &self.params.model.mechanics;
        let (now, mut r) = self.reference.at_tick(tick, &mut self.cursor);
        let mut delta_m = 0.0;
        if let Some(l) = &self.learning {
            let (d, [x, dx, ddx, dddx]) = l.correction(tick);
            delta_m = d;
            r.x += x;
            r.dx += dx;
            r.ddx += ddx;
            r.dddx += dddx;
        }
        (now, delta_m, (r.ddx + m.a1 * r.dx + m.a0 * r.x) / m.b0, (r.dddx + m.a1 * r.ddx + m.a0 * r.dx) / m.b0)
    }

    /// Clip to ±U_lim. A non-finite request (which only a non-finite measurement can cause) gives
    /// 0 V, never NaN: the DAC must always receive a number inside its range.
    #[inline]
    fn clamp(&self, requested_v: f64) -> f64 {
        if let Some(applied_v) = self.forced_command_v {
            return applied_v;
        }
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
            ControllerKind::Excite => self.step_excite(tick, measured_m),
        }
    }

    /// `excite`: the program's command for this tick, clamped; the reference is 0.
    #[inline]
    fn step_excite(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let requested = usize::try_from(tick).ok().and_then(|k| self.excitation_v.get(k)).copied().unwrap_or(0.0);
        let requested = self.with_offset(requested);
        let command = self.clamp(requested);
        self.history.push(-measured_m, command, DobOutput::default());
        StepOutput {
            reference_m: 0.0,
            error_m: -measured_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            ..StepOutput::default()
        }
    }

    /// `pid`: feedback only.
    #[inline]
    fn step_pid(&mut self, t_s: f64, measured_m: f64) -> StepOutput {
        let reference_m = self.reference.value(t_s);
        let error_m = reference_m - measured_m;
        let requested = self.pid.command(error_m);
        let probe_v = self.next_probe_v();
        let requested = self.with_offset(requested) + probe_v;
        let command = self.clamp(requested);
        self.pid.commit(error_m, command);
        self.history.push(error_m, command, DobOutput::default());
        StepOutput {
            reference_m,
            error_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            probe_v,
            ..StepOutput::default()
        }
    }

    /// `nocomp`: G_s⁻¹, then the linear force law and G_p⁻¹, K_h ignored.
    #[inline]
    fn step_nocomp(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let (reference_m, _, force, force_rate) = self.reference_and_feedforward(tick);
        let (amp, bw) = (self.params.model.amplifier, self.params.model.hysteresis);
        let current = force / bw.k_l_n_per_a;
        let current_rate = force_rate / bw.k_l_n_per_a;
        let requested = (current + amp.time_constant_s * current_rate) / amp.gain_a_per_v;
        let probe_v = self.next_probe_v();
        let requested = self.with_offset(requested) + probe_v;
        let command = self.clamp(requested);
        self.history.push(reference_m - measured_m, command, DobOutput::default());
        StepOutput {
            reference_m,
            error_m: reference_m - measured_m,
            command_v: command,
            requested_command_v: requested,
            clamped: command != requested,
            current_estimate_a: current,
            force_command_n: force,
            probe_v,
            ..StepOutput::default()
        }
    }

    /// `hob` and `hobdob`: DESIGN §4.2–4.7.
    #[inline]
    fn step_observers(&mut self, tick: u64, measured_m: f64) -> StepOutput {
        let (reference_m, delta_m, ff, ff_rate) = self.reference_and_feedforward(tick);
        let error_m = reference_m - measured_m;
        // The DOB sees the corrected reference x_d + Δ (DESIGN §9); without learning Δ is 0 and
        // this is e.
        let dob_error_m = if self.learning.is_some() { reference_m + delta_m - measured_m } else { error_m };
        let amp = self.params.model.amplifier;
        let dist = match (&self.dob, &self.fade) {
            (Some(dob), _) => dob.estimate(dob_error_m),
            (None, Some(fade)) => fade.output(self.params.sample_period_s),
            (None, None) => DobOutput::default(),
        };
        let force = ff + dist.force_n;
        let force_rate = ff_rate + dist.force_rate_n_per_s;
        // Eq. (7)–(9), then eq. (2) inverted: u = (Î + τ·dÎ)/K1.
        let inverse = self.hob.invert(force, force_rate);
        let inverse_v = (inverse.current_a + amp.time_constant_s * inverse.current_rate_a_per_s) / amp.gain_a_per_v;
        let probe_v = self.next_probe_v();
        let requested = self.with_offset(inverse_v) + probe_v;
        let command = self.clamp(requested);

        // DESIGN §4.7: the observer follows the current the plant will really see (a switch's
        // offset and the probe count like the clamp: they are not what the inverse asked for).
        let mut applied = None;
        if self.params.observer_anti_windup {
            let excess_v = command - inverse_v;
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
            dob.commit(dob_error_m, dist.force_n, applied);
        }
        if let Some(fade) = &mut self.fade {
            fade.ticks_left -= 1;
            if fade.ticks_left == 0 {
                self.fade = None;
            }
        }
        self.history.push(error_m, command, dist);
        let mut learning_events = 0;
        let spoiled = std::mem::take(&mut self.learning_spoiled);
        if let Some(l) = &mut self.learning {
            l.record(tick, error_m, self.ceiling_v >= self.params.command_limit_v && !spoiled);
            learning_events = l.take_events();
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
            probe_v,
            learned_correction_m: delta_m,
            learning_events,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::reference::Sine;

    pub(crate) fn params(kind: ControllerKind) -> ControlLawParams {
        ControlLawParams {
            command_limit_v: 100.0,
            dob: DobParams { q: QFilterKind::FourthOrder { bandwidth_hz: 800.0, damping: 0.8 }, back_calculation: false },
            excitation: crate::program::ExcitationParams::standard(1e-4, 100.0),
            ..ControlLawParams::design(kind, 1e-4)
        }
    }

    pub(crate) fn sine_100hz() -> Reference {
        Reference::sines(&[Sine { amplitude: 2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap()
    }

    pub(crate) fn probe() -> MultisineSegment {
        MultisineSegment {
            period_samples: 400,
            band_hz: [25.0, 1000.0],
            spectrum: crate::excitation::Spectrum::Flat,
            peak_v: 0.5,
            transient_periods: 1,
            measured_periods: 4,
            seed: 7,
        }
    }

    #[test]
    fn a_probe_adds_its_program_once_from_the_law_start() {
        let program = Program::probe(&probe(), 1e-4, 100.0).unwrap();
        assert_eq!(program.command_v.len(), 6 * 400, "fade-in, 4 measured, fade-out");
        let mut with = ControlLaw::new(ControlLawParams { probe: Some(probe()), ..params(ControllerKind::NoComp) }, sine_100hz()).unwrap();
        let mut without = ControlLaw::new(params(ControllerKind::NoComp), sine_100hz()).unwrap();
        // nocomp's command depends on the reference alone: the difference is the probe, exactly.
        for k in 0..3000u64 {
            let (a, b) = (with.step(k, 1e-7), without.step(k, 1e-7));
            let expected = program.command_v.get(k as usize).copied().unwrap_or(0.0);
            assert_eq!(a.probe_v, expected, "k = {k}");
            assert_eq!(a.requested_command_v, b.requested_command_v + expected, "k = {k}");
        }
        assert_eq!(with.probe_ticks_left(), 0);
        // A reset (a new run, a fault's recovery) ends a probe, even one under way.
        let mut fresh = ControlLaw::new(ControlLawParams { probe: Some(probe()), ..params(ControllerKind::Hob) }, sine_100hz()).unwrap();
        fresh.step(0, 0.0);
        fresh.reset();
        assert_eq!((fresh.probe_ticks_left(), fresh.step(1, 0.0).probe_v), (0, 0.0));
    }

    #[test]
    fn the_observers_follow_the_probed_current() {
        // With anti-windup the hysteresis observer integrates the current the probe really
        // drives, like a clamp's excess: its state leaves the unprobed law's.
        let mut with = ControlLaw::new(ControlLawParams { probe: Some(probe()), ..params(ControllerKind::Hob) }, sine_100hz()).unwrap();
        let mut without = ControlLaw::new(params(ControllerKind::Hob), sine_100hz()).unwrap();
        let first = (with.step(0, 0.0), without.step(0, 0.0));
        assert_eq!(first.0.requested_command_v, first.1.requested_command_v + first.0.probe_v);
        let mut differ = 0;
        for k in 1..2400u64 {
            differ += (with.step(k, 0.0).hysteresis_state_a != without.step(k, 0.0).hysteresis_state_a) as u32;
        }
        assert!(differ > 2000, "{differ}");
    }

    #[test]
    fn a_take_over_continues_the_same_probe_and_starts_a_new_one() {
        let probed = ControlLawParams { probe: Some(probe()), ..params(ControllerKind::HobDob) };
        let mut old = ControlLaw::new(probed, sine_100hz()).unwrap();
        for k in 0..1000 {
            old.step(k, 0.0);
        }
        // Another key changes (the DOB's bandwidth): the probe goes on where it was.
        let mut other = probed;
        other.dob.q = QFilterKind::FourthOrder { bandwidth_hz: 500.0, damping: 0.8 };
        let mut new = ControlLaw::new(other, sine_100hz()).unwrap();
        new.take_over(&old, 0);
        assert_eq!(new.probe_ticks_left(), 1400);
        // A different probe (another seed) starts from its beginning; no probe: none.
        let mut reseeded = probed;
        reseeded.probe = Some(MultisineSegment { seed: 8, ..probe() });
        let mut fresh = ControlLaw::new(reseeded, sine_100hz()).unwrap();
        fresh.take_over(&old, 0);
        assert_eq!(fresh.probe_ticks_left(), 2400);
        let mut off = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        off.take_over(&old, 0);
        assert_eq!((off.probe_ticks_left(), off.step(1000, 0.0).probe_v), (0, 0.0));
    }

    #[test]
    fn a_probe_is_refused_on_the_excite_kind_and_beyond_the_limit() {
        let e = ControlLaw::new(ControlLawParams { probe: Some(probe()), ..params(ControllerKind::Excite) }, Reference::zero());
        assert_eq!(e.unwrap_err(), ControlLawError::ProbeWithExcite);
        let loud = ControlLawParams { probe: Some(MultisineSegment { peak_v: 200.0, ..probe() }), ..params(ControllerKind::Hob) };
        assert!(matches!(ControlLaw::new(loud, Reference::zero()), Err(ControlLawError::Probe(ProgramError::Multisine(_)))));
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
        let (mut previous, mut previous_clamped, mut clamped) = (0.0f64, false, 0);
        for k in 0..ramp {
            let ceiling = 100.0 * k as f64 / ramp as f64;
            law.set_command_ceiling_v(ceiling);
            let out = law.step(1000 + k, 0.0);
            assert!(out.command_v.is_finite() && out.requested_command_v.is_finite(), "tick {k}: {out:?}");
            assert!(out.command_v.abs() <= ceiling + 1e-12, "tick {k}: {} V over {ceiling} V", out.command_v);
            // Clamped on two ticks in a row, the command moves by the ceiling's own step (or
            // changes sign).
            if out.clamped && previous_clamped {
                clamped += 1;
                assert!(
                    (out.command_v.abs() - previous.abs()).abs() <= 100.0 / ramp as f64 + 1e-9
                        || previous.signum() != out.command_v.signum(),
                    "tick {k}: {previous} V → {} V",
                    out.command_v
                );
            }
            (previous, previous_clamped) = (out.command_v, out.clamped);
        }
        assert!(clamped > 100, "the ramp bounds the command: {clamped} clamped ticks in a row");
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
        assert_eq!(ControllerKind::parse_among("hob", &ControllerKind::ALL), Ok(ControllerKind::Hob));
        assert_eq!(
            ControllerKind::parse_among("excite", &ControllerKind::ALL).unwrap_err().to_string(),
            "unknown controller \"excite\"; expected one of nocomp, pid, hob, hobdob"
        );
        assert_eq!(ControllerKind::parse_among("excite", &ControllerKind::NAMED), Ok(ControllerKind::Excite));
    }

    #[test]
    fn a_tick_without_a_sample_is_predicted_with_the_last_error_kept() {
        let mut law = ControlLaw::new(params(ControllerKind::HobDob), sine_100hz()).unwrap();
        let out = law.step(500, 1.2e-6);
        let predicted = law.predicted_measurement_m(501);
        assert!((predicted - (law.reference_at_tick_m(501) - (out.reference_m - 1.2e-6))).abs() < 1e-18, "{predicted}");
        assert_ne!(predicted, 1.2e-6, "not the held position: the reference moved");
        // Open loop: the last measurement.
        let mut excite = ControlLaw::new(params(ControllerKind::Excite), sine_100hz()).unwrap();
        excite.step(500, 0.7e-6);
        assert_eq!(excite.predicted_measurement_m(501), 0.7e-6);
    }
}
