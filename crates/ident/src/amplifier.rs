//! The amplifier G_p = K1/(1 + τs) from the command and the measured current (DESIGN §10), with the
//! transport delay that comes with it.
//!
//! Exact discretization of a first-order lag fed by a zero-order hold whose new value arrives δ
//! after the sample: I[k+1] = a·I[k] + b0·u[k] + b1·u[k−1] with a = e^(−T/τ),
//! b0 = K1·(1 − e^(−(T−δ)/τ)), b1 = K1·(e^(−(T−δ)/τ) − a). Linear least squares (nalgebra's SVD)
//! gives (a, b0, b1); K1, τ and δ follow, with 95 % intervals from the least-squares covariance by
//! the delta method. Equation error: unbiased for a clean current monitor; a noisy one biases τ
//! low (then fit more data or filter it first). Pure math, no I/O.

use crate::Estimate;
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// The fitted amplifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AmplifierFit {
    pub gain_a_per_v: Estimate,
    pub time_constant_s: Estimate,
    /// δ, how long after t_k the new command reaches the amplifier, s.
    pub delay_s: Estimate,
    /// rms of I[k+1] − (a·I[k] + b0·u[k] + b1·u[k−1]) over the fitted samples, A.
    pub residual_rms_a: f64,
    pub samples: usize,
}

/// Why the amplifier could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AmplifierError {
    #[error("too few samples to fit the amplifier ({0}, need at least 10)")]
    TooFew(usize),
    #[error("the command does not excite the amplifier (the regression is singular)")]
    Singular,
    #[error("the fitted amplifier is not a stable first-order lag (pole {pole}): is the current channel right?")]
    NotALag { pole: f64 },
}

/// (τ, K1, δ) from (a, b0, b1).
fn physical(theta: &Vector3<f64>, period_s: f64) -> Vector3<f64> {
    let (a, b0, b1) = (theta[0], theta[1], theta[2]);
    let tau = -period_s / a.ln();
    let k1 = (b0 + b1) / (1.0 - a);
    let delay = period_s + tau * (1.0 - b0 / k1).ln();
    Vector3::new(tau, k1, delay)
}

/// Fit on the samples in `ranges` (each range a stretch of consecutive samples).
pub fn fit_amplifier(
    command_v: &[f64],
    current_a: &[f64],
    period_s: f64,
    ranges: &[std::ops::Range<usize>],
) -> Result<AmplifierFit, AmplifierError> {
    // k − 1, k and k + 1 all inside the range.
    let rows: Vec<usize> = ranges.iter().flat_map(|r| (r.start + 1)..r.end.min(current_a.len()).saturating_sub(1)).collect();
    if rows.len() < 10 {
        return Err(AmplifierError::TooFew(rows.len()));
    }
    let x = DMatrix::from_fn(rows.len(), 3, |i, j| {
        let k = rows[i];
        [current_a[k], command_v[k], command_v[k - 1]][j]
    });
    let y = DVector::from_iterator(rows.len(), rows.iter().map(|&k| current_a[k + 1]));
    let svd = x.clone().svd(true, true);
    let smallest = svd.singular_values.min();
    if smallest.is_nan() || smallest <= 1e-12 * svd.singular_values.max() {
        return Err(AmplifierError::Singular);
    }
    let theta = svd.solve(&y, 1e-14).map_err(|_| AmplifierError::Singular)?;
    let theta = Vector3::new(theta[0], theta[1], theta[2]);
    if !(theta[0] > 0.0 && theta[0] < 1.0) {
        return Err(AmplifierError::NotALag { pole: theta[0] });
    }
    let residual = &y - &x * DVector::from_column_slice(theta.as_slice());
    let dof = (rows.len() - 3) as f64;
    let sigma2 = residual.norm_squared() / dof;
    let xtx = x.transpose() * &x;
    let cov_theta: Matrix3<f64> = Matrix3::from_iterator(xtx.try_inverse().ok_or(AmplifierError::Singular)?.iter().copied()) * sigma2;
    // Delta method: the Jacobian of (τ, K1, δ) by central differences.
    let p = physical(&theta, period_s);
    let mut jac = Matrix3::zeros();
    for j in 0..3 {
        let step = 1e-7 * theta[j].abs().max(1e-9);
        let mut hi = theta;
        let mut lo = theta;
        hi[j] += step;
        lo[j] -= step;
        let d = (physical(&hi, period_s) - physical(&lo, period_s)) / (2.0 * step);
        jac.set_column(j, &d);
    }
    let cov = jac * cov_theta * jac.transpose();
    let est = |i: usize| Estimate::new(p[i], cov[(i, i)]);
    Ok(AmplifierFit {
        time_constant_s: est(0),
        gain_a_per_v: est(1),
        delay_s: est(2),
        residual_rms_a: (residual.norm_squared() / rows.len() as f64).sqrt(),
        samples: rows.len(),
    })
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)] // one stretch of samples, as the API takes several
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// I(t_k) of an exact first-order lag with a delayed zero-order hold, integrated analytically.
    fn simulate(k1: f64, tau: f64, delay: f64, t: f64, u: &[f64]) -> Vec<f64> {
        let mut i = 0.0;
        let mut prev = 0.0;
        let mut out = Vec::with_capacity(u.len());
        for &v in u {
            out.push(i);
            let step = |i: f64, target: f64, dt: f64| target + (i - target) * (-dt / tau).exp();
            i = step(step(i, k1 * prev, delay), k1 * v, t - delay);
            prev = v;
        }
        out
    }

    #[test]
    fn recovers_gain_time_constant_and_delay_exactly_from_clean_data() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let u: Vec<f64> = (0..5000).map(|_| rng.random_range(-5.0..5.0)).collect();
        let i = simulate(0.198, 1.56e-3, 20e-6, 1e-4, &u);
        let fit = fit_amplifier(&u, &i, 1e-4, &[0..u.len()]).unwrap();
        assert!((fit.gain_a_per_v.value / 0.198 - 1.0).abs() < 1e-9, "{fit:?}");
        assert!((fit.time_constant_s.value / 1.56e-3 - 1.0).abs() < 1e-9, "{fit:?}");
        assert!((fit.delay_s.value - 20e-6).abs() < 1e-12, "{fit:?}");
    }

    #[test]
    fn with_noise_the_truth_lies_within_the_interval() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let u: Vec<f64> = (0..20000).map(|_| rng.random_range(-5.0..5.0)).collect();
        let mut i = simulate(0.2, 1.5e-3, 0.0, 1e-4, &u);
        // Noise in the equation (a disturbance current), where least squares is unbiased.
        let normal = rand_distr::Normal::new(0.0, 1e-4).unwrap();
        let mut noisy = vec![0.0; i.len()];
        for k in 1..i.len() {
            let a = (-1e-4f64 / 1.5e-3).exp();
            let e: f64 = rand_distr::Distribution::sample(&normal, &mut rng);
            noisy[k] = a * noisy[k - 1] + e;
        }
        i.iter_mut().zip(&noisy).for_each(|(i, n)| *i += n);
        let fit = fit_amplifier(&u, &i, 1e-4, &[0..u.len()]).unwrap();
        for (e, truth) in [(fit.gain_a_per_v, 0.2), (fit.time_constant_s, 1.5e-3)] {
            assert!((e.value - truth).abs() < 3.0 * e.half_width_95 / 1.96 + 1e-15, "{e:?} vs {truth}");
            assert!(e.half_width_95 > 0.0 && e.half_width_95 < 0.05 * truth, "{e:?}");
        }
    }

    #[test]
    fn a_constant_command_is_refused() {
        let u = vec![1.0; 100];
        let i = simulate(0.2, 1.5e-3, 0.0, 1e-4, &u);
        assert!(fit_amplifier(&u, &i, 1e-4, &[0..100]).is_err());
        assert_eq!(fit_amplifier(&u, &i, 1e-4, &[0..5]).unwrap_err(), AmplifierError::TooFew(3));
        assert_eq!(fit_amplifier(&u, &i, 1e-4, &[10..16]).unwrap_err(), AmplifierError::TooFew(4));
    }
}
