//! Learning control's update (DESIGN §9, issue 15): once per period of an exactly periodic
//! reference, D_{j+1}(ω) = Q_f(ω)·[D_j(ω) + γ·E_j(ω)] with E_j the spectrum of the period's error
//! and Q_f the zero-phase low-pass |Q_f| = 1/(1 + (ω/ω_c)^8). The correction Δ is band-limited, so
//! its value at the ticks and its value and first three derivatives at the half-sample preview
//! come exactly from its spectrum.
//!
//! Allocates at construction only: [`Learner::update`] runs on preallocated buffers (a period-long
//! FFT: it belongs on a helper thread, never on the real-time one). No I/O, no clock.
//!
//! The parameters and the period live here; the update in [`update`], what learning reports in
//! [`status`], the protocol between the loop and the update in [`engine`], the loop's side in
//! [`state`].

use crate::reference::{Reference, Shape};

mod engine;
mod state;
mod status;
mod update;

pub use engine::*;
pub use state::*;
pub use status::*;
pub use update::*;

/// The longest period learned, in samples (10 s at 10 kHz).
pub const MAX_PERIOD_SAMPLES: usize = 100_000;

/// What learning needs: the update's gain and filter, when it starts, and its safety limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningParams {
    /// γ, the learning gain (0 < γ ≤ 1).
    pub gain: f64,
    /// f_c of the zero-phase Q filter, Hz (below Nyquist).
    pub cutoff_hz: f64,
    /// Learning starts at the first period boundary at or after this time and after the
    /// reference's fade-in, s (0: right after the fade-in).
    pub start_s: f64,
    /// The bound on |Δ|, m: a correction beyond it is never applied (learning freezes).
    pub limit_m: f64,
    /// Learning freezes after this many learned periods in a row whose rms error is above the
    /// plain law's (divergence).
    pub divergence_periods: u32,
}

impl LearningParams {
    /// γ and f_c with the defaults of `[controller.learning]`: start after the fade-in, a
    /// 0.2 µm bound, freeze after 4 growing periods.
    pub fn new(gain: f64, cutoff_hz: f64) -> Self {
        Self { gain, cutoff_hz, start_s: 0.0, limit_m: 0.2e-6, divergence_periods: 4 }
    }
}

/// Why learning cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LearningError {
    #[error(
        "the reference is not periodic in samples: {frequency_hz} Hz has no whole number of samples per period within {max} samples ({max_s} s) together with the other components"
    )]
    NotPeriodic { frequency_hz: f64, max: usize, max_s: f64 },
    #[error("the reference is constant: there is nothing periodic to learn")]
    Constant,
    /// A kind of reference that does not repeat.
    #[error("a {0} reference does not repeat: learning needs sines or a triangle whose period is whole in samples")]
    Kind(&'static str),
    #[error("the gain must be in (0, 1], got {0}")]
    Gain(f64),
    #[error("the cut-off must be positive and below Nyquist ({nyquist_hz} Hz), got {cutoff_hz} Hz")]
    Cutoff { cutoff_hz: f64, nyquist_hz: f64 },
    #[error("the start must be a time ≥ 0 s, got {0} s")]
    Start(f64),
    #[error("the bound on the correction must be positive, got {0} m")]
    Limit(f64),
    #[error("the divergence count must be at least 2 periods, got {0}")]
    DivergencePeriods(u32),
}

/// The reference's period in samples: for a sum of sines the smallest N for which every
/// component's f_i·N·T is a whole number (to 1e-9), for a triangle 1/(f·T) when that is whole, up
/// to [`MAX_PERIOD_SAMPLES`]. Moves, files and bursts (sines with envelopes) do not repeat.
pub fn period_samples(reference: &Reference, sample_period_s: f64) -> Result<usize, LearningError> {
    let not_periodic = |frequency_hz| LearningError::NotPeriodic {
        frequency_hz,
        max: MAX_PERIOD_SAMPLES,
        max_s: MAX_PERIOD_SAMPLES as f64 * sample_period_s,
    };
    let sines = match reference.shape() {
        Shape::Sines(s) if s.has_envelopes() => return Err(LearningError::Kind("sines with envelopes (a burst)")),
        Shape::Sines(s) => s.sines(),
        Shape::Triangle(t) => {
            if t.amplitude_m() == 0.0 {
                return Err(LearningError::Constant);
            }
            return reference.period_samples(sample_period_s, MAX_PERIOD_SAMPLES).ok_or_else(|| not_periodic(t.frequency_hz()));
        }
        other => return Err(LearningError::Kind(other.kind())),
    };
    if sines.iter().all(|s| s.amplitude == 0.0) {
        return Err(LearningError::Constant);
    }
    let whole = |x: f64| (x - x.round()).abs() < 1e-9 * x.abs().max(1.0);
    (1..=MAX_PERIOD_SAMPLES).find(|&n| sines.iter().all(|s| whole(s.frequency_hz * n as f64 * sample_period_s))).ok_or_else(|| {
        let worst = sines
            .iter()
            .find(|s| !(1..=MAX_PERIOD_SAMPLES).any(|n| whole(s.frequency_hz * n as f64 * sample_period_s)))
            .or(sines.last())
            .map_or(0.0, |s| s.frequency_hz);
        not_periodic(worst)
    })
}

/// Where learning runs on `reference`: the period in samples and the first tick of the first
/// learned period (the first period boundary at or after the fade-in and `params.start_s`).
pub fn schedule(reference: &Reference, sample_period_s: f64, params: &LearningParams) -> Result<(usize, u64), LearningError> {
    let n = period_samples(reference, sample_period_s)?;
    if !(params.start_s.is_finite() && params.start_s >= 0.0) {
        return Err(LearningError::Start(params.start_s));
    }
    let first_tick = ((reference.fade_in_s().max(params.start_s) / sample_period_s) - 1e-9).ceil().max(0.0) as u64;
    Ok((n, first_tick.div_ceil(n as u64) * n as u64))
}
