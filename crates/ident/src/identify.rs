//! The whole identification of one record (DESIGN §10): the FRFs of u → I and u → y over the
//! multisine's measured periods, K1 and τ from u → I, then the Bouc-Wen and mechanics parameters
//! by output error from the measured current, and the residual of the start and the fitted model
//! on the held-out validation segment. Also maps a known truth (a twin) onto the held b0 and α, so
//! that it can be compared with what was identified.
//!
//! Pure computation on a [`Record`]; no I/O.

use crate::amplifier::{AmplifierError, AmplifierFit, fit_amplifier};
use crate::frf::{Frf, FrfError, estimate};
use crate::program::{Program, SegmentKind};
use crate::record::Record;
use crate::stage::{StageError, StageFit, StageModel, fit_stage, simulate};
use galfenol_control::NominalModel;
use galfenol_control::model::{BoucWenParams, MechanicsParams};

/// What an identification found.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    /// The model it started from (the configured one): b0 and α are held at its values.
    pub start: NominalModel,
    /// The identified model.
    pub model: NominalModel,
    /// K1, τ and the delay from u → I (the samples must carry the current).
    pub amplifier: AmplifierFit,
    pub stage: StageFit,
    /// u → I and u → y over the multisine's measured periods (when the program has one).
    pub frf_current: Option<Frf>,
    pub frf_displacement: Option<Frf>,
    /// rms of y − x_model on the held-out validation segment, m: (start model, identified model).
    pub validation_rms_m: Option<(f64, f64)>,
    /// rms of y − x_model over the fitted samples for the start model, m (the fitted one's is in
    /// `stage`).
    pub start_residual_rms_m: f64,
    /// The measurement noise, rms in m, from the spread of the multisine's repeated periods: what
    /// a perfect model's residual would be.
    pub noise_rms_m: Option<f64>,
}

impl Identification {
    /// Whether the fitted residual is within `factor` times the noise (a fit that did not reach the
    /// stage, or a structure the model lacks, leaves far more).
    pub fn residual_at_noise(&self, factor: f64) -> Option<bool> {
        self.noise_rms_m.map(|n| self.stage.residual_rms_m <= factor * n)
    }
}

/// rms over the samples of a period of the spread of y across the measured periods.
fn noise_rms(program: &Program, record: &Record) -> Option<f64> {
    let seg = program.multisine()?;
    let SegmentKind::Multisine { period_samples: n, transient_periods, measured_periods: p, .. } = &seg.kind else { return None };
    let first = seg.start + transient_periods * n;
    let y = &record.displacement_m;
    let mut sum = 0.0;
    for i in 0..*n {
        let values = (0..*p).map(|j| y[first + j * n + i]);
        let mean = values.clone().sum::<f64>() / *p as f64;
        sum += values.map(|v| (v - mean).powi(2)).sum::<f64>() / (*p - 1) as f64;
    }
    Some((sum / *n as f64).sqrt())
}

/// Why the identification failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error("the record has {record} samples but the program {program}")]
    Length { record: usize, program: usize },
    #[error("the samples carry no current: this fit needs it (the output-error fit is driven by the measured current)")]
    NoCurrent,
    #[error("frequency response: {0}")]
    Frf(#[from] FrfError),
    #[error("amplifier: {0}")]
    Amplifier(#[from] AmplifierError),
    #[error("Bouc-Wen and mechanics: {0}")]
    Stage(#[from] StageError),
}

/// Identify from `record`, the response to `program`, starting from `start`; the Jacobian uses up
/// to `threads` threads.
pub fn identify(program: &Program, record: &Record, start: NominalModel, threads: usize) -> Result<Identification, IdentifyError> {
    if record.len() != program.command_v.len() {
        return Err(IdentifyError::Length { record: record.len(), program: program.command_v.len() });
    }
    let current = record.current_a.as_deref().ok_or(IdentifyError::NoCurrent)?;
    let t = record.sample_period_s;
    let (frf_current, frf_displacement) = frfs(program, record)?;
    let fit_ranges = valid_stretches(program.segments.iter().filter(|s| s.for_fit()).map(|s| s.range()), &record.valid);
    let amplifier = fit_amplifier(&record.command_v, current, t, &fit_ranges)?;
    let stage_start = StageModel { hysteresis: start.hysteresis, mechanics: start.mechanics };
    let stage = fit_stage(stage_start, current, &record.displacement_m, t, &fit_ranges, threads)?;
    let model = NominalModel {
        amplifier: galfenol_control::AmplifierParams {
            gain_a_per_v: amplifier.gain_a_per_v.value,
            time_constant_s: amplifier.time_constant_s.value,
        },
        hysteresis: stage.model.hysteresis,
        mechanics: stage.model.mechanics,
    };
    let rms_over = |m: &StageModel, ranges: &[std::ops::Range<usize>]| {
        let mut x = vec![0.0; current.len()];
        simulate(m, current, t, &mut x);
        let (sum, n) =
            ranges.iter().flat_map(|r| r.clone()).fold((0.0, 0usize), |(s, n), k| (s + (record.displacement_m[k] - x[k]).powi(2), n + 1));
        (sum / n.max(1) as f64).sqrt()
    };
    let validation = valid_stretches(program.segments.iter().filter(|s| !s.for_fit()).map(|s| s.range()), &record.valid);
    let validation_rms_m = (!validation.is_empty()).then(|| (rms_over(&stage_start, &validation), rms_over(&stage.model, &validation)));
    Ok(Identification {
        start,
        model,
        amplifier,
        start_residual_rms_m: rms_over(&stage_start, &fit_ranges),
        stage,
        frf_current,
        frf_displacement,
        validation_rms_m,
        noise_rms_m: noise_rms(program, record),
    })
}

/// `ranges` split into the stretches of consecutive valid ticks.
fn valid_stretches(ranges: impl Iterator<Item = std::ops::Range<usize>>, valid: &[bool]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    for r in ranges {
        let mut start = None;
        for k in r.clone() {
            match (valid.get(k).copied().unwrap_or(false), start) {
                (true, None) => start = Some(k),
                (false, Some(s)) => {
                    out.push(s..k);
                    start = None;
                }
                _ => {}
            }
        }
        if let Some(s) = start {
            out.push(s..r.end);
        }
    }
    out
}

/// u → I (when the record has the current) and u → y over the program's multisine periods.
pub fn frfs(program: &Program, record: &Record) -> Result<(Option<Frf>, Option<Frf>), FrfError> {
    let Some(seg) = program.multisine() else { return Ok((None, None)) };
    let SegmentKind::Multisine { lines, period_samples, transient_periods, measured_periods, .. } = &seg.kind else {
        return Ok((None, None));
    };
    let first = seg.start + transient_periods * period_samples;
    let t = record.sample_period_s;
    let current = match &record.current_a {
        Some(c) => Some(estimate(&record.command_v, c, t, first, *period_samples, *measured_periods, lines)?),
        None => None,
    };
    let displacement = estimate(&record.command_v, &record.displacement_m, t, first, *period_samples, *measured_periods, lines)?;
    Ok((current, Some(displacement)))
}

/// What `model` (with the transport delay `delay_s`) records for `program`, noise-free: to
/// compare a model's FRF with the measured one by the same estimator.
pub fn model_record(program: &Program, model: &NominalModel, delay_s: f64) -> Result<Record, crate::record::RunError> {
    let mut twin = galfenol_twin::TwinParams::nominal(model, program.sample_period_s, program.limit_v);
    twin.transport_delay_s = delay_s.clamp(0.0, 0.999 * program.sample_period_s);
    crate::record::run_on_twin(program, twin)
}

/// The displacement `model` predicts from the record's measured current (what the fit compares).
pub fn predicted_displacement_m(model: &NominalModel, record: &Record) -> Option<Vec<f64>> {
    let current = record.current_a.as_deref()?;
    let mut x = vec![0.0; current.len()];
    simulate(&StageModel { hysteresis: model.hysteresis, mechanics: model.mechanics }, current, record.sample_period_s, &mut x);
    Some(x)
}

/// A true stage written with the held b0 and α of `held` (DESIGN §10's two scale symmetries): the
/// force scaled by b0_true/b0_held, and h by c = α_held/α_true, which maps (α, β, γ, K_h) to
/// (c·α, c^(1−n)·β, c^(1−n)·γ, K_h/c). The result moves the stage exactly as `truth` does.
pub fn map_to_held(truth: &NominalModel, held: &NominalModel) -> NominalModel {
    let force_scale = truth.mechanics.b0 / held.mechanics.b0;
    let h = truth.hysteresis;
    let c = held.hysteresis.alpha / h.alpha;
    let shape_scale = c.powf(1.0 - h.n);
    NominalModel {
        amplifier: truth.amplifier,
        hysteresis: BoucWenParams {
            k_l_n_per_a: h.k_l_n_per_a * force_scale,
            k_h_n_per_a: h.k_h_n_per_a * force_scale / c,
            alpha: held.hysteresis.alpha,
            beta: h.beta * shape_scale,
            gamma: h.gamma * shape_scale,
            n: h.n,
        },
        mechanics: MechanicsParams { b0: held.mechanics.b0, ..truth.mechanics },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_twin::{Twin, TwinParams};

    #[test]
    fn a_truth_mapped_to_the_held_scales_moves_the_stage_the_same() {
        let truth = NominalModel {
            amplifier: galfenol_control::AmplifierParams { gain_a_per_v: 0.198, time_constant_s: 1.56e-3 },
            hysteresis: BoucWenParams {
                k_l_n_per_a: 0.006969,
                k_h_n_per_a: 0.008585,
                alpha: -0.4455,
                beta: 0.3193,
                gamma: -0.1067,
                n: 1.13,
            },
            mechanics: MechanicsParams { b0: 33.609, a1: 840.02, a0: 94743.0 },
        };
        let held = NominalModel { amplifier: truth.amplifier, hysteresis: BoucWenParams::TABLE_1, mechanics: MechanicsParams::PAPER };
        let mapped = map_to_held(&truth, &held);
        assert_eq!((mapped.hysteresis.alpha, mapped.mechanics.b0), (-0.45, 32.95));
        let mut a = Twin::new(TwinParams::nominal(&truth, 1e-4, 10.0)).unwrap();
        let mut b = Twin::new(TwinParams::nominal(&mapped, 1e-4, 10.0)).unwrap();
        let mut worst = 0.0f64;
        for k in 0..20_000 {
            let u = 9.0 * (2.0 * std::f64::consts::PI * 1.0 * k as f64 * 1e-4).sin();
            a.advance(u);
            b.advance(u);
            worst = worst.max((a.stage_displacement_m() - b.stage_displacement_m()).abs());
        }
        assert!(worst < 1e-15, "{worst:e}");
    }
}
