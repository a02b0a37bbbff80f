//! Learning control's update (DESIGN §9, issue 15): once per period of an exactly periodic
//! reference, D_{j+1}(ω) = Q_f(ω)·[D_j(ω) + γ·E_j(ω)] with E_j the spectrum of the period's error
//! and Q_f the zero-phase low-pass |Q_f| = 1/(1 + (ω/ω_c)^8). The correction Δ is band-limited, so
//! its value at the ticks and its value and first three derivatives at the half-sample preview
//! come exactly from its spectrum.
//!
//! Allocates at construction only: [`Learner::update`] runs on preallocated buffers (a period-long
//! FFT: it belongs on a helper thread, never on the real-time one). Pure math: no I/O, no clock.

use crate::reference::{Reference, Shape};
use num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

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

/// One period of the correction: its value at the ticks (what the next update starts from) and
/// Δ, Δ', Δ'', Δ''' at the half-sample preview t_n + T/2 (what the feedforward and the DOB take).
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    pub at_tick_m: Box<[f64]>,
    /// [Δ, dΔ/dt, d²Δ/dt², d³Δ/dt³] at t_n + T/2, in m, m/s, m/s², m/s³.
    pub preview: Box<[[f64; 4]]>,
}

impl Correction {
    /// No correction, for a period of `n` samples.
    pub fn zero(n: usize) -> Self {
        Self { at_tick_m: vec![0.0; n].into_boxed_slice(), preview: vec![[0.0; 4]; n].into_boxed_slice() }
    }

    pub fn len(&self) -> usize {
        self.at_tick_m.len()
    }

    pub fn is_empty(&self) -> bool {
        self.at_tick_m.is_empty()
    }
}

/// The per-period update, with its FFT plans and buffers.
#[derive(Clone)]
pub struct Learner {
    period: usize,
    gain: f64,
    /// Q_f per bin.
    q: Box<[f64]>,
    /// iω per bin, rad/s (0 at Nyquist, whose derivatives are not real).
    omega: Box<[f64]>,
    /// e^(iω·T/2) per bin.
    half_sample: Box<[Complex64]>,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
    scratch: Box<[Complex64]>,
    spectrum: Box<[Complex64]>,
    work: Box<[Complex64]>,
}

impl PartialEq for Learner {
    fn eq(&self, other: &Self) -> bool {
        self.period == other.period && self.gain == other.gain && self.q == other.q && self.half_sample == other.half_sample
    }
}

impl std::fmt::Debug for Learner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Learner").field("period", &self.period).field("gain", &self.gain).finish_non_exhaustive()
    }
}

impl Learner {
    /// The update for a period of `period` samples at `sample_period_s`.
    pub fn new(period: usize, sample_period_s: f64, params: LearningParams) -> Result<Self, LearningError> {
        if !(params.gain.is_finite() && params.gain > 0.0 && params.gain <= 1.0) {
            return Err(LearningError::Gain(params.gain));
        }
        let nyquist_hz = 0.5 / sample_period_s;
        if !(params.cutoff_hz.is_finite() && params.cutoff_hz > 0.0 && params.cutoff_hz < nyquist_hz) {
            return Err(LearningError::Cutoff { cutoff_hz: params.cutoff_hz, nyquist_hz });
        }
        let n = period.max(1);
        let frequency_hz = |k: usize| {
            let signed = if k <= n / 2 { k as f64 } else { k as f64 - n as f64 };
            signed / (n as f64 * sample_period_s)
        };
        let nyquist_bin = |k: usize| n.is_multiple_of(2) && k == n / 2;
        let q: Box<[f64]> =
            (0..n).map(|k| if nyquist_bin(k) { 0.0 } else { 1.0 / (1.0 + (frequency_hz(k) / params.cutoff_hz).powi(8)) }).collect();
        let omega: Box<[f64]> = (0..n).map(|k| if nyquist_bin(k) { 0.0 } else { 2.0 * PI * frequency_hz(k) }).collect();
        let half_sample = omega.iter().map(|w| Complex64::from_polar(1.0, w * 0.5 * sample_period_s)).collect();
        let mut planner = FftPlanner::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let scratch_len = forward.get_inplace_scratch_len().max(inverse.get_inplace_scratch_len());
        Ok(Self {
            period: n,
            gain: params.gain,
            q,
            omega,
            half_sample,
            forward,
            inverse,
            scratch: vec![Complex64::default(); scratch_len].into_boxed_slice(),
            spectrum: vec![Complex64::default(); n].into_boxed_slice(),
            work: vec![Complex64::default(); n].into_boxed_slice(),
        })
    }

    pub fn period(&self) -> usize {
        self.period
    }

    /// D_{j+1} from D_j (`current_m`, at the ticks) and one period of the error e = x_d − y_meas
    /// (`error_m`, n = 0 … N−1 of the period), into `next`; returns max |D_{j+1}| at the ticks, m.
    /// Does not allocate. Lengths must be the period's.
    pub fn update(&mut self, error_m: &[f64], current_m: &[f64], next: &mut Correction) -> f64 {
        let n = self.period;
        assert!(error_m.len() == n && current_m.len() == n && next.len() == n, "a learning buffer is not one period long");
        for (s, (&d, &e)) in self.spectrum.iter_mut().zip(current_m.iter().zip(error_m)) {
            *s = Complex64::new(d + self.gain * e, 0.0);
        }
        self.forward.process_with_scratch(&mut self.spectrum, &mut self.scratch);
        let scale = 1.0 / n as f64;
        for (s, &q) in self.spectrum.iter_mut().zip(self.q.iter()) {
            *s *= q * scale;
        }
        // At the ticks.
        self.work.copy_from_slice(&self.spectrum);
        self.inverse.process_with_scratch(&mut self.work, &mut self.scratch);
        let mut max_abs_m = 0.0f64;
        for (d, w) in next.at_tick_m.iter_mut().zip(self.work.iter()) {
            *d = w.re;
            max_abs_m = max_abs_m.max(w.re.abs());
        }
        // At the preview, and its derivatives: × e^(iωT/2) × (iω)^m.
        for order in 0..4 {
            for (k, w) in self.work.iter_mut().enumerate() {
                let derivative = Complex64::new(0.0, self.omega[k]).powu(order as u32);
                *w = self.spectrum[k] * self.half_sample[k] * derivative;
            }
            self.inverse.process_with_scratch(&mut self.work, &mut self.scratch);
            for (p, w) in next.preview.iter_mut().zip(self.work.iter()) {
                p[order] = w.re;
            }
        }
        max_abs_m
    }
}

/// What learning is doing: telemetry's `state` (its [`code`](Self::code); 0 is "off").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LearningPhase {
    /// Waiting for the first full period after the fade-in (or after a reset).
    #[default]
    Waiting,
    /// Learning: a period's error has been handed to the update.
    Learning,
    /// Still learning, and the period's rms error has stayed within 20 % of its lowest for five
    /// periods in a row.
    Converged,
    /// Stopped: learning made the error worse than without it: for `divergence_periods` learned
    /// periods in a row the rms error was above that of the last period before any correction
    /// (the plain law's). One bad period (a bump) is not a divergence, and a period not learned
    /// from (a stall, a missing sample) does not count. The correction is withdrawn over one
    /// period; the law is the plain one until the next reset.
    FrozenDivergence,
    /// Stopped: an update went beyond the bound on |Δ| and was not applied. The correction is
    /// withdrawn over one period, as for a divergence.
    FrozenBound,
}

impl LearningPhase {
    pub const ALL: [LearningPhase; 5] = [Self::Waiting, Self::Learning, Self::Converged, Self::FrozenDivergence, Self::FrozenBound];

    /// 1–5 (0 is no learning at all).
    pub fn code(self) -> u32 {
        match self {
            Self::Waiting => 1,
            Self::Learning => 2,
            Self::Converged => 3,
            Self::FrozenDivergence => 4,
            Self::FrozenBound => 5,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.code() == code)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Waiting => "waiting",
            Self::Learning => "learning",
            Self::Converged => "converged",
            Self::FrozenDivergence => "frozen (divergence)",
            Self::FrozenBound => "frozen (bound)",
        }
    }

    pub fn is_frozen(self) -> bool {
        matches!(self, Self::FrozenDivergence | Self::FrozenBound)
    }
}

/// Learning's figures, as telemetry shows them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearningStatus {
    pub phase: LearningPhase,
    /// Corrections applied since the last reset: the learning iteration.
    pub iteration: u64,
    /// Periods completed since the last reset.
    pub periods: u64,
    /// The last complete period's rms and max |x_d − y_meas|, m (NaN before the first).
    pub last_rms_error_m: f64,
    pub last_max_error_m: f64,
    /// max |Δ| of the correction in use, m.
    pub correction_max_m: f64,
    /// Resets since the law was built (a new run, a fault's recovery).
    pub resets: u64,
    /// Corrections that were not ready at their period's end (real time: the helper was late);
    /// each is applied at the next period's end instead.
    pub late_updates: u64,
    /// Periods not learned from: a resume ramp ran in them, a tick had no fresh sample or a
    /// release was skipped ([`LearningState::spoil_period`]), or no error buffer was free.
    pub skipped_periods: u64,
    /// Hand-over messages the loop could not queue (never expected): leaked, never freed.
    pub leaked_messages: u64,
}

impl Default for LearningStatus {
    fn default() -> Self {
        Self {
            phase: LearningPhase::Waiting,
            iteration: 0,
            periods: 0,
            last_rms_error_m: f64::NAN,
            last_max_error_m: f64::NAN,
            correction_max_m: 0.0,
            resets: 0,
            late_updates: 0,
            skipped_periods: 0,
            leaked_messages: 0,
        }
    }
}

/// What happened to learning since the last step, as bits of [`StepOutput`](crate::StepOutput)'s
/// `learning_events` (the trace's flags carry them).
pub struct LearningEvents;

impl LearningEvents {
    /// The learned correction was reset (a new run, a fault's recovery).
    pub const RESET: u32 = 1 << 0;
    /// A new correction took effect from the next tick.
    pub const APPLIED: u32 = 1 << 1;
    /// Learning froze (divergence or bound).
    pub const FROZEN: u32 = 1 << 2;
    /// A period ended on this tick (its figures are in the status).
    pub const PERIOD_END: u32 = 1 << 3;
}

/// One period's error, on its way to the update.
#[derive(Debug, Clone)]
pub struct PeriodJob {
    /// The learning state it came from.
    pub id: u64,
    /// Resets of that state so far: a job of an earlier epoch starts the update from zero.
    pub epoch: u64,
    /// The period's index from the first learned one.
    pub index: u64,
    pub error_m: Box<[f64]>,
}

/// A correction computed from one period's error.
#[derive(Debug, Clone)]
pub struct LearnedCorrection {
    pub id: u64,
    pub epoch: u64,
    /// The period whose error it was learned from.
    pub index: u64,
    pub correction: Correction,
    /// max |Δ| at the ticks, m.
    pub max_abs_m: f64,
}

/// From the loop to the update ([`LearningEngine::handle`]).
#[derive(Debug, Clone)]
pub enum ToEngine {
    Period(PeriodJob),
    /// A correction no longer in use, for the update to fill again.
    Spare {
        id: u64,
        correction: Correction,
    },
    /// Something of another learning state: to be dropped off the loop.
    Discard(FromEngine),
}

/// From the update back to the loop ([`LearningState::deliver`]).
#[derive(Debug, Clone)]
pub enum FromEngine {
    Learned(LearnedCorrection),
    /// A job's error buffer, to record another period into.
    Buffer {
        id: u64,
        error_m: Box<[f64]>,
    },
}

/// The update's side: the [`Learner`], the last correction at the ticks (what the next update
/// starts from) and spare buffers to compute into. Runs inline in the law (experiments) or on a
/// helper thread (the daemon: [`LearningState::detach_engine`]). Allocates at construction only.
#[derive(Debug, Clone)]
pub struct LearningEngine {
    id: u64,
    learner: Learner,
    epoch: u64,
    latest_m: Box<[f64]>,
    spares: Vec<Correction>,
    /// Updates computed.
    pub updates: u64,
}

/// Corrections per learning state: one in use, one waiting, one being computed, one on its way back.
const CORRECTIONS: usize = 4;

impl LearningEngine {
    /// The learning state whose jobs this engine computes.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Handle one message; what goes back to the loop is passed to `send` (at most two: the
    /// correction and the error buffer). Jobs of another learning state are dropped. Does not
    /// allocate.
    pub fn handle(&mut self, message: ToEngine, mut send: impl FnMut(FromEngine)) {
        match message {
            ToEngine::Period(job) if job.id == self.id => {
                if job.epoch != self.epoch {
                    self.epoch = job.epoch;
                    self.latest_m.iter_mut().for_each(|v| *v = 0.0);
                }
                // A pool of four is never empty (three in use at most); a fresh buffer is the
                // fallback, off the loop in the daemon.
                let mut correction = self.spares.pop().unwrap_or_else(|| Correction::zero(self.learner.period()));
                let max_abs_m = self.learner.update(&job.error_m, &self.latest_m, &mut correction);
                self.latest_m.copy_from_slice(&correction.at_tick_m);
                self.updates += 1;
                send(FromEngine::Learned(LearnedCorrection { id: self.id, epoch: job.epoch, index: job.index, correction, max_abs_m }));
                send(FromEngine::Buffer { id: self.id, error_m: job.error_m });
            }
            ToEngine::Spare { id, correction } if id == self.id && self.spares.len() < self.spares.capacity() => {
                self.spares.push(correction);
            }
            _ => {}
        }
    }
}

/// A fixed-capacity queue of messages from the loop (never reallocates).
#[derive(Debug, Clone)]
struct Outbox {
    items: [Option<ToEngine>; 8],
    head: usize,
    len: usize,
}

impl Outbox {
    fn new() -> Self {
        Self { items: Default::default(), head: 0, len: 0 }
    }

    fn push(&mut self, message: ToEngine) -> Result<(), ToEngine> {
        if self.len == self.items.len() {
            return Err(message);
        }
        let at = (self.head + self.len) % self.items.len();
        self.items[at] = Some(message);
        self.len += 1;
        Ok(())
    }

    fn pop(&mut self) -> Option<ToEngine> {
        let m = self.items[self.head].take()?;
        self.head = (self.head + 1) % self.items.len();
        self.len -= 1;
        Some(m)
    }
}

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
    use crate::reference::Sine;

    const T: f64 = 1e-4;

    fn reference(sines: &[(f64, f64)]) -> Reference {
        let s: Vec<Sine> = sines.iter().map(|&(a, f)| Sine { amplitude: a, frequency_hz: f, phase_rad: 0.3 }).collect();
        Reference::sines(&s, 0.0).unwrap()
    }

    #[test]
    fn the_period_is_the_smallest_whole_number_of_samples() {
        assert_eq!(period_samples(&reference(&[(1e-6, 100.0)]), T), Ok(100));
        assert_eq!(period_samples(&reference(&[(1e-6, 1.0)]), T), Ok(10_000));
        // The lab nonperiodic scenario's integer frequencies repeat every second.
        assert_eq!(period_samples(&reference(&[(1e-6, 5.0), (1e-6, 23.0), (1e-6, 47.0), (1e-6, 89.0)]), T), Ok(10_000));
        assert_eq!(period_samples(&reference(&[(1e-6, 100.0), (1e-6, 30.0)]), T), Ok(1000));
        let e = period_samples(&reference(&[(1e-6, 100.0), (1e-6, std::f64::consts::PI)]), T).unwrap_err();
        assert!(matches!(e, LearningError::NotPeriodic { frequency_hz, .. } if frequency_hz == std::f64::consts::PI), "{e}");
        assert_eq!(period_samples(&Reference::zero(), T), Err(LearningError::Constant));
    }

    #[test]
    fn a_low_line_passes_with_exact_preview_derivatives_and_a_high_one_is_cut() {
        // γ = 1 from no correction: D_1 = Q_f · E. A 30 Hz line (well under f_c) passes almost
        // whole, and its preview value and derivatives are the analytic ones times Q_f(30 Hz).
        let (n, fc) = (1000, 350.0);
        let mut learner = Learner::new(n, T, LearningParams::new(1.0, fc)).unwrap();
        let w = 2.0 * PI * 30.0;
        let e: Vec<f64> = (0..n).map(|k| 1e-6 * (w * k as f64 * T).sin() + 1e-7 * (2.0 * PI * 2000.0 * k as f64 * T).sin()).collect();
        let mut next = Correction::zero(n);
        learner.update(&e, &[0.0; 1000], &mut next);
        let q30 = 1.0 / (1.0 + (30.0 / fc).powi(8));
        let q2000 = 1.0 / (1.0 + (2000.0 / fc).powi(8));
        // The n-th derivative of A·sin(ωt): A·ωⁿ·sin(ωt + n·π/2).
        let line = |a: f64, w: f64, t: f64, order: i32| a * w.powi(order) * (w * t + order as f64 * PI / 2.0).sin();
        let w2000 = 2.0 * PI * 2000.0;
        for k in [0, 17, 333, 999] {
            let t = k as f64 * T + 0.5 * T;
            for order in 0..4 {
                let expect = line(1e-6 * q30, w, t, order) + line(1e-7 * q2000, w2000, t, order);
                let got = next.preview[k][order as usize];
                let tol = 1e-9 * line(1e-6, w, 0.0, order).abs().max(line(1e-6, w, PI / 2.0 / w, order).abs());
                assert!((got - expect).abs() < tol, "k {k} order {order}: {got} vs {expect}");
            }
            let at_tick = line(1e-6 * q30, w, k as f64 * T, 0) + line(1e-7 * q2000, w2000, k as f64 * T, 0);
            assert!((next.at_tick_m[k] - at_tick).abs() < 1e-13, "k {k}");
        }
    }

    #[test]
    fn the_update_adds_the_gain_times_the_error_to_the_correction() {
        // A line inside the pass band: D_{j+1} ≈ D_j + γ·E_j, and repeated updates on a fixed
        // error grow the correction linearly, as the P-type law does before the loop reacts.
        let n = 100;
        let mut learner = Learner::new(n, T, LearningParams::new(0.3, 1000.0)).unwrap();
        let e: Vec<f64> = (0..n).map(|k| 1e-6 * (2.0 * PI * k as f64 / n as f64).sin()).collect();
        let (mut a, mut b) = (Correction::zero(n), Correction::zero(n));
        for _ in 0..3 {
            learner.update(&e, &a.at_tick_m, &mut b);
            std::mem::swap(&mut a, &mut b);
        }
        let q = 1.0 / (1.0 + (100.0f64 / 1000.0).powi(8));
        let expected = 0.3 * e[25] * (q + q * q + q * q * q);
        assert!((a.at_tick_m[25] - expected).abs() < 1e-18, "{} vs {expected}", a.at_tick_m[25]);
    }

    #[test]
    fn bad_gains_and_cutoffs_are_refused() {
        for gain in [0.0, -0.1, 1.5, f64::NAN] {
            assert!(matches!(Learner::new(100, T, LearningParams::new(gain, 300.0)), Err(LearningError::Gain(_))));
        }
        assert!(matches!(Learner::new(100, T, LearningParams::new(0.3, 6000.0)), Err(LearningError::Cutoff { .. })));
    }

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
