//! The Fig. 6 analogue (DESIGN §7): a 10 V open-loop sine into the twin against the nominal model
//! with and without amplifier dynamics; the modeling error is max |x_twin − x_model|.
//!
//! Uses the twin and the nominal model as they are; only noise and disturbance are removed so the
//! comparison sees the models alone. No I/O.

use galfenol_control::NominalModel;
use galfenol_plant_sim::{Twin, TwinError, TwinParams};
use galfenol_control::reference::Reference;
use std::f64::consts::PI;

/// One sample of the comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFitRow {
    pub t_s: f64,
    /// The open-loop command in V.
    pub command_v: f64,
    /// Stage displacement of the twin, in m.
    pub twin_m: f64,
    /// Nominal model with amplifier dynamics, in m.
    pub model_m: f64,
    /// Nominal model without amplifier dynamics (I = K1·u), in m.
    pub model_static_m: f64,
}

/// The comparison at one frequency.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelFit {
    pub frequency_hz: f64,
    pub amplitude_v: f64,
    /// max |x_twin − x_model| in µm, model with amplifier dynamics.
    pub with_amplifier_um: f64,
    /// The same without amplifier dynamics.
    pub without_amplifier_um: f64,
    pub rows: Vec<ModelFitRow>,
}

/// Drive `twin` (noise and disturbance removed) and the nominal model with u = A·sin(2π f t) for
/// `periods` periods, sampled and held at the twin's period.
pub fn model_fit(model: &NominalModel, twin: &TwinParams, frequency_hz: f64, amplitude_v: f64, periods: u32) -> Result<ModelFit, TwinError> {
    let mut truth = twin.clone();
    truth.sensor_noise_rms_m = 0.0;
    truth.disturbance_v = Reference::zero();
    let t = twin.sample_period_s;
    let nominal = TwinParams::nominal(model, t, twin.dac_limit_v.max(amplitude_v));
    let mut static_amp = nominal.clone();
    static_amp.amplifier.time_constant_s = 0.0;
    truth.dac_limit_v = truth.dac_limit_v.max(amplitude_v);
    let (mut a, mut b, mut c) = (Twin::new(truth)?, Twin::new(nominal)?, Twin::new(static_amp)?);
    let ticks = (periods as f64 / frequency_hz / t).round() as u64;
    let mut rows = Vec::with_capacity(ticks as usize);
    for k in 0..ticks {
        let t_s = k as f64 * t;
        let u = amplitude_v * (2.0 * PI * frequency_hz * t_s).sin();
        rows.push(ModelFitRow { t_s, command_v: u, twin_m: a.stage_displacement_m(), model_m: b.stage_displacement_m(), model_static_m: c.stage_displacement_m() });
        a.advance(u);
        b.advance(u);
        c.advance(u);
    }
    let max = |f: &dyn Fn(&ModelFitRow) -> f64| rows.iter().map(f).fold(0.0, f64::max) * 1e6;
    Ok(ModelFit {
        frequency_hz,
        amplitude_v,
        with_amplifier_um: max(&|r| (r.twin_m - r.model_m).abs()),
        without_amplifier_um: max(&|r| (r.twin_m - r.model_static_m).abs()),
        rows,
    })
}
