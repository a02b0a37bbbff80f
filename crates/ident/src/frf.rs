//! The non-parametric frequency response of a periodic excitation (Pintelon & Schoukens' method for
//! periodic signals): one DFT per measured period (rustfft), the spectra averaged over the periods,
//! G(k) = Ȳ(k)/Ū(k) at every excited line, and its standard deviation from the spread of the
//! periods (noise only: a steady-state periodic response has none). At the lines that are not
//! excited, what remains of Ȳ above its own noise is nonlinear distortion: odd lines show odd-order
//! distortion (hysteresis, symmetric), even lines even-order.
//!
//! Written here rather than taken from a crate: the Rust crates that estimate frequency responses
//! (H1/Welch on random excitation) neither use the periodicity nor give a noise level per line.
//! Pure math: no I/O.

use num_complex::Complex64;
use rustfft::FftPlanner;

/// One excited line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrfLine {
    pub frequency_hz: f64,
    /// G = Ȳ/Ū.
    pub response: Complex64,
    /// Standard deviation of G (of the mean over the periods), in G's units.
    pub std: f64,
    /// |Ȳ| there (the output's units, one DFT bin normalized by N).
    pub output_level: f64,
}

/// Output at a line that was not excited.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuietLine {
    pub frequency_hz: f64,
    /// |Ȳ| there, in the output's units (amplitude of one DFT bin, normalized by N).
    pub level: f64,
    /// Its noise standard deviation, the same units.
    pub noise: f64,
    pub odd: bool,
}

/// The estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Frf {
    pub lines: Vec<FrfLine>,
    /// Non-excited lines within the excited band.
    pub quiet: Vec<QuietLine>,
    pub periods: usize,
}

/// How much distortion the quiet lines show, in dB relative to the mean output level at the
/// excited lines.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distortion {
    pub odd_db: f64,
    pub even_db: f64,
    pub noise_db: f64,
}

/// Why there is no estimate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrfError {
    #[error("need at least 2 periods for a noise estimate, got {0}")]
    TooFewPeriods(usize),
    #[error("the record ends before the last period ({need} samples needed, {have} recorded)")]
    Short { need: usize, have: usize },
    #[error("no excited line")]
    NoLines,
}

/// Per-period spectra, their mean and the variance of the mean per bin.
struct Averaged {
    spectra: Vec<Vec<Complex64>>,
    mean: Vec<Complex64>,
    /// var(mean) = Σ|X_p − X̄|²/((P − 1)·P).
    variance_of_mean: Vec<f64>,
}

fn average(x: &[f64], start: usize, period: usize, periods: usize) -> Averaged {
    let fft = FftPlanner::<f64>::new().plan_fft_forward(period);
    let mut spectra = Vec::with_capacity(periods);
    for p in 0..periods {
        let mut buf: Vec<Complex64> =
            x[start + p * period..start + (p + 1) * period].iter().map(|&v| Complex64::new(v / period as f64, 0.0)).collect();
        fft.process(&mut buf);
        buf.truncate(period / 2 + 1);
        spectra.push(buf);
    }
    let bins = period / 2 + 1;
    let mean: Vec<Complex64> = (0..bins).map(|k| spectra.iter().map(|s| s[k]).sum::<Complex64>() / periods as f64).collect();
    let variance_of_mean =
        (0..bins).map(|k| spectra.iter().map(|s| (s[k] - mean[k]).norm_sqr()).sum::<f64>() / ((periods - 1) * periods) as f64).collect();
    Averaged { spectra, mean, variance_of_mean }
}

/// cov(Ȳ, Ū) at bin k: Σ (Y_p − Ȳ)(U_p − Ū)* / ((P − 1)·P).
fn covariance_of_means(y: &Averaged, u: &Averaged, k: usize) -> Complex64 {
    let p = y.spectra.len();
    y.spectra.iter().zip(&u.spectra).map(|(ys, us)| (ys[k] - y.mean[k]) * (us[k] - u.mean[k]).conj()).sum::<Complex64>()
        / ((p - 1) * p) as f64
}

/// Estimate from `periods` periods of `period_samples` starting at sample `start` of `input` and
/// `output`; `lines` are the excited bins.
pub fn estimate(
    input: &[f64],
    output: &[f64],
    sample_period_s: f64,
    start: usize,
    period_samples: usize,
    periods: usize,
    lines: &[usize],
) -> Result<Frf, FrfError> {
    if periods < 2 {
        return Err(FrfError::TooFewPeriods(periods));
    }
    let need = start + periods * period_samples;
    let have = input.len().min(output.len());
    if have < need {
        return Err(FrfError::Short { need, have });
    }
    let (Some(&first), Some(&last)) = (lines.first(), lines.last()) else { return Err(FrfError::NoLines) };
    let u = average(input, start, period_samples, periods);
    let y = average(output, start, period_samples, periods);
    let resolution_hz = 1.0 / (period_samples as f64 * sample_period_s);
    let frf_lines = lines
        .iter()
        .map(|&k| {
            let g = y.mean[k] / u.mean[k];
            // First-order propagation of both noises and their correlation: var(δG/G) =
            // σ²_Y/|Y|² + σ²_U/|U|² − 2·Re(cov(Y, U)/(Y·U*)). The input's noise is zero for a clean
            // DAC record in open loop; in closed loop the measurement noise reaches u through the
            // controller, correlated with y's.
            let cross = covariance_of_means(&y, &u, k) / (y.mean[k] * u.mean[k].conj());
            let rel = (y.variance_of_mean[k] / y.mean[k].norm_sqr().max(f64::MIN_POSITIVE) + u.variance_of_mean[k] / u.mean[k].norm_sqr()
                - 2.0 * cross.re)
                .max(0.0);
            FrfLine { frequency_hz: k as f64 * resolution_hz, response: g, std: g.norm() * rel.sqrt(), output_level: y.mean[k].norm() }
        })
        .collect();
    let quiet = (first..=last)
        .filter(|k| lines.binary_search(k).is_err())
        .map(|k| QuietLine {
            frequency_hz: k as f64 * resolution_hz,
            level: y.mean[k].norm(),
            noise: y.variance_of_mean[k].sqrt(),
            odd: k % 2 == 1,
        })
        .collect();
    Ok(Frf { lines: frf_lines, quiet, periods })
}

impl Frf {
    /// Distortion and noise levels in dB below the mean output at the excited lines.
    pub fn distortion(&self) -> Distortion {
        let excited = rms(self.lines.iter().map(|l| l.output_level));
        let db = |v: f64| 20.0 * (v / excited).log10();
        Distortion {
            odd_db: db(rms(self.quiet.iter().filter(|q| q.odd).map(|q| q.level))),
            even_db: db(rms(self.quiet.iter().filter(|q| !q.odd).map(|q| q.level))),
            noise_db: db(rms(self.quiet.iter().map(|q| q.noise))),
        }
    }
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_control::excitation::{Lines, Multisine, MultisineSpec, Spectrum};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    const T: f64 = 1e-4;

    fn multisine() -> Multisine {
        Multisine::design(&MultisineSpec {
            sample_period_s: T,
            period_samples: 1000,
            band_hz: [10.0, 2000.0],
            lines: Lines::RandomOdd { group: 4 },
            spectrum: Spectrum::Flat,
            peak_v: 1.0,
            limit_v: 10.0,
            phase_trials: 8,
            seed: 5,
        })
        .unwrap()
    }

    /// y[k] = a·y[k−1] + b·u[k−1] + c·u[k−2]: H(z) = (b·z⁻¹ + c·z⁻²)/(1 − a·z⁻¹).
    fn filter(u: &[f64]) -> Vec<f64> {
        let (a, b, c) = (0.9, 0.3, -0.1);
        let mut y = vec![0.0; u.len()];
        for k in 2..u.len() {
            y[k] = a * y[k - 1] + b * u[k - 1] + c * u[k - 2];
        }
        y
    }

    fn exact(f_hz: f64) -> Complex64 {
        let z1 = Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * f_hz * T);
        (0.3 * z1 - 0.1 * z1 * z1) / (1.0 - 0.9 * z1)
    }

    #[test]
    fn a_known_linear_filter_is_exact_without_noise() {
        let m = multisine();
        let u: Vec<f64> = (0..6000).map(|k| m.value(k)).collect();
        let y = filter(&u);
        // One transient period (0.9^1000 is far below 1e-40), five measured.
        let frf = estimate(&u, &y, T, 1000, 1000, 5, &m.lines).unwrap();
        assert_eq!(frf.lines.len(), m.lines.len());
        for l in &frf.lines {
            assert!((l.response - exact(l.frequency_hz)).norm() < 1e-9, "{l:?}");
            assert!(l.std < 1e-12, "no noise: {l:?}");
        }
        // A linear system puts nothing on the quiet lines.
        assert!(frf.quiet.iter().all(|q| q.level < 1e-12));
    }

    #[test]
    fn with_noise_the_error_is_within_its_own_uncertainty() {
        let m = multisine();
        let u: Vec<f64> = (0..21_000).map(|k| m.value(k)).collect();
        let mut y = filter(&u);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let normal = Normal::new(0.0, 0.02).unwrap();
        y.iter_mut().for_each(|v| *v += normal.sample(&mut rng));
        let frf = estimate(&u, &y, T, 1000, 1000, 20, &m.lines).unwrap();
        // Normalized errors |G − H|/σ: a complex Gaussian's is Rayleigh, mean √(π)/2 ≈ 0.89;
        // beyond 3.5σ fewer than 1 in 400 lines.
        let z: Vec<f64> = frf.lines.iter().map(|l| (l.response - exact(l.frequency_hz)).norm() / l.std).collect();
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        assert!((0.7..1.1).contains(&mean), "mean normalized error {mean}");
        assert!(z.iter().filter(|&&v| v > 3.5).count() <= 1, "{z:?}");
        // Quiet lines hold only noise: their level is of the size of their noise.
        let d = frf.distortion();
        assert!((d.odd_db - d.noise_db).abs() < 4.0 && (d.even_db - d.noise_db).abs() < 4.0, "{d:?}");
    }

    #[test]
    fn a_static_nonlinearity_shows_on_the_quiet_lines() {
        let m = multisine();
        let u: Vec<f64> = (0..6000).map(|k| m.value(k)).collect();
        // A cubic (odd-order) distortion: odd quiet lines fill up, even ones stay empty.
        let y: Vec<f64> = u.iter().map(|v| v + 0.3 * v * v * v).collect();
        let frf = estimate(&u, &y, T, 1000, 1000, 5, &m.lines).unwrap();
        let odd = rms(frf.quiet.iter().filter(|q| q.odd).map(|q| q.level));
        let even = rms(frf.quiet.iter().filter(|q| !q.odd).map(|q| q.level));
        assert!(odd > 1e-4 && even < 1e-12, "odd {odd:e}, even {even:e}");
    }

    #[test]
    fn too_few_periods_or_a_short_record_is_refused() {
        let m = multisine();
        let u: Vec<f64> = (0..3000).map(|k| m.value(k)).collect();
        assert_eq!(estimate(&u, &u, T, 0, 1000, 1, &m.lines).unwrap_err(), FrfError::TooFewPeriods(1));
        assert_eq!(estimate(&u, &u, T, 1000, 1000, 3, &m.lines).unwrap_err(), FrfError::Short { need: 4000, have: 3000 });
    }
}
