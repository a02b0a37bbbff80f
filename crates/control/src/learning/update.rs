//! The update itself: one period's correction ([`Correction`]) and the FFT that computes the
//! next from it and the period's error ([`Learner`]). Allocates at construction only; never on
//! the real-time thread (a period-long FFT).

use super::*;
use num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;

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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::reference::Sine;

    const T: f64 = 1e-4;

    pub(in crate::learning) fn reference(sines: &[(f64, f64)]) -> Reference {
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
}
