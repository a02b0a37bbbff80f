//! A reproducible stall of the controller (DESIGN §13), in-process and in lockstep: for L ticks
//! from a given tick the law does not run, and the twin gets what the I/O contract plays then
//! ([`Playback`]): without look-ahead the last command held, with it the commands the law
//! predicted ahead. After the stall the law resumes either from where it stopped (hold) or from
//! the state that matches what the stage received (look-ahead: the law replayed over the stalled
//! ticks with the measurement that keeps its last error, which is how the predictions were made).
//!
//! Deterministic: the same run gives the same rows. No clock, no I/O; the trace buffer is
//! allocated once.

use crate::lockstep::RunError;
use galfenol_control::lookahead::{Applied, MAX_HORIZON, Playback, error_period_ticks, predict};
use galfenol_control::{ControlLaw, ControlLawParams, StepOutput};
use galfenol_settings::Scenario;
use galfenol_trace::{TraceRow, signals_of};
use galfenol_twin::{Twin, TwinParams};

/// L ticks from tick `at_tick` on in which the controller does not run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stall {
    pub at_tick: u64,
    pub ticks: u64,
}

/// What a stalled run applied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StallCounts {
    /// Ticks the stage got a predicted command.
    pub predicted: u64,
    /// Ticks the stage held the last command.
    pub held: u64,
    /// Ticks the stage got the safe state (the actuation timeout passed).
    pub safe_state: u64,
}

/// Run `scenario` with `law` against `twin` with `stall`, and the look-ahead if `law` has one
/// (each actuation carries `horizon_ticks` predicted commands, made again every `refresh_ticks`;
/// between two an actuation carries what lies ahead of it of the last); `timeout_ticks`: the I/O
/// side's actuation timeout.
pub fn run_lockstep_stalled(
    law: ControlLawParams,
    scenario: &Scenario,
    twin: TwinParams,
    stall: Stall,
    timeout_ticks: u64,
) -> Result<(Vec<TraceRow>, StallCounts), RunError> {
    let lookahead = law.lookahead;
    let mut law = ControlLaw::new(scenario.law_params(law), scenario.reference.clone())?;
    let mut twin = Twin::new(twin)?;
    let mut rows = Vec::with_capacity(scenario.ticks as usize);
    let period_s = law.params().sample_period_s;
    let mut playback = Playback::new(timeout_ticks);
    let mut counts = StallCounts::default();
    // The last prediction: made after tick `made_at`, for the ticks after it.
    // A horizon's worth for every actuation until the next prediction: the horizon and a
    // refresh less one.
    let horizon = lookahead.map_or(0, |l| (l.horizon_ticks as usize).min(MAX_HORIZON) + l.refresh_ticks.max(1) as usize - 1);
    let mut predicted = vec![0.0; horizon];
    let mut made_at = 0u64;
    let stall_end = stall.at_tick.saturating_add(stall.ticks);
    let period_ticks = lookahead.and_then(|l| error_period_ticks(&scenario.reference, period_s, l.horizon_ticks));
    for tick in 0..scenario.ticks {
        let m = twin.measurement();
        let out = if (stall.at_tick..stall_end).contains(&tick) {
            let (command_v, applied) = playback.command_for(tick);
            match applied {
                Applied::Predicted { .. } => counts.predicted += 1,
                Applied::Held => counts.held += 1,
                Applied::SafeState => counts.safe_state += 1,
                Applied::Fresh => {}
            }
            StepOutput { reference_m: law.reference_at_tick_m(tick), command_v, requested_command_v: command_v, ..StepOutput::default() }
        } else {
            if tick == stall_end && stall.ticks > 0 && lookahead.is_some() {
                // The resume: the law goes through the stalled ticks as its predictions did (the same
                // assumed measurements), so that its observers hold what the stage was given.
                for k in stall.at_tick..stall_end {
                    let y = match error_one_period_before(&rows, period_ticks, k) {
                        Some(e) => law.reference_at_tick_m(k) - e,
                        None => law.predicted_measurement_m(k),
                    };
                    law.step(k, y);
                }
            }
            let out = law.step(tick, m.displacement_m);
            if let Some(l) = lookahead {
                if tick == 0 || tick - made_at >= u64::from(l.refresh_ticks.max(1)) {
                    predict(&law, tick, &mut predicted, &|k| error_one_period_before(&rows, period_ticks, k));
                    made_at = tick;
                }
                // What of the last prediction lies ahead of this tick.
                let ahead = ((tick - made_at) as usize).min(predicted.len());
                let carried = &predicted[ahead..];
                playback.receive(tick, out.command_v, &carried[..carried.len().min(l.horizon_ticks as usize)]);
            } else {
                playback.receive(tick, out.command_v, &[]);
            }
            playback.command_for(tick);
            out
        };
        twin.advance(out.command_v);
        rows.push(TraceRow {
            t_s: tick as f64 * period_s,
            signals: signals_of(&out, m.displacement_m, m.true_displacement_m, m.current_a),
            clamped: out.clamped,
        });
    }
    Ok((rows, counts))
}

/// The measured error of tick `k − period_ticks`, where the prediction assumes it again (None: no
/// period, or before the run's start).
fn error_one_period_before(rows: &[TraceRow], period_ticks: Option<u64>, k: u64) -> Option<f64> {
    let at = usize::try_from(k.checked_sub(period_ticks?)?).ok()?;
    rows.get(at).map(|r| r.signals.error_m())
}

/// The tick of `scenario`'s window where its reference moves fastest (|x_d(k+1) − x_d(k)|
/// largest), among those that leave `room_ticks` of the window after them (the stall and the
/// recovery it costs, measured): where a stall costs most.
pub fn steepest_tick(scenario: &Scenario, period_s: f64, room_ticks: u64) -> u64 {
    let [from_s, to_s] = scenario.error_window_s;
    let first = (from_s / period_s).ceil() as u64;
    let last = ((to_s / period_s).floor() as u64).min(scenario.ticks.saturating_sub(2)).saturating_sub(room_ticks).max(first + 1);
    let x = |k: u64| scenario.reference.value(k as f64 * period_s);
    (first..last).max_by(|&a, &b| (x(a + 1) - x(a)).abs().total_cmp(&(x(b + 1) - x(b)).abs())).unwrap_or(first)
}
