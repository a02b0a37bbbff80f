//! One tick of a trace: its time, its signals, whether the clamp acted.
//!
//! Layout only, plus the one conversion from the control law's step output.

use galfenol_bus::telemetry::TickSignals;
use galfenol_control::StepOutput;

/// One tick of a trace (the CSV row of DESIGN §6).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceRow {
    /// t_k in s.
    pub t_s: f64,
    pub signals: TickSignals,
    /// The clamp changed u[k].
    pub clamped: bool,
}

/// The signals of a step: what the law computed, with the measurement it used and the true
/// position (NaN if unknown).
#[inline]
pub fn signals_of(out: &StepOutput, measured_m: f64, true_m: f64, measured_current_a: f64) -> TickSignals {
    TickSignals {
        reference_m: out.reference_m,
        measured_m,
        true_m,
        command_v: out.command_v,
        disturbance_estimate_n: out.disturbance_estimate_n,
        hysteresis_state_a: out.hysteresis_state_a,
        current_estimate_a: out.current_estimate_a,
        measured_current_a,
    }
}
