//! What learning reports: its phase, its status figures and the per-tick event bits, as
//! telemetry carries them. Plain data; no update, no I/O.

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
