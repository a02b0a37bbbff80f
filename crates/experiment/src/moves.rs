//! Point-to-point figures of a `moves` run (issue 17): per move, the overshoot past the target,
//! the settling time into a band around it and the error left once settled, from the trace's true
//! (noise-free) position.
//!
//! Reads a finished trace only; it never runs anything.

use galfenol_control::reference::Shape;
use galfenol_settings::Scenario;
use galfenol_trace::TraceRow;

/// The settling band: this fraction of the step, around the target.
pub const SETTLING_BAND_FRACTION: f64 = 0.02;

/// One move's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveFigures {
    pub target_m: f64,
    pub step_m: f64,
    /// How far the true position went past the target in the move's direction (≥ 0), m.
    pub overshoot_m: f64,
    /// From the reference's arrival until the true position stays within the band to the end of
    /// the dwell, s (None: it never settled in the dwell).
    pub settling_s: Option<f64>,
    /// max |x_true − target| over the dwell's second half, m.
    pub settled_error_m: f64,
}

/// The figures of every move of `scenario` that has a dwell inside `trace` (None: not a moves
/// reference).
pub fn move_figures(scenario: &Scenario, trace: &[TraceRow]) -> Option<Vec<MoveFigures>> {
    let Shape::Moves(moves) = scenario.reference.shape() else { return None };
    let mut out = Vec::new();
    for s in moves.segments() {
        let step_m = s.target_m - s.from_m;
        let (arrival, end) = (s.arrival_s(), s.end_s());
        let dwell: Vec<&TraceRow> = trace.iter().filter(|r| r.t_s >= arrival && r.t_s < end).collect();
        if step_m == 0.0 || dwell.is_empty() || end > trace.last().map_or(0.0, |r| r.t_s) + 1e-9 {
            continue;
        }
        let sign = step_m.signum();
        let overshoot_m = dwell.iter().map(|r| sign * (r.signals.true_m - s.target_m)).fold(0.0, f64::max);
        let band = SETTLING_BAND_FRACTION * step_m.abs();
        // The last sample outside the band; settled from the one after it.
        let settling_s = match dwell.iter().rposition(|r| (r.signals.true_m - s.target_m).abs() > band) {
            None => Some(0.0),
            Some(i) if i + 1 < dwell.len() => Some(dwell[i + 1].t_s - arrival),
            Some(_) => None,
        };
        let half = arrival + 0.5 * (end - arrival);
        let settled_error_m = dwell.iter().filter(|r| r.t_s >= half).map(|r| (r.signals.true_m - s.target_m).abs()).fold(0.0, f64::max);
        out.push(MoveFigures { target_m: s.target_m, step_m, overshoot_m, settling_s, settled_error_m });
    }
    Some(out)
}
