//! The Fig. 6 analogue (DESIGN §7): a 10 V open-loop sine into the twin against the nominal model
//! with and without amplifier dynamics; the modeling error is max |x_twin − x_model| of the stage
//! displacement over a window, with the sine faded in and timed like the paper scenario of the same
//! frequency (DESIGN §6: [`Protocol::for_frequency`]).
//!
//! Uses the twin and the nominal model as they are; only noise and disturbance are removed so the
//! comparison sees the models alone. No I/O.

use galfenol_control::NominalModel;
use galfenol_control::reference::{Reference, Sine};
use galfenol_settings::Scenario;
use galfenol_twin::{Twin, TwinError, TwinParams};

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

/// Timing of one comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    pub frequency_hz: f64,
    /// T_r of the fade-in, in s.
    pub fade_in_s: f64,
    pub duration_s: f64,
    /// The error window [start, end] in s.
    pub window_s: [f64; 2],
}

impl Protocol {
    /// The timing of the configuration's scenario that is a single sine at this frequency (its
    /// fade-in, duration and error window: scenarios are data, DESIGN §6), or, if it has none,
    /// three periods with a one-period fade-in, measured over the last two.
    pub fn for_frequency(scenarios: &[Scenario], frequency_hz: f64) -> Self {
        let single = scenarios
            .iter()
            .find(|s| matches!(s.reference.as_sines().map(|c| c.sines()), Some([only]) if only.frequency_hz == frequency_hz));
        match single {
            Some(s) => Self { frequency_hz, fade_in_s: s.reference.fade_in_s(), duration_s: s.duration_s, window_s: s.error_window_s },
            None => {
                let p = 1.0 / frequency_hz;
                Self { frequency_hz, fade_in_s: p, duration_s: 3.0 * p, window_s: [p, 3.0 * p] }
            }
        }
    }
}

/// Drive `twin` (noise and disturbance removed) and the nominal model with the faded-in sine
/// u = S(t/T_r)·A·sin(2π f t), sampled and held at the twin's period.
pub fn model_fit(model: &NominalModel, twin: &TwinParams, protocol: Protocol, amplitude_v: f64) -> Result<ModelFit, TwinError> {
    let mut truth = twin.clone();
    truth.sensor_noise_rms_m = 0.0;
    truth.disturbance_v = galfenol_control::Sines::zero();
    let t = twin.sample_period_s;
    let nominal = TwinParams::nominal(model, t, twin.dac_limit_v.max(amplitude_v));
    let mut static_amp = nominal.clone();
    static_amp.amplifier.time_constant_s = 0.0;
    truth.dac_limit_v = truth.dac_limit_v.max(amplitude_v);
    let (mut a, mut b, mut c) = (Twin::new(truth)?, Twin::new(nominal)?, Twin::new(static_amp)?);
    let sine =
        Reference::sines(&[Sine { amplitude: amplitude_v, frequency_hz: protocol.frequency_hz, phase_rad: 0.0 }], protocol.fade_in_s)
            .unwrap_or_else(|_| Reference::zero());
    let ticks = (protocol.duration_s / t).round() as u64;
    let mut rows = Vec::with_capacity(ticks as usize);
    for k in 0..ticks {
        let t_s = k as f64 * t;
        let u = sine.value(t_s);
        rows.push(ModelFitRow {
            t_s,
            command_v: u,
            twin_m: a.stage_displacement_m(),
            model_m: b.stage_displacement_m(),
            model_static_m: c.stage_displacement_m(),
        });
        a.advance(u);
        b.advance(u);
        c.advance(u);
    }
    let [w0, w1] = protocol.window_s;
    let max =
        |f: &dyn Fn(&ModelFitRow) -> f64| rows.iter().filter(|r| r.t_s >= w0 - 1e-9 && r.t_s <= w1 + 1e-9).map(f).fold(0.0, f64::max) * 1e6;
    Ok(ModelFit {
        frequency_hz: protocol.frequency_hz,
        amplitude_v,
        with_amplifier_um: max(&|r| (r.twin_m - r.model_m).abs()),
        without_amplifier_um: max(&|r| (r.twin_m - r.model_static_m).abs()),
        rows,
    })
}
