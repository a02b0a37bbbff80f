//! The excitation program of an identification (DESIGN §10): one command table, sample by sample,
//! made of named segments: a random-odd multisine with transient and repeated periods (the FRF and
//! its noise estimate), slow sine loops of decaying amplitude (the hysteresis), an optional user's
//! own command, and a held-out validation segment the fit never sees. Played by the `excite`
//! controller (in-process and in the daemon alike).
//!
//! Everything is checked when the program is built, before anything moves: the command limit, the
//! band against Nyquist, enough periods for a noise estimate. Built once (allocates the table);
//! pure: it never reads a file or runs anything.

use crate::excitation::{ExcitationError, Lines, Multisine, MultisineSpec, Spectrum};
use std::f64::consts::PI;
use std::path::PathBuf;

/// The fewest repeated periods from which a noise standard deviation is estimated (with fewer the
/// estimate is itself uncertain by more than 40 %).
pub const MIN_MEASURED_PERIODS: usize = 4;

/// The most samples one multisine period may have (2^17: 13.1 s at 10 kHz, lines every 0.076 Hz).
/// A period is designed and held whole; a longer one would only refine a resolution no FRF here
/// needs, at the cost of memory and of seconds of design in the daemon's tuning thread.
pub const MAX_PERIOD_SAMPLES: usize = 1 << 17;

/// The most samples a whole program may have (2^21: 210 s at 10 kHz, 16 MiB of commands). Every
/// sample is built before anything moves, inside the daemon for a live probe: a size beyond this
/// is refused before anything is allocated, whatever a request or a file says.
pub const MAX_PROGRAM_SAMPLES: usize = 1 << 21;

/// The multisine segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultisineSegment {
    /// Samples per period (frequency resolution 1/(N·T)).
    pub period_samples: usize,
    pub band_hz: [f64; 2],
    pub spectrum: Spectrum,
    pub peak_v: f64,
    /// Periods played before the measured ones (the first one fades in), discarded by the FRF.
    pub transient_periods: usize,
    /// Repeated periods the FRF averages and takes its noise estimate from.
    pub measured_periods: usize,
    pub seed: u64,
}

/// Slow sine loops of decaying amplitude: u = A(t)·sin(2π f t), A falling geometrically from
/// `first_peak_v` to `last_peak_v` over `cycles` cycles (nested loops, DESIGN §10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopsSegment {
    pub frequency_hz: f64,
    pub first_peak_v: f64,
    pub last_peak_v: f64,
    pub cycles: usize,
}

/// The signals of a program, without a user's command: what a configuration's
/// `[controller.excitation]` says, and what the `excite` controller builds its program from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExcitationParams {
    pub multisine: Option<MultisineSegment>,
    pub loops: Option<LoopsSegment>,
    pub validation: bool,
}

impl ExcitationParams {
    /// The signals of [`ProgramSpec::standard`].
    pub fn standard(sample_period_s: f64, limit_v: f64) -> Self {
        let s = ProgramSpec::standard(sample_period_s, limit_v);
        Self { multisine: s.multisine, loops: s.loops, validation: s.validation }
    }

    /// The program spec for a stage sampled at `sample_period_s` with a ±`limit_v` command.
    pub fn spec(&self, sample_period_s: f64, limit_v: f64) -> ProgramSpec {
        ProgramSpec { sample_period_s, limit_v, multisine: self.multisine, loops: self.loops, user: None, validation: self.validation }
    }
}

/// What to play.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramSpec {
    pub sample_period_s: f64,
    /// The command limit, V (the configuration's `controller.command_limit_v`): nothing beyond it
    /// is ever played.
    pub limit_v: f64,
    pub multisine: Option<MultisineSegment>,
    pub loops: Option<LoopsSegment>,
    /// A user's command, one value per sample (see [`read_command_csv`]).
    pub user: Option<UserCommand>,
    /// Append the held-out validation segment.
    pub validation: bool,
}

/// A user's own command table.
#[derive(Debug, Clone, PartialEq)]
pub struct UserCommand {
    pub source: PathBuf,
    pub command_v: Vec<f64>,
}

impl ProgramSpec {
    /// The default program for a stage sampled at `sample_period_s` with a ±`limit_v` command: a
    /// 5–500 Hz random-odd multisine of 0.4 s periods (1 transient + 8 measured) at 60 % of the
    /// limit, six 1 Hz loops from 95 % down to 20 % of the limit, and 2 s of validation: about 12 s.
    pub fn standard(sample_period_s: f64, limit_v: f64) -> Self {
        let period_samples = (0.4 / sample_period_s).round() as usize;
        Self {
            sample_period_s,
            limit_v,
            multisine: Some(MultisineSegment {
                period_samples,
                band_hz: [5.0, 500.0],
                spectrum: Spectrum::Flat,
                peak_v: 0.6 * limit_v,
                transient_periods: 1,
                measured_periods: 8,
                seed: 1,
            }),
            loops: Some(LoopsSegment { frequency_hz: 1.0, first_peak_v: 0.95 * limit_v, last_peak_v: 0.2 * limit_v, cycles: 6 }),
            user: None,
            validation: true,
        }
    }
}

/// What a segment is for.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentKind {
    /// `measured_periods` periods of `period_samples` from `start + transient_periods·N`.
    Multisine {
        lines: Vec<usize>,
        period_samples: usize,
        transient_periods: usize,
        measured_periods: usize,
        crest_factor: f64,
    },
    Loops,
    /// The multisine fading out, so that the next segment starts from rest (fitted on).
    FadeOut,
    User,
    /// Held out: the fit never sees it.
    Validation,
}

/// One named stretch of the program.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub name: &'static str,
    pub kind: SegmentKind,
    /// First sample.
    pub start: usize,
    /// Samples.
    pub len: usize,
}

impl Segment {
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.len
    }

    /// Whether the fit uses it (everything but the validation segment).
    pub fn for_fit(&self) -> bool {
        !matches!(self.kind, SegmentKind::Validation)
    }
}

/// A built program: the command of every sample and what each stretch is.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub sample_period_s: f64,
    pub limit_v: f64,
    pub command_v: Vec<f64>,
    pub segments: Vec<Segment>,
}

impl Program {
    pub fn duration_s(&self) -> f64 {
        self.command_v.len() as f64 * self.sample_period_s
    }

    /// The multisine segment, if there is one.
    pub fn multisine(&self) -> Option<&Segment> {
        self.segments.iter().find(|s| matches!(s.kind, SegmentKind::Multisine { .. }))
    }
}

/// Why a program was refused (before anything moves).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProgramError {
    #[error("multisine: {0}")]
    Multisine(#[from] ExcitationError),
    #[error(
        "multisine: {measured} measured period(s) give no noise estimate: at least {min} are needed (the noise standard deviation comes from their spread)"
    )]
    TooFewPeriods { measured: usize, min: usize },
    #[error("multisine: at least one transient period is needed before the measured ones (the response must settle)")]
    NoTransient,
    #[error("loops: {0}")]
    Loops(String),
    #[error("loops: first peak {peak_v} V exceeds the command limit ±{limit_v} V")]
    LoopsAboveLimit { peak_v: f64, limit_v: f64 },
    #[error("{path}: {reason}")]
    Csv { path: PathBuf, reason: String },
    #[error("{path}, line {line}: {reason}")]
    CsvLine { path: PathBuf, line: u64, reason: String },
    #[error("the program is empty: choose at least one of the multisine, the loops or a command CSV")]
    Empty,
    #[error("the sample period must be positive and the command limit a positive number of volts")]
    BadBasis,
    #[error("multisine: a period of {period_samples} samples is more than the {max} a period may have ({max_s:.1} s at this rate)")]
    PeriodTooLong { period_samples: usize, max: usize, max_s: f64 },
    #[error(
        "the program would be {samples} samples ({seconds:.0} s) long, more than the {max} ({max_s:.0} s at this rate) a program may have"
    )]
    TooLong { samples: u128, seconds: f64, max: usize, max_s: f64 },
}

/// Peaks of the validation segment's sines as fractions of the limit, with their frequencies and
/// phases: a slow loop with three faster components, like the lab's nonperiodic scenario.
const VALIDATION: [(f64, f64, f64); 4] = [(0.5, 3.0, 0.0), (0.12, 31.0, 0.7), (0.06, 97.0, 1.9), (0.03, 211.0, 2.6)];
const VALIDATION_S: f64 = 2.0;
const VALIDATION_FADE_S: f64 = 0.25;

/// The C³ fade-in S(q) = 35q⁴ − 84q⁵ + 70q⁶ − 20q⁷ (DESIGN §4.1), 1 from q = 1 on.
fn fade(q: f64) -> f64 {
    let q = q.clamp(0.0, 1.0);
    q.powi(4) * (35.0 - 84.0 * q + 70.0 * q * q - 20.0 * q * q * q)
}

impl Program {
    /// The live FRF's probe (issue 14): `segment` alone, with its fade-in transient and fade-out
    /// periods and nothing else, within ±`limit_v`.
    pub fn probe(segment: &MultisineSegment, sample_period_s: f64, limit_v: f64) -> Result<Self, ProgramError> {
        Self::build(&ProgramSpec { sample_period_s, limit_v, multisine: Some(*segment), loops: None, user: None, validation: false })
    }

    /// How many samples `spec` builds, computed without building it (exact integer arithmetic,
    /// so that no size in a request can overflow it), or why it is too long.
    pub fn length_samples(spec: &ProgramSpec) -> Result<usize, ProgramError> {
        let t = spec.sample_period_s;
        let mut total: u128 = 0;
        if let Some(m) = &spec.multisine {
            if m.period_samples > MAX_PERIOD_SAMPLES {
                return Err(ProgramError::PeriodTooLong {
                    period_samples: m.period_samples,
                    max: MAX_PERIOD_SAMPLES,
                    max_s: MAX_PERIOD_SAMPLES as f64 * t,
                });
            }
            // The periods played, then one fading out.
            let periods = m.transient_periods as u128 + m.measured_periods as u128 + 1;
            total = total.saturating_add(periods.saturating_mul(m.period_samples as u128));
        }
        if let Some(l) = &spec.loops {
            let len = l.cycles as f64 / l.frequency_hz / t;
            // NaN and a negative length (a zero or negative frequency) are refused by the loops'
            // own checks; a length beyond the bound is refused here, an infinite one too. The sum
            // saturates: 1e-300 Hz (positive, below Nyquist) gives u128::MAX samples, and the
            // validation's added after it once wrapped the total to a few thousand, so the
            // build pushed samples until the allocator gave up.
            if len > 0.0 {
                total = total.saturating_add(if len.is_finite() { len.round().min(u128::MAX as f64) as u128 } else { u128::MAX });
            }
        }
        if let Some(u) = &spec.user {
            total = total.saturating_add(u.command_v.len() as u128);
        }
        if spec.validation {
            total = total.saturating_add((VALIDATION_S / t).round() as u128);
        }
        if total > MAX_PROGRAM_SAMPLES as u128 {
            return Err(ProgramError::TooLong {
                samples: total,
                seconds: total as f64 * t,
                max: MAX_PROGRAM_SAMPLES,
                max_s: MAX_PROGRAM_SAMPLES as f64 * t,
            });
        }
        Ok(total as usize)
    }

    pub fn build(spec: &ProgramSpec) -> Result<Self, ProgramError> {
        let t = spec.sample_period_s;
        if !(t.is_finite() && t > 0.0 && spec.limit_v.is_finite() && spec.limit_v > 0.0) {
            return Err(ProgramError::BadBasis);
        }
        let samples = Self::length_samples(spec)?;
        let mut command_v = Vec::with_capacity(samples);
        let mut segments = Vec::new();
        if let Some(m) = &spec.multisine {
            if m.measured_periods < MIN_MEASURED_PERIODS {
                return Err(ProgramError::TooFewPeriods { measured: m.measured_periods, min: MIN_MEASURED_PERIODS });
            }
            if m.transient_periods == 0 {
                return Err(ProgramError::NoTransient);
            }
            let design = Multisine::design(&MultisineSpec {
                sample_period_s: t,
                period_samples: m.period_samples,
                band_hz: m.band_hz,
                lines: Lines::RandomOdd { group: 4 },
                spectrum: m.spectrum,
                peak_v: m.peak_v,
                limit_v: spec.limit_v,
                phase_trials: 32,
                seed: m.seed,
            })?;
            let n = m.period_samples;
            let start = command_v.len();
            let periods = m.transient_periods + m.measured_periods;
            for k in 0..periods * n {
                let gain = if k < n { fade(k as f64 / n as f64) } else { 1.0 };
                command_v.push(gain * design.value(k as u64));
            }
            segments.push(Segment {
                name: "multisine",
                kind: SegmentKind::Multisine {
                    lines: design.lines.clone(),
                    period_samples: n,
                    transient_periods: m.transient_periods,
                    measured_periods: m.measured_periods,
                    crest_factor: design.crest_factor,
                },
                start,
                len: periods * n,
            });
            // One more period fading out, so that the next segment starts from rest.
            let start = command_v.len();
            for k in 0..n {
                command_v.push((1.0 - fade(k as f64 / n as f64)) * design.value((periods * n + k) as u64));
            }
            segments.push(Segment { name: "multisine fade-out", kind: SegmentKind::FadeOut, start, len: n });
        }
        if let Some(l) = &spec.loops {
            if !(l.frequency_hz.is_finite() && l.frequency_hz > 0.0 && l.frequency_hz < 0.5 / t) {
                return Err(ProgramError::Loops(format!(
                    "frequency {} Hz must be positive and below Nyquist ({} Hz)",
                    l.frequency_hz,
                    0.5 / t
                )));
            }
            if !(l.last_peak_v.is_finite() && l.last_peak_v > 0.0 && l.first_peak_v.is_finite() && l.first_peak_v >= l.last_peak_v) {
                return Err(ProgramError::Loops(format!(
                    "peaks must be positive with the first ({} V) at least the last ({} V)",
                    l.first_peak_v, l.last_peak_v
                )));
            }
            if l.first_peak_v > spec.limit_v {
                return Err(ProgramError::LoopsAboveLimit { peak_v: l.first_peak_v, limit_v: spec.limit_v });
            }
            if l.cycles == 0 {
                return Err(ProgramError::Loops("at least one cycle is needed".into()));
            }
            let len = (l.cycles as f64 / l.frequency_hz / t).round() as usize;
            let start = command_v.len();
            let ratio = l.last_peak_v / l.first_peak_v;
            for k in 0..len {
                let q = k as f64 / len as f64;
                command_v.push(l.first_peak_v * ratio.powf(q) * (2.0 * PI * l.frequency_hz * k as f64 * t).sin());
            }
            segments.push(Segment { name: "loops", kind: SegmentKind::Loops, start, len });
        }
        if let Some(u) = &spec.user {
            if let Some((i, v)) = u.command_v.iter().enumerate().find(|(_, v)| v.abs() > spec.limit_v) {
                return Err(ProgramError::CsvLine {
                    path: u.source.clone(),
                    line: i as u64 + 2,
                    reason: format!("command_v = {v} V exceeds the command limit ±{} V", spec.limit_v),
                });
            }
            let start = command_v.len();
            command_v.extend_from_slice(&u.command_v);
            segments.push(Segment { name: "user", kind: SegmentKind::User, start, len: u.command_v.len() });
        }
        if command_v.is_empty() {
            return Err(ProgramError::Empty);
        }
        if spec.validation {
            let len = (VALIDATION_S / t).round() as usize;
            let start = command_v.len();
            for k in 0..len {
                let ts = k as f64 * t;
                let s: f64 = VALIDATION.iter().map(|&(a, f, p)| a * spec.limit_v * (2.0 * PI * f * ts + p).sin()).sum();
                command_v.push(fade(ts / VALIDATION_FADE_S) * s);
            }
            segments.push(Segment { name: "validation", kind: SegmentKind::Validation, start, len });
        }
        Ok(Self { sample_period_s: t, limit_v: spec.limit_v, command_v, segments })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loops_at_a_frequency_too_small_to_divide_by_are_refused_as_too_long() {
        // Found by the live-bounds fuzz: 1e-300 Hz is positive and below Nyquist; its length
        // saturated the total, the validation segment's samples added to it wrapped it, and the
        // build then pushed samples until the allocator gave up.
        for frequency_hz in [1e-300, 1e-12, f64::MIN_POSITIVE] {
            let mut spec = ProgramSpec::standard(1e-4, 10.0);
            spec.loops.as_mut().unwrap().frequency_hz = frequency_hz;
            assert!(matches!(Program::length_samples(&spec), Err(ProgramError::TooLong { .. })), "{frequency_hz} Hz");
            assert!(matches!(Program::build(&spec), Err(ProgramError::TooLong { .. })), "{frequency_hz} Hz");
        }
    }

    #[test]
    fn the_standard_program_stays_in_the_limit_and_lasts_about_twelve_seconds() {
        let p = Program::build(&ProgramSpec::standard(1e-4, 10.0)).unwrap();
        assert!(p.command_v.iter().all(|v| v.abs() <= 10.0));
        assert!((11.0..14.0).contains(&p.duration_s()), "{}", p.duration_s());
        let names: Vec<_> = p.segments.iter().map(|s| s.name).collect();
        assert_eq!(names, ["multisine", "multisine fade-out", "loops", "validation"]);
        let mut next = 0;
        for s in &p.segments {
            assert_eq!(s.start, next, "segments are contiguous");
            next += s.len;
        }
        assert_eq!(next, p.command_v.len());
        // The measured periods repeat exactly.
        let SegmentKind::Multisine { period_samples: n, transient_periods, .. } = p.segments[0].kind else { panic!() };
        let first = transient_periods * n;
        assert_eq!(p.command_v[first..first + n], p.command_v[first + n..first + 2 * n]);
        // The loops peak near 95 % of the limit.
        let loops = &p.segments[2];
        let peak = p.command_v[loops.range()].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((8.5..=9.5).contains(&peak), "{peak}");
    }

    #[test]
    fn refusals_name_the_reason() {
        let spec = ProgramSpec::standard(1e-4, 10.0);
        let mut s = spec.clone();
        s.multisine.as_mut().unwrap().peak_v = 12.0;
        assert!(matches!(Program::build(&s), Err(ProgramError::Multisine(ExcitationError::AboveLimit { .. }))));
        let mut s = spec.clone();
        s.multisine.as_mut().unwrap().band_hz = [5.0, 6000.0];
        let e = Program::build(&s).unwrap_err();
        assert!(e.to_string().contains("Nyquist"), "{e}");
        let mut s = spec.clone();
        s.multisine.as_mut().unwrap().measured_periods = 1;
        assert_eq!(Program::build(&s).unwrap_err(), ProgramError::TooFewPeriods { measured: 1, min: MIN_MEASURED_PERIODS });
        let mut s = spec.clone();
        s.loops.as_mut().unwrap().first_peak_v = 10.5;
        assert!(matches!(Program::build(&s), Err(ProgramError::LoopsAboveLimit { .. })));
        let mut s = spec.clone();
        s.user = Some(UserCommand { source: "u.csv".into(), command_v: vec![0.0, 1.0, 11.0] });
        assert_eq!(Program::build(&s).unwrap_err().to_string(), "u.csv, line 4: command_v = 11 V exceeds the command limit ±10 V");
        let empty = ProgramSpec { multisine: None, loops: None, user: None, ..spec };
        assert_eq!(Program::build(&empty).unwrap_err(), ProgramError::Empty);
    }
}
