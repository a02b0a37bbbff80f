//! Tustin (bilinear, no prewarp) discretization of rational transfer functions by direct polynomial
//! substitution s = (2/T)(z−1)/(z+1) (DESIGN §4), and frequency responses of both forms.
//!
//! Coefficients are always computed from the continuous polynomials; nothing here is a table.
//! This module must never go through a state-space solver: that route was ill-conditioned for the
//! 4th-order Q filter.

use num_complex::Complex64;

/// Highest filter order this crate discretizes (the 4th-order Q filter).
pub const MAX_ORDER: usize = 4;

/// Why a transfer function could not be discretized.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TustinError {
    /// The denominator is empty or its leading coefficient is zero.
    #[error("the denominator polynomial is empty or has a zero leading coefficient")]
    DegenerateDenominator,
    /// The numerator degree exceeds the denominator degree (improper transfer function).
    #[error("improper transfer function: numerator degree {num} exceeds denominator degree {den}")]
    Improper { num: usize, den: usize },
    /// The order exceeds [`MAX_ORDER`].
    #[error("order {0} exceeds the supported maximum of {MAX_ORDER}")]
    TooHighOrder(usize),
    /// The sample period is not a positive finite number.
    #[error("sample period {0} s is not positive and finite")]
    BadPeriod(f64),
    /// D(2/T) = 0: a continuous pole at s = 2/T, which Tustin maps to z = ∞.
    #[error("the denominator has a root at s = 2/T, which Tustin maps to infinity")]
    PoleAtNyquist,
}

/// A continuous transfer function N(s)/D(s), coefficients in ascending powers of s.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousTf {
    /// Numerator, `num[i]` multiplies s^i.
    pub num: Vec<f64>,
    /// Denominator, `den[i]` multiplies s^i.
    pub den: Vec<f64>,
}

/// A discrete transfer function B(z⁻¹)/A(z⁻¹) of order ≤ [`MAX_ORDER`], coefficients in powers of
/// z⁻¹, normalized so that `a[0] == 1`. Unused trailing coefficients are zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteTf {
    pub b: [f64; MAX_ORDER + 1],
    pub a: [f64; MAX_ORDER + 1],
    pub order: usize,
}

fn degree(p: &[f64]) -> Option<usize> {
    p.iter().rposition(|&c| c != 0.0)
}

/// Coefficients (in z⁻¹) of (1 − z⁻¹)^i (1 + z⁻¹)^(m−i).
fn bilinear_basis(i: usize, m: usize) -> [f64; MAX_ORDER + 1] {
    let mut p = [0.0; MAX_ORDER + 1];
    p[0] = 1.0;
    for factor in 0..m {
        let sign = if factor < i { -1.0 } else { 1.0 };
        for j in (1..=factor + 1).rev() {
            p[j] += sign * p[j - 1];
        }
    }
    p
}

impl ContinuousTf {
    pub fn new(num: &[f64], den: &[f64]) -> Self {
        Self { num: num.to_vec(), den: den.to_vec() }
    }

    /// H(jω) at angular frequency ω in rad/s.
    pub fn response(&self, omega_rad_s: f64) -> Complex64 {
        let s = Complex64::new(0.0, omega_rad_s);
        eval_poly(&self.num, s) / eval_poly(&self.den, s)
    }

    /// Discretize with Tustin at sample period `period_s`.
    pub fn tustin(&self, period_s: f64) -> Result<DiscreteTf, TustinError> {
        tustin_shared(&[&self.num], &self.den, period_s).map(|(nums, a, order)| DiscreteTf { b: nums[0], a, order })
    }
}

fn eval_poly(p: &[f64], s: Complex64) -> Complex64 {
    p.iter().rev().fold(Complex64::new(0.0, 0.0), |acc, &c| acc * s + c)
}

/// Discretize several numerators over one shared denominator (the DOB's two-input filters).
/// Returns the numerators, the denominator (a[0] = 1) and the order (the denominator degree).
#[allow(clippy::type_complexity)]
pub fn tustin_shared<const K: usize>(
    nums: &[&[f64]; K],
    den: &[f64],
    period_s: f64,
) -> Result<([[f64; MAX_ORDER + 1]; K], [f64; MAX_ORDER + 1], usize), TustinError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(TustinError::BadPeriod(period_s));
    }
    let m = degree(den).ok_or(TustinError::DegenerateDenominator)?;
    if m > MAX_ORDER {
        return Err(TustinError::TooHighOrder(m));
    }
    for num in nums {
        if let Some(d) = degree(num)
            && d > m
        {
            return Err(TustinError::Improper { num: d, den: m });
        }
    }
    let c = 2.0 / period_s;
    let substitute = |p: &[f64]| {
        let mut out = [0.0; MAX_ORDER + 1];
        for (i, &coef) in p.iter().enumerate().take(m + 1) {
            if coef == 0.0 {
                continue;
            }
            let scale = coef * c.powi(i as i32);
            let basis = bilinear_basis(i, m);
            for (o, b) in out.iter_mut().zip(basis) {
                *o += scale * b;
            }
        }
        out
    };
    let a_raw = substitute(den);
    let a0 = a_raw[0];
    if a0 == 0.0 || !a0.is_finite() {
        return Err(TustinError::PoleAtNyquist);
    }
    let a = a_raw.map(|v| v / a0);
    let mut out = [[0.0; MAX_ORDER + 1]; K];
    for (o, num) in out.iter_mut().zip(nums) {
        *o = substitute(num).map(|v| v / a0);
    }
    Ok((out, a, m))
}

impl DiscreteTf {
    /// H(e^{jωT}) at angular frequency ω in rad/s.
    pub fn response(&self, omega_rad_s: f64, period_s: f64) -> Complex64 {
        discrete_response(&self.b, &self.a, omega_rad_s, period_s)
    }

    /// DC gain B(1)/A(1).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / self.a.iter().sum::<f64>()
    }
}

/// B(z⁻¹)/A(z⁻¹) at z = e^{jωT}.
pub fn discrete_response(b: &[f64], a: &[f64], omega_rad_s: f64, period_s: f64) -> Complex64 {
    let z_inv = Complex64::from_polar(1.0, -omega_rad_s * period_s);
    let eval = |p: &[f64]| p.iter().rev().fold(Complex64::new(0.0, 0.0), |acc, &c| acc * z_inv + c);
    eval(b) / eval(a)
}

/// The continuous frequency that Tustin maps ω onto: (2/T)·tan(ωT/2). H_d(e^{jωT}) equals
/// H_c(j·warped(ω)) exactly, which is how the tests check a discretization independently of warping.
pub fn warped_rad_s(omega_rad_s: f64, period_s: f64) -> f64 {
    2.0 / period_s * (omega_rad_s * period_s / 2.0).tan()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn basis_is_binomial() {
        assert_eq!(bilinear_basis(0, 2), [1.0, 2.0, 1.0, 0.0, 0.0]);
        assert_eq!(bilinear_basis(1, 2), [1.0, 0.0, -1.0, 0.0, 0.0]);
        assert_eq!(bilinear_basis(2, 2), [1.0, -2.0, 1.0, 0.0, 0.0]);
        assert_eq!(bilinear_basis(2, 4), [1.0, 0.0, -2.0, 0.0, 1.0]);
    }

    #[test]
    fn first_order_lowpass_matches_hand_derivation() {
        // 1/(1 + τs): b = [1, 1]/(1 + 2τ/T), a = [1, (1 − 2τ/T)/(1 + 2τ/T)].
        let (tau, t) = (1.5e-3, 1e-4);
        let d = ContinuousTf::new(&[1.0], &[1.0, tau]).tustin(t).unwrap();
        let k = 2.0 * tau / t;
        assert!((d.b[0] - 1.0 / (1.0 + k)).abs() < 1e-15);
        assert!((d.b[1] - 1.0 / (1.0 + k)).abs() < 1e-15);
        assert!((d.a[1] - (1.0 - k) / (1.0 + k)).abs() < 1e-15);
        assert_eq!(d.order, 1);
        assert!((d.dc_gain() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn discrete_equals_continuous_at_warped_frequency() {
        let t = 1e-4;
        let tf = ContinuousTf::new(&[3.0, 0.2, 1e-4], &[9.57e4, 866.0, 1.0]);
        let d = tf.tustin(t).unwrap();
        for f in [1.0, 10.0, 100.0, 1000.0, 4000.0] {
            let w = 2.0 * PI * f;
            let hd = d.response(w, t);
            let hc = tf.response(warped_rad_s(w, t));
            assert!(((hd - hc).norm() / hc.norm()) < 1e-10, "f = {f}: {hd} vs {hc}");
        }
    }

    #[test]
    fn rejects_bad_input() {
        assert_eq!(ContinuousTf::new(&[1.0, 1.0, 1.0], &[1.0, 1.0]).tustin(1e-4), Err(TustinError::Improper { num: 2, den: 1 }));
        assert_eq!(ContinuousTf::new(&[1.0], &[0.0]).tustin(1e-4), Err(TustinError::DegenerateDenominator));
        assert_eq!(ContinuousTf::new(&[1.0], &[1.0, 1.0]).tustin(0.0), Err(TustinError::BadPeriod(0.0)));
        assert_eq!(ContinuousTf::new(&[1.0], &[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]).tustin(1e-4), Err(TustinError::TooHighOrder(5)));
    }
}
