//! What an identification run recorded, sample by sample: the command the law sent, the
//! measured displacement, the amplifier current where the samples carry it, and the noise-free
//! displacement (a twin's ground truth, for checks only: the fits never read it). Made from a
//! trace (in-process or the daemon's trace file alike), so both paths give the same record.
//!
//! Also plays a [`Program`] into a twin in-process through the `excite` control law, the loop of
//! `galfenol experiment` and of the daemon in lockstep. Pure: no files, no clock.

use crate::program::Program;
use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams, Reference};
use galfenol_trace::{TraceRow, signals_of};
use galfenol_twin::{Twin, TwinError, TwinParams};

/// One identification run.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub sample_period_s: f64,
    /// u_c[k], the command after the clamp, V.
    pub command_v: Vec<f64>,
    /// y[k], the measured displacement, m (sampled at t_k, before u_c[k] acts).
    pub displacement_m: Vec<f64>,
    /// I(t_k) in A, when the samples carry the current (ticks without it filled in linearly and
    /// marked invalid).
    pub current_a: Option<Vec<f64>>,
    /// The noise-free displacement, when known (a twin).
    pub true_displacement_m: Option<Vec<f64>>,
    /// Whether tick k had a good sample (a real-time run may lose some): the fits skip the others.
    pub valid: Vec<bool>,
}

/// Why a twin run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Twin(#[from] TwinError),
    #[error(transparent)]
    Law(#[from] ControlLawError),
}

impl Record {
    pub fn len(&self) -> usize {
        self.command_v.len()
    }

    pub fn is_empty(&self) -> bool {
        self.command_v.is_empty()
    }

    /// From a trace. A tick whose measured current is not finite is invalid; the current is
    /// then filled in linearly from its neighbours (the model is simulated through it). No
    /// current at all: `current_a` is `None`.
    pub fn from_trace(rows: &[TraceRow], sample_period_s: f64) -> Self {
        let command_v = rows.iter().map(|r| r.signals.command_v).collect();
        let displacement_m = rows.iter().map(|r| r.signals.measured_m).collect();
        let raw: Vec<f64> = rows.iter().map(|r| r.signals.measured_current_a).collect();
        let valid: Vec<bool> = rows.iter().map(|r| r.signals.measured_current_a.is_finite() && r.signals.measured_m.is_finite()).collect();
        let current_a = raw.iter().any(|v| v.is_finite()).then(|| fill_linear(&raw));
        let true_displacement_m =
            rows.iter().all(|r| r.signals.true_m.is_finite()).then(|| rows.iter().map(|r| r.signals.true_m).collect());
        let valid = if current_a.is_some() { valid } else { rows.iter().map(|r| r.signals.measured_m.is_finite()).collect() };
        Self { sample_period_s, command_v, displacement_m, current_a, true_displacement_m, valid }
    }
}

/// Non-finite values replaced by linear interpolation between the nearest finite ones (held at
/// the ends).
fn fill_linear(x: &[f64]) -> Vec<f64> {
    let mut out = x.to_vec();
    let mut last: Option<usize> = None;
    for k in 0..x.len() {
        if !x[k].is_finite() {
            continue;
        }
        match last {
            Some(j) if k > j + 1 => {
                for (i, slot) in out.iter_mut().enumerate().take(k).skip(j + 1) {
                    let q = (i - j) as f64 / (k - j) as f64;
                    *slot = x[j] + q * (x[k] - x[j]);
                }
            }
            None => out[..k].iter_mut().for_each(|v| *v = x[k]),
            _ => {}
        }
        last = Some(k);
    }
    if let Some(j) = last {
        out[j + 1..].iter_mut().for_each(|v| *v = x[j]);
    }
    out
}

/// The trace of `program` played into a twin built from `twin` by the `excite` law of `law`
/// (clamp and ceiling as in the daemon), in lockstep: y[k] from the twin, u[k] from the law, the
/// twin advanced one period with u[k] held.
pub fn trace_on_twin(program: &Program, law: ControlLawParams, twin: TwinParams) -> Result<Vec<TraceRow>, RunError> {
    let mut law = ControlLaw::excite(law, Reference::zero(), program)?;
    let mut twin = Twin::new(twin)?;
    let period_s = law.params().sample_period_s;
    let mut rows = Vec::with_capacity(program.command_v.len());
    for tick in 0..program.command_v.len() as u64 {
        let m = twin.measurement();
        let out = law.step(tick, m.displacement_m);
        twin.advance(out.command_v);
        rows.push(TraceRow {
            t_s: tick as f64 * period_s,
            signals: signals_of(&out, m.displacement_m, m.true_displacement_m, m.current_a),
            clamped: out.clamped,
        });
    }
    Ok(rows)
}

/// [`trace_on_twin`] with a law whose only relevant settings are the program's own (its sample
/// period and limit), as a [`Record`].
pub fn run_on_twin(program: &Program, twin: TwinParams) -> Result<Record, RunError> {
    let law = ControlLawParams {
        model: galfenol_control::NominalModel { amplifier: twin.amplifier, hysteresis: twin.hysteresis, mechanics: twin.mechanics },
        command_limit_v: program.limit_v,
        excitation: galfenol_control::program::ExcitationParams { multisine: None, loops: None, validation: false },
        ..ControlLawParams::design(galfenol_control::ControllerKind::Excite, program.sample_period_s)
    };
    Ok(Record::from_trace(&trace_on_twin(program, law, twin)?, program.sample_period_s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_the_current_are_filled_linearly() {
        let n = f64::NAN;
        assert_eq!(fill_linear(&[n, 1.0, n, n, 4.0, n]), [1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
        assert_eq!(fill_linear(&[0.5]), [0.5]);
    }
}
