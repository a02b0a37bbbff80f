//! `[controller]` with `[controller.dob]` and `[controller.pid]`: the rate, the law and its
//! limits, the disturbance observer's Q filter (DESIGN §4.3) and the PID baseline (DESIGN §4.8).
//!
//! Checks values and their relation to the sample rate; the nominal model is `[model]`'s
//! ([`Law::with_model`]), and whether the law discretizes is the last step of
//! [`validate`](super::validate).

use super::checker::Checker;
use crate::location::KeyPath;
use crate::raw::{RawController, RawDob, RawExcitation, RawLearning, RawLookahead, RawPid, RawProbe};
use galfenol_control::excitation::{ExcitationError, Spectrum};
use galfenol_control::learning::LearningParams;
use galfenol_control::lookahead::{LookaheadParams, MAX_HORIZON};
use galfenol_control::program::{ExcitationParams, MultisineSegment, Program, ProgramError};
use galfenol_control::{ControlLawParams, ControllerKind, DobParams, NominalModel, PidParams, QFilterKind};

/// Everything the control law takes from `[controller]`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Law {
    pub(super) kind: ControllerKind,
    pub(super) sample_period_s: f64,
    pub(super) command_limit_v: f64,
    pub(super) dob: DobParams,
    pub(super) pid: PidParams,
    pub(super) observer_anti_windup: bool,
    pub(super) hob_substeps: u32,
    pub(super) slope_floor_fraction: f64,
    pub(super) excitation: ExcitationParams,
    pub(super) probe: Option<MultisineSegment>,
    pub(super) learning: Option<LearningParams>,
    pub(super) lookahead: Option<LookaheadParams>,
}

impl Law {
    /// The control law's parameters with the nominal `model`.
    pub(super) fn with_model(self, model: NominalModel) -> ControlLawParams {
        ControlLawParams {
            kind: self.kind,
            sample_period_s: self.sample_period_s,
            model,
            command_limit_v: self.command_limit_v,
            dob: self.dob,
            pid: self.pid,
            observer_anti_windup: self.observer_anti_windup,
            hob_substeps: self.hob_substeps,
            slope_floor_fraction: self.slope_floor_fraction,
            excitation: self.excitation,
            probe: self.probe,
            learning: self.learning,
            lookahead: self.lookahead,
        }
    }
}

pub(super) fn check(c: &mut Checker, key: &KeyPath, rc: &RawController) -> Law {
    c.positive(key.key("sample_rate_hz"), rc.sample_rate_hz);
    let fs = rc.sample_rate_hz;
    let kind = ControllerKind::parse_among(&rc.kind, &ControllerKind::NAMED).unwrap_or_else(|e| {
        c.fail(key.key("kind"), e.to_string());
        ControllerKind::HobDob
    });
    c.positive(key.key("command_limit_v"), rc.command_limit_v);
    if !(1..=64).contains(&rc.hob_substeps) {
        c.fail(key.key("hob_substeps"), format!("must be between 1 and 64, got {}", rc.hob_substeps));
    }
    if !(rc.slope_floor_fraction.is_finite() && rc.slope_floor_fraction > 0.0 && rc.slope_floor_fraction <= 1.0) {
        c.fail(key.key("slope_floor_fraction"), format!("must be in (0, 1], got {}", rc.slope_floor_fraction));
    }
    let mut dob = dob(c, &key.key("dob"), &rc.dob, fs);
    let learning = rc.learning.as_ref().and_then(|l| learning(c, &key.key("learning"), l, kind, fs, &mut dob));
    let pid = pid(c, &key.key("pid"), &rc.pid, fs);
    let excitation = excitation(c, &key.key("excitation"), rc.excitation.as_ref(), kind, fs, rc.command_limit_v);
    let probe = rc.probe.as_ref().and_then(|p| probe(c, &key.key("probe"), p, kind, fs, rc.command_limit_v));
    // On unless the file turns it off (a table left out is every default).
    let lookahead = lookahead(c, &key.key("lookahead"), rc.lookahead.as_ref().unwrap_or(&RawLookahead::default()));
    Law {
        excitation,
        probe,
        learning,
        lookahead,
        kind,
        sample_period_s: 1.0 / fs,
        command_limit_v: rc.command_limit_v,
        dob,
        pid,
        observer_anti_windup: rc.observer_anti_windup,
        hob_substeps: rc.hob_substeps,
        slope_floor_fraction: rc.slope_floor_fraction,
    }
}

/// `[controller.dob]` at sample rate `fs_hz`: the Q filter, its bandwidth below Nyquist, and a
/// derivative cut-off only where it applies.
fn dob(c: &mut Checker, key: &KeyPath, d: &RawDob, fs_hz: f64) -> DobParams {
    c.positive(key.key("bandwidth_hz"), d.bandwidth_hz);
    c.positive(key.key("damping"), d.damping);
    c.frequency_below_nyquist(key.key("bandwidth_hz"), d.bandwidth_hz, fs_hz, "the Q bandwidth");
    let q = match d.q_filter.as_str() {
        "fourth_order" => {
            if d.derivative_cutoff_hz.is_some() {
                c.fail(
                    key.key("derivative_cutoff_hz"),
                    "only applies to q_filter = \"paper_second_order\" (the 4th-order Q has an exact derivative)",
                );
            }
            QFilterKind::FourthOrder { bandwidth_hz: d.bandwidth_hz, damping: d.damping }
        }
        "paper_second_order" => {
            let cutoff = d.derivative_cutoff_hz.unwrap_or(2000.0);
            c.positive(key.key("derivative_cutoff_hz"), cutoff);
            c.frequency_below_nyquist(key.key("derivative_cutoff_hz"), cutoff, fs_hz, "the derivative cut-off");
            QFilterKind::PaperSecondOrder { cutoff_hz: d.bandwidth_hz, damping: d.damping, derivative_cutoff_hz: cutoff }
        }
        other => {
            c.fail(key.key("q_filter"), format!("unknown Q filter \"{other}\"; expected \"fourth_order\" or \"paper_second_order\""));
            QFilterKind::FourthOrder { bandwidth_hz: d.bandwidth_hz, damping: d.damping }
        }
    };
    DobParams { q, back_calculation: d.back_calculation }
}

/// `[controller.pid]` at sample rate `fs_hz`: gain > 0, zeros >= 0, roll-off below Nyquist.
fn pid(c: &mut Checker, key: &KeyPath, p: &RawPid, fs_hz: f64) -> PidParams {
    c.positive(key.key("gain_v_per_m"), p.gain_v_per_m);
    c.non_negative(key.key("zero1_rad_s"), p.zero1_rad_s);
    c.non_negative(key.key("zero2_rad_s"), p.zero2_rad_s);
    c.positive(key.key("rolloff_hz"), p.rolloff_hz);
    c.frequency_below_nyquist(key.key("rolloff_hz"), p.rolloff_hz, fs_hz, "the PID roll-off");
    PidParams { gain_v_per_m: p.gain_v_per_m, zero1_rad_s: p.zero1_rad_s, zero2_rad_s: p.zero2_rad_s, rolloff_hz: p.rolloff_hz }
}

/// `[controller.excitation]`: the program's signals. Built (and so checked, with the reasons of
/// `galfenol identify`) when the table is there or the kind is `excite`.
fn excitation(
    c: &mut Checker,
    key: &KeyPath,
    raw: Option<&RawExcitation>,
    kind: ControllerKind,
    fs_hz: f64,
    limit_v: f64,
) -> ExcitationParams {
    let t = 1.0 / fs_hz;
    let mut params = ExcitationParams::standard(t, limit_v);
    if let Some(r) = raw {
        if let Some(m) = params.multisine.as_mut() {
            if let Some(p) = r.period_s {
                c.positive(key.key("period_s"), p);
                m.period_samples = (p / t).round().max(0.0) as usize;
            }
            m.band_hz = r.band_hz.unwrap_or(m.band_hz);
            m.peak_v = r.peak_v.unwrap_or(m.peak_v);
            m.transient_periods = r.transient_periods.unwrap_or(m.transient_periods);
            m.measured_periods = r.measured_periods.unwrap_or(m.measured_periods);
            m.seed = r.phase_seed.unwrap_or(m.seed);
            if let Some(slope) = r.spectrum_slope {
                m.spectrum = if slope == 0.0 { Spectrum::Flat } else { Spectrum::PowerLaw { slope } };
            }
        }
        if r.peak_v == Some(0.0) {
            params.multisine = None;
        }
        if let Some(l) = params.loops.as_mut() {
            l.first_peak_v = r.loops_first_peak_v.unwrap_or(l.first_peak_v);
            l.last_peak_v = r.loops_last_peak_v.unwrap_or(l.last_peak_v);
            l.frequency_hz = r.loops_frequency_hz.unwrap_or(l.frequency_hz);
            l.cycles = r.loops_cycles.unwrap_or(l.cycles);
        }
        if r.loops_first_peak_v == Some(0.0) {
            params.loops = None;
        }
        params.validation = r.validation.unwrap_or(params.validation);
    }
    if (raw.is_some() || kind == ControllerKind::Excite)
        && limit_v.is_finite()
        && limit_v > 0.0
        && let Err(e) = Program::build(&params.spec(t, limit_v))
    {
        let at = match &e {
            ProgramError::Multisine(ExcitationError::AboveLimit { .. }) => "peak_v",
            ProgramError::Multisine(ExcitationError::AboveNyquist { .. } | ExcitationError::EmptyBand { .. }) => "band_hz",
            ProgramError::Multisine(ExcitationError::Invalid(_)) => "band_hz",
            ProgramError::TooFewPeriods { .. } => "measured_periods",
            ProgramError::NoTransient => "transient_periods",
            ProgramError::LoopsAboveLimit { .. } => "loops_first_peak_v",
            ProgramError::PeriodTooLong { .. } => "period_s",
            ProgramError::TooLong { .. } if r_loops_long(raw) => "loops_cycles",
            ProgramError::TooLong { .. } => "measured_periods",
            ProgramError::Loops(_) => "loops_frequency_hz",
            _ => "peak_v",
        };
        c.fail(key.key(at), e.to_string());
    }
    params
}

/// Whether the loops of a raw `[controller.excitation]` are what makes its program long (cycles
/// or a slow frequency were given): the key a too-long program is blamed on.
fn r_loops_long(raw: Option<&RawExcitation>) -> bool {
    raw.is_some_and(|r| r.loops_cycles.is_some() || r.loops_frequency_hz.is_some())
}

/// A new prediction every this many ticks unless configured: 1 ms at 10 kHz. The prediction
/// helper then spends about 7 % of a CPU (`cargo bench -p galfenol-daemon --bench lookahead`);
/// every tick would cost it ten times that, for no better ride through a stall (docs/stall.md).
pub const DEFAULT_REFRESH_TICKS: u32 = 10;

/// `[controller.lookahead]`: on unless `enabled = false`; a horizon of 1 to [`MAX_HORIZON`] ticks
/// (default the whole), a refresh of 1 tick or more (default [`DEFAULT_REFRESH_TICKS`]).
fn lookahead(c: &mut Checker, key: &KeyPath, raw: &RawLookahead) -> Option<LookaheadParams> {
    let horizon_ticks = raw.horizon_ticks.unwrap_or(MAX_HORIZON as u32);
    if !(1..=MAX_HORIZON as u32).contains(&horizon_ticks) {
        c.fail(key.key("horizon_ticks"), format!("must be between 1 and {MAX_HORIZON} ticks, got {horizon_ticks}"));
    }
    let refresh_ticks = raw.refresh_ticks.unwrap_or(DEFAULT_REFRESH_TICKS);
    if refresh_ticks == 0 {
        c.fail(key.key("refresh_ticks"), "must be at least 1 tick");
    }
    raw.enabled.unwrap_or(true).then_some(LookaheadParams { horizon_ticks, refresh_ticks })
}

/// The probe's defaults (docs/identification.md, "5. Measure the running loop"): 5–500 Hz, 0.1 s periods (lines every
/// 10 Hz), 8 measured periods, flat, seed 1; off until `amplitude_v` is set.
pub const PROBE_DEFAULTS: (f64, [f64; 2], f64, usize, u64) = (0.0, [5.0, 500.0], 0.1, 8, 1);

/// `[controller.probe]`: the live FRF's multisine. Built (and so checked, with the reasons of
/// `galfenol frf`) when its amplitude is not 0; refused on the `excite` kind.
fn probe(c: &mut Checker, key: &KeyPath, raw: &RawProbe, kind: ControllerKind, fs_hz: f64, limit_v: f64) -> Option<MultisineSegment> {
    let (amplitude_v, band_hz, period_s, periods, seed) = PROBE_DEFAULTS;
    let amplitude_v = raw.amplitude_v.unwrap_or(amplitude_v);
    if !(amplitude_v.is_finite() && amplitude_v >= 0.0) {
        c.fail(key.key("amplitude_v"), format!("must be a peak in V >= 0 (0: no probe), got {amplitude_v}"));
        return None;
    }
    let period_s = raw.period_s.unwrap_or(period_s);
    if !(period_s.is_finite() && period_s > 0.0) {
        c.fail(key.key("period_s"), format!("must be a positive number of seconds, got {period_s}"));
        return None;
    }
    if amplitude_v == 0.0 {
        return None;
    }
    if kind == ControllerKind::Excite {
        c.fail(
            key.key("amplitude_v"),
            "the excite kind plays its own program: a probe adds to a closed-loop controller (nocomp, pid, hob, hobdob)",
        );
        return None;
    }
    let t = 1.0 / fs_hz;
    let segment = MultisineSegment {
        period_samples: (period_s / t).round() as usize,
        band_hz: raw.band_hz.unwrap_or(band_hz),
        spectrum: match raw.spectrum_slope {
            None | Some(0.0) => Spectrum::Flat,
            Some(slope) => Spectrum::PowerLaw { slope },
        },
        peak_v: amplitude_v,
        transient_periods: 1,
        measured_periods: raw.periods.unwrap_or(periods),
        seed: raw.seed.unwrap_or(seed),
    };
    if !(fs_hz.is_finite() && fs_hz > 0.0 && limit_v.is_finite() && limit_v > 0.0) {
        return None;
    }
    match Program::probe(&segment, t, limit_v) {
        Ok(_) => Some(segment),
        Err(e) => {
            let at = match &e {
                ProgramError::Multisine(ExcitationError::AboveLimit { .. }) => "amplitude_v",
                ProgramError::TooFewPeriods { .. } | ProgramError::TooLong { .. } => "periods",
                ProgramError::PeriodTooLong { .. } => "period_s",
                ProgramError::Multisine(ExcitationError::Invalid(_)) if segment.period_samples < 4 => "period_s",
                _ => "band_hz",
            };
            c.fail(key.key(at), e.to_string());
            None
        }
    }
}

/// `[controller.learning]`'s defaults (docs/learning.md, DESIGN §9): γ 0.3, f_c 350 Hz,
/// the DOB at 200 Hz while learning, start after the fade-in, |Δ| ≤ 0.2 µm, freeze after 4
/// growing periods.
pub const LEARNING_DEFAULTS: (f64, f64, f64, f64, f64, u32) = (0.3, 350.0, 200.0, 0.0, 0.2, 4);

/// `[controller.learning]`: `None` unless enabled. With `hobdob` the DOB's bandwidth becomes
/// `dob_bandwidth_hz`. Whether each scenario's reference can be learned is checked with the
/// scenarios ([`super::validate`]).
fn learning(
    c: &mut Checker,
    key: &KeyPath,
    raw: &RawLearning,
    kind: ControllerKind,
    fs_hz: f64,
    dob: &mut DobParams,
) -> Option<LearningParams> {
    let (gain, cutoff_hz, dob_hz, start_s, limit_um, divergence) = LEARNING_DEFAULTS;
    let gain = raw.gain.unwrap_or(gain);
    if !(gain.is_finite() && gain > 0.0 && gain <= 1.0) {
        c.fail(key.key("gain"), format!("must be in (0, 1] (DESIGN §9 converges at 0.3), got {gain}"));
    }
    let cutoff_hz = raw.cutoff_hz.unwrap_or(cutoff_hz);
    c.positive(key.key("cutoff_hz"), cutoff_hz);
    c.frequency_below_nyquist(key.key("cutoff_hz"), cutoff_hz, fs_hz, "the learning filter's cut-off");
    let dob_hz = raw.dob_bandwidth_hz.unwrap_or(dob_hz);
    c.positive(key.key("dob_bandwidth_hz"), dob_hz);
    c.frequency_below_nyquist(key.key("dob_bandwidth_hz"), dob_hz, fs_hz, "the DOB bandwidth while learning");
    let start_s = raw.start_s.unwrap_or(start_s);
    if !(start_s.is_finite() && start_s >= 0.0) {
        c.fail(key.key("start_s"), format!("must be a time >= 0 s, got {start_s}"));
    }
    let limit_um = raw.limit_um.unwrap_or(limit_um);
    c.positive(key.key("limit_um"), limit_um);
    let divergence_periods = raw.divergence_periods.unwrap_or(divergence);
    if divergence_periods < 2 {
        c.fail(key.key("divergence_periods"), format!("must be at least 2 periods, got {divergence_periods}"));
    }
    if raw.enabled != Some(true) {
        return None;
    }
    if !matches!(kind, ControllerKind::Hob | ControllerKind::HobDob) {
        c.fail(
            key.key("enabled"),
            format!("learning works with hob and hobdob (it corrects their feedforward's reference); controller.kind is \"{kind}\""),
        );
        return None;
    }
    if kind == ControllerKind::HobDob {
        dob.q = match dob.q {
            QFilterKind::FourthOrder { damping, .. } => QFilterKind::FourthOrder { bandwidth_hz: dob_hz, damping },
            QFilterKind::PaperSecondOrder { damping, derivative_cutoff_hz, .. } => {
                QFilterKind::PaperSecondOrder { cutoff_hz: dob_hz, damping, derivative_cutoff_hz }
            }
        };
    }
    Some(LearningParams { gain, cutoff_hz, start_s, limit_m: limit_um * 1e-6, divergence_periods })
}
