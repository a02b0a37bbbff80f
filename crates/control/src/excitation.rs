//! Excitation signals for identification (DESIGN §10, issue 14): a periodic multisine over a chosen
//! band, with random phases picked for a low crest factor, an integer number of samples per period
//! (so every excited line falls exactly on a DFT bin), scaled so that its peak is the requested
//! amplitude. A design that would exceed the DAC range, or whose band holds no line below Nyquist,
//! is refused before anything moves.
//!
//! Designed once (allocates the period's table); `value` never allocates.

use rand::{Rng, SeedableRng};
use std::f64::consts::PI;

/// How the excited lines' amplitudes fall with frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Spectrum {
    /// Equal amplitude on every line.
    Flat,
    /// Amplitude ∝ f^−slope (slope 1: −20 dB/decade), for stages whose response falls with frequency.
    PowerLaw { slope: f64 },
}

/// Which harmonics of the band are excited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lines {
    /// Every harmonic of 1/(N·T) inside the band.
    All,
    /// A random-odd multisine: odd harmonics only, and in each group of `group` consecutive odd
    /// ones, one chosen at random is left out. The even and the left-out odd lines then show
    /// nonlinear distortion (even and odd order) apart from noise.
    RandomOdd { group: usize },
}

/// What to design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultisineSpec {
    pub sample_period_s: f64,
    /// Samples per period: the frequency resolution is 1/(N·T).
    pub period_samples: usize,
    /// Excited band [f_lo, f_hi], Hz: every harmonic of 1/(N·T) inside it.
    pub band_hz: [f64; 2],
    pub lines: Lines,
    pub spectrum: Spectrum,
    /// The signal's peak, V (it is scaled to exactly this).
    pub peak_v: f64,
    /// The DAC range, V: a peak above it is refused.
    pub limit_v: f64,
    /// Random-phase trials; the one with the lowest crest factor is kept.
    pub phase_trials: u32,
    pub seed: u64,
}

/// Why a design was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExcitationError {
    #[error("peak {peak_v} V exceeds the DAC range ±{limit_v} V")]
    AboveLimit { peak_v: f64, limit_v: f64 },
    #[error("the band [{lo}, {hi}] Hz reaches Nyquist ({nyquist_hz} Hz at this sample rate): its upper edge must be below it")]
    AboveNyquist { lo: f64, hi: f64, nyquist_hz: f64 },
    #[error("the band [{lo}, {hi}] Hz holds no harmonic of {resolution_hz} Hz below Nyquist ({nyquist_hz} Hz)")]
    EmptyBand { lo: f64, hi: f64, resolution_hz: f64, nyquist_hz: f64 },
    #[error("invalid design: {0}")]
    Invalid(&'static str),
}

/// A designed multisine: one period of samples, repeated.
#[derive(Debug, Clone, PartialEq)]
pub struct Multisine {
    /// The excited DFT bins (harmonic numbers k: f = k/(N·T)).
    pub lines: Vec<usize>,
    /// One period, V.
    period: Vec<f64>,
    /// Peak / rms of the period.
    pub crest_factor: f64,
}

impl Multisine {
    pub fn design(spec: &MultisineSpec) -> Result<Self, ExcitationError> {
        let n = spec.period_samples;
        if n < 4 || !(spec.sample_period_s.is_finite() && spec.sample_period_s > 0.0) {
            return Err(ExcitationError::Invalid("needs at least 4 samples per period and a positive sample period"));
        }
        if n > crate::program::MAX_PERIOD_SAMPLES {
            return Err(ExcitationError::Invalid("more samples per period than a period may have (2^17)"));
        }
        if !(spec.peak_v.is_finite() && spec.peak_v > 0.0) {
            return Err(ExcitationError::Invalid("the peak must be a positive number of volts"));
        }
        if spec.peak_v > spec.limit_v {
            return Err(ExcitationError::AboveLimit { peak_v: spec.peak_v, limit_v: spec.limit_v });
        }
        let resolution_hz = 1.0 / (n as f64 * spec.sample_period_s);
        let nyquist_hz = 0.5 / spec.sample_period_s;
        let [lo, hi] = spec.band_hz;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(ExcitationError::Invalid("the band must be two positive frequencies, the lower first"));
        }
        if hi >= nyquist_hz {
            return Err(ExcitationError::AboveNyquist { lo, hi, nyquist_hz });
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed);
        let in_band: Vec<usize> = (1..n.div_ceil(2)).filter(|&k| (lo..=hi).contains(&(k as f64 * resolution_hz))).collect();
        let lines: Vec<usize> = match spec.lines {
            Lines::All => in_band,
            Lines::RandomOdd { group } => {
                if group < 2 {
                    return Err(ExcitationError::Invalid("a random-odd multisine needs groups of at least 2 odd lines"));
                }
                let odd: Vec<usize> = in_band.into_iter().filter(|k| k % 2 == 1).collect();
                odd.chunks(group)
                    .flat_map(|g| {
                        let skip = if g.len() == group { Some(rng.random_range(0..group)) } else { None };
                        g.iter().enumerate().filter(move |(i, _)| Some(*i) != skip).map(|(_, &k)| k)
                    })
                    .collect()
            }
        };
        if lines.is_empty() {
            return Err(ExcitationError::EmptyBand { lo, hi, resolution_hz, nyquist_hz });
        }
        let amplitude = |k: usize| match spec.spectrum {
            Spectrum::Flat => 1.0,
            Spectrum::PowerLaw { slope } => (k as f64 / lines[0] as f64).powf(-slope),
        };
        let mut best: Option<(f64, Vec<f64>)> = None;
        // x[i] = Σ_k a_k·cos(2π·k·i/N + φ_k) = Re Σ_k a_k·e^{jφ_k}·e^{j2π·k·i/N}: one inverse
        // FFT of N points per trial (rustfft's inverse is unnormalized), O(N log N) where the sum
        // written out is O(N·lines): a set of the largest period validates in milliseconds.
        let ifft = rustfft::FftPlanner::<f64>::new().plan_fft_inverse(n);
        let mut spectrum = vec![rustfft::num_complex::Complex::new(0.0, 0.0); n];
        for _ in 0..spec.phase_trials.max(1) {
            let phases: Vec<f64> = lines.iter().map(|_| rng.random::<f64>() * 2.0 * PI).collect();
            spectrum.iter_mut().for_each(|c| *c = rustfft::num_complex::Complex::new(0.0, 0.0));
            for (&k, &p) in lines.iter().zip(&phases) {
                spectrum[k] = rustfft::num_complex::Complex::from_polar(amplitude(k), p);
            }
            let mut time = spectrum.clone();
            ifft.process(&mut time);
            let period: Vec<f64> = time.iter().map(|c| c.re).collect();
            let crest = crest_factor(&period);
            if best.as_ref().is_none_or(|(c, _)| crest < *c) {
                best = Some((crest, period));
            }
        }
        let (crest, mut period) = best.expect("at least one trial");
        let peak = period.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        period.iter_mut().for_each(|v| *v *= spec.peak_v / peak);
        Ok(Self { lines, period, crest_factor: crest })
    }

    /// The command at sample `k` (the period repeats).
    #[inline]
    pub fn value(&self, k: u64) -> f64 {
        self.period[(k % self.period.len() as u64) as usize]
    }

    /// Samples per period.
    pub fn period_samples(&self) -> usize {
        self.period.len()
    }

    /// One period of samples, V.
    pub fn period(&self) -> &[f64] {
        &self.period
    }
}

fn crest_factor(x: &[f64]) -> f64 {
    let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let rms = (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    if rms > 0.0 { peak / rms } else { f64::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fft_synthesis_equals_the_sum_of_cosines() {
        let s = MultisineSpec { period_samples: 997, phase_trials: 1, ..spec() };
        let m = Multisine::design(&s).unwrap();
        // The same draw of phases, summed directly (the design scales the best trial to the peak).
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.seed);
        let phases: Vec<f64> = m.lines.iter().map(|_| rng.random::<f64>() * 2.0 * PI).collect();
        let n = s.period_samples;
        let direct: Vec<f64> =
            (0..n).map(|i| m.lines.iter().zip(&phases).map(|(&k, &p)| (2.0 * PI * (k * i) as f64 / n as f64 + p).cos()).sum()).collect();
        let peak = direct.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (i, (&got, &want)) in m.period().iter().zip(&direct).enumerate() {
            assert!((got - want * s.peak_v / peak).abs() < 1e-9, "sample {i}: {got} vs {}", want * s.peak_v / peak);
        }
    }

    fn spec() -> MultisineSpec {
        MultisineSpec {
            sample_period_s: 1e-4,
            period_samples: 2000,
            band_hz: [10.0, 1000.0],
            lines: Lines::All,
            spectrum: Spectrum::Flat,
            peak_v: 2.0,
            limit_v: 10.0,
            phase_trials: 20,
            seed: 1,
        }
    }

    /// |X_k| of one period by the DFT's definition (a few bins: no FFT needed here).
    fn dft_magnitude(x: &[f64], k: usize) -> f64 {
        let n = x.len() as f64;
        let (re, im) = x.iter().enumerate().fold((0.0, 0.0), |(re, im), (i, v)| {
            let w = -2.0 * PI * (k * i) as f64 / n;
            (re + v * w.cos(), im + v * w.sin())
        });
        (re * re + im * im).sqrt() / n
    }

    #[test]
    fn lines_fall_on_bins_of_an_integer_period_and_nowhere_else() {
        let m = Multisine::design(&spec()).unwrap();
        // 5 Hz resolution: 10..=1000 Hz is harmonics 2..=200.
        assert_eq!((m.lines[0], *m.lines.last().unwrap(), m.lines.len()), (2, 200, 199));
        let x: Vec<f64> = (0..2000).map(|k| m.value(k)).collect();
        assert_eq!(m.value(12_345), m.value(12_345 % 2000), "periodic");
        let on = dft_magnitude(&x, 50);
        for k in [0, 1, 201, 300, 999] {
            assert!(dft_magnitude(&x, k) < 1e-9 * on.max(1e-12), "bin {k} is not excited");
        }
        // Flat: every excited line carries the same amplitude.
        for k in [2, 77, 200] {
            assert!((dft_magnitude(&x, k) - on).abs() < 1e-9, "bin {k}");
        }
        assert!((x.iter().fold(0.0f64, |a, v| a.max(v.abs())) - 2.0).abs() < 1e-12, "peak is the requested one");
    }

    #[test]
    fn the_phases_keep_the_crest_factor_low() {
        let one = Multisine::design(&MultisineSpec { phase_trials: 1, ..spec() }).unwrap();
        let many = Multisine::design(&spec()).unwrap();
        assert!(many.crest_factor <= one.crest_factor);
        // Zero phases would give √(2·199) ≈ 20; random ones stay near 3–4.
        assert!(many.crest_factor < 5.0, "{}", many.crest_factor);
        let shaped = Multisine::design(&MultisineSpec { spectrum: Spectrum::PowerLaw { slope: 1.0 }, ..spec() }).unwrap();
        let x: Vec<f64> = (0..2000).map(|k| shaped.value(k)).collect();
        let ratio = dft_magnitude(&x, 2) / dft_magnitude(&x, 20);
        assert!((ratio - 10.0).abs() < 1e-6, "−20 dB/decade: {ratio}");
    }

    #[test]
    fn a_random_odd_multisine_leaves_one_odd_line_per_group_and_every_even_line_out() {
        let m = Multisine::design(&MultisineSpec { lines: Lines::RandomOdd { group: 4 }, ..spec() }).unwrap();
        assert!(m.lines.iter().all(|k| k % 2 == 1));
        // Odd harmonics 3..=199 in band: 99 of them, 24 full groups of 4 each losing one.
        assert_eq!(m.lines.len(), 99 - 24);
        let x: Vec<f64> = (0..2000).map(|k| m.value(k)).collect();
        let on = dft_magnitude(&x, m.lines[0]);
        let skipped = (3..200).step_by(2).find(|k| !m.lines.contains(k)).unwrap();
        for k in [skipped, 4, 100, 198] {
            assert!(dft_magnitude(&x, k) < 1e-9 * on, "bin {k} is not excited");
        }
    }

    #[test]
    fn a_design_beyond_the_dac_or_with_no_line_is_refused() {
        assert_eq!(
            Multisine::design(&MultisineSpec { peak_v: 12.0, ..spec() }).unwrap_err(),
            ExcitationError::AboveLimit { peak_v: 12.0, limit_v: 10.0 }
        );
        assert!(matches!(
            Multisine::design(&MultisineSpec { band_hz: [6000.0, 9000.0], ..spec() }),
            Err(ExcitationError::AboveNyquist { nyquist_hz: 5000.0, .. })
        ));
        assert!(matches!(
            Multisine::design(&MultisineSpec { band_hz: [500.0, 5000.0], ..spec() }),
            Err(ExcitationError::AboveNyquist { .. })
        ));
        assert!(matches!(Multisine::design(&MultisineSpec { band_hz: [500.0, 100.0], ..spec() }), Err(ExcitationError::Invalid(_))));
        assert!(matches!(Multisine::design(&MultisineSpec { band_hz: [1.0, 2.0], ..spec() }), Err(ExcitationError::EmptyBand { .. })));
        assert!(matches!(Multisine::design(&MultisineSpec { peak_v: f64::NAN, ..spec() }), Err(ExcitationError::Invalid(_))));
    }
}
