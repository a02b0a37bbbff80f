//! Whether a reference can be tracked before anything moves: the command the controller's own
//! model predicts for it (the HOB feedforward with perfect tracking, unclamped), and how much of
//! the reference lies above what the DOB follows.
//!
//! Pure computation over the whole reference at the sample rate (it allocates one buffer for the
//! spectrum); it never runs on the loop and never decides anything: callers refuse or warn.

use crate::law::{ControlLaw, ControlLawError, ControlLawParams, ControllerKind, QFilterKind};
use crate::reference::Reference;
use num_complex::Complex64;
use rustfft::FftPlanner;

/// What the model predicts for one reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Peak |u| of the feedforward command, V, and when it occurs, s.
    pub peak_v: f64,
    pub peak_at_s: f64,
    /// rms of the feedforward command, V.
    pub rms_v: f64,
    /// The bandwidth the reference is compared with (the DOB's Q filter), Hz; None without a DOB.
    pub bandwidth_hz: Option<f64>,
    /// rms of the reference's content above that bandwidth, as a fraction of its rms (Hann window
    /// over the whole run); 0 without a DOB.
    pub above_bandwidth_fraction: f64,
    /// x_d(0), m: the stage starts at rest at 0, so anything else is a step at t = 0.
    pub start_m: f64,
}

/// The Q filter's bandwidth in Hz.
pub fn dob_bandwidth_hz(q: &QFilterKind) -> f64 {
    match *q {
        QFilterKind::FourthOrder { bandwidth_hz, .. } => bandwidth_hz,
        QFilterKind::PaperSecondOrder { cutoff_hz, .. } => cutoff_hz,
    }
}

/// Predict the command of `params`' model on `reference` over `ticks` ticks: the `hob` law (no
/// learning, no probe, no clamp) stepped with the measurement equal to x_d, which is what the
/// feedforward asks for when tracking is perfect. The DOB bandwidth is `params`' when its kind is
/// `hobdob`.
pub fn predict(params: &ControlLawParams, reference: &Reference, ticks: u64) -> Result<Prediction, ControlLawError> {
    let model_only = ControlLawParams { kind: ControllerKind::Hob, learning: None, probe: None, command_limit_v: f64::INFINITY, ..*params };
    let mut law = ControlLaw::new(model_only, reference.clone())?;
    let period_s = params.sample_period_s;
    let (mut peak_v, mut peak_at_s, mut sum_sq) = (0.0f64, 0.0, 0.0);
    let n = usize::try_from(ticks).unwrap_or(usize::MAX);
    let mut x_d = Vec::with_capacity(n);
    for tick in 0..ticks {
        let x = law.reference_at_tick_m(tick);
        let u = law.step(tick, x).requested_command_v;
        x_d.push(x);
        sum_sq += u * u;
        if u.abs() > peak_v || !u.is_finite() {
            peak_v = if u.is_finite() { u.abs() } else { f64::INFINITY };
            peak_at_s = tick as f64 * period_s;
            if !u.is_finite() {
                break;
            }
        }
    }
    let bandwidth_hz = (params.kind == ControllerKind::HobDob).then(|| dob_bandwidth_hz(&params.dob.q));
    let above_bandwidth_fraction = bandwidth_hz.map_or(0.0, |f| fraction_above(&x_d, period_s, f));
    Ok(Prediction {
        peak_v,
        peak_at_s,
        rms_v: if ticks > 0 { (sum_sq / ticks as f64).sqrt() } else { 0.0 },
        bandwidth_hz,
        above_bandwidth_fraction,
        start_m: reference.value(0.0),
    })
}

/// rms of the content of `x` (sampled at `period_s`) above `cutoff_hz` over its whole rms, with
/// the mean removed and a Hann window (so that a record that does not repeat does not leak).
pub fn fraction_above(x: &[f64], period_s: f64, cutoff_hz: f64) -> f64 {
    let n = x.len();
    if n < 4 {
        return 0.0;
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let mut buffer: Vec<Complex64> = x
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let w = 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos();
            Complex64::new((v - mean) * w, 0.0)
        })
        .collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut buffer);
    let (mut total, mut above) = (0.0, 0.0);
    for (k, c) in buffer.iter().enumerate().take(n / 2 + 1).skip(1) {
        let power = c.norm_sqr();
        total += power;
        if k as f64 / (n as f64 * period_s) > cutoff_hz {
            above += power;
        }
    }
    if total > 0.0 { (above / total).sqrt() } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::law::DobParams;
    use crate::reference::Sine;

    fn params() -> ControlLawParams {
        ControlLawParams {
            command_limit_v: 10.0,
            dob: DobParams { q: QFilterKind::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, back_calculation: false },
            ..crate::law::tests::params(ControllerKind::HobDob)
        }
    }

    #[test]
    fn the_papers_100_hz_sine_needs_about_44_volts_near_its_displacement_peaks() {
        let r = Reference::sines(&[Sine { amplitude: 2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
        let p = predict(&params(), &r, 2500).unwrap();
        assert!((p.peak_v - 44.0).abs() < 3.0, "{p:?}");
        // Within a tenth of a period of a displacement peak (phase ¼ or ¾ of x = A sin(ωt)):
        // 100 Hz is above the stage's 49 Hz resonance (√a0), where the inverse is mass-like, −ω²x,
        // plus the damping's and the amplifier's lead (0.08 period here). The largest is at
        // 13.3 ms, in the fade-in's last period, where the envelope's slope adds to it.
        let phase = (p.peak_at_s * 100.0).fract();
        let from_displacement_peak = [0.25, 0.75].iter().map(|v| (phase - v).abs()).fold(f64::INFINITY, f64::min);
        assert!(p.peak_at_s > 0.0 && p.peak_at_s < 0.25 && from_displacement_peak < 0.1, "{p:?}: phase {phase}");
        assert!(p.above_bandwidth_fraction < 1e-3 && p.start_m == 0.0);
        // Ten times smaller: ten times less command (the model is nearly linear at 100 Hz).
        let small = Reference::sines(&[Sine { amplitude: 0.2e-6, frequency_hz: 100.0, phase_rad: 0.0 }], 0.02).unwrap();
        let q = predict(&params(), &small, 2500).unwrap();
        assert!(q.peak_v < 0.2 * p.peak_v && q.peak_v > 0.05 * p.peak_v, "{q:?}");
    }

    #[test]
    fn content_above_the_bandwidth_is_measured() {
        let t = 1e-4;
        let x: Vec<f64> = (0..10_000)
            .map(|i| {
                (2.0 * std::f64::consts::PI * 50.0 * i as f64 * t).sin() + 0.1 * (2.0 * std::f64::consts::PI * 1500.0 * i as f64 * t).sin()
            })
            .collect();
        let f = fraction_above(&x, t, 600.0);
        assert!((f - 0.1 / (1.0f64 + 0.01).sqrt()).abs() < 2e-3, "{f}");
        assert!(fraction_above(&x[..], t, 2000.0) < 1e-4);
    }
}
