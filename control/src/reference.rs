//! Reference generator (DESIGN §4.1): x_d(t) = S(t/T_r)·Σ A_i sin(2π f_i t + φ_i) with the C³ fade-in
//! S(q) = 35q⁴ − 84q⁵ + 70q⁶ − 20q⁷ (q < 1; 1 after), and its first three time derivatives computed
//! analytically by the Leibniz rule.
//!
//! Fixed capacity ([`MAX_SINES`] components) so that evaluating it never allocates. It knows nothing
//! of ticks or clocks: callers pass the time in seconds.

use std::f64::consts::PI;

/// Most sine components one reference may have.
pub const MAX_SINES: usize = 16;

/// One sine component A·sin(2π f t + φ).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sine {
    pub amplitude: f64,
    pub frequency_hz: f64,
    pub phase_rad: f64,
}

/// A sum of sines with a smooth fade-in; units of the amplitude are the caller's (m for positions,
/// V for the twin's disturbance voltage).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    sines: [Sine; MAX_SINES],
    count: usize,
    fade_in_s: f64,
}

/// x and its first three time derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferenceDerivatives {
    pub x: f64,
    pub dx: f64,
    pub ddx: f64,
    pub dddx: f64,
}

/// A fixed time lead with its per-component rotations (cos ω·lead, sin ω·lead).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lead {
    lead_s: f64,
    rotations: [(f64, f64); MAX_SINES],
}

/// Why a reference cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    /// More components than [`MAX_SINES`].
    #[error("{0} sine components given, at most {MAX_SINES} are supported")]
    TooManySines(usize),
    /// The fade-in time is negative or not finite.
    #[error("fade-in time {0} s must be finite and >= 0")]
    BadFadeIn(f64),
}

/// S(q) and its derivatives with respect to q (DESIGN §4.1); 0 before q = 0, 1 after q = 1.
fn fade(q: f64) -> [f64; 4] {
    if q <= 0.0 {
        return [0.0; 4];
    }
    if q >= 1.0 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let q2 = q * q;
    let q3 = q2 * q;
    let q4 = q3 * q;
    [
        q4 * (35.0 - 84.0 * q + 70.0 * q2 - 20.0 * q3),
        q3 * (140.0 - 420.0 * q + 420.0 * q2 - 140.0 * q3),
        q2 * (420.0 - 1680.0 * q + 2100.0 * q2 - 840.0 * q3),
        q * (840.0 - 5040.0 * q + 8400.0 * q2 - 4200.0 * q3),
    ]
}

impl Reference {
    /// A reference from its components and fade-in time T_r (0 means no fade-in).
    pub fn new(sines: &[Sine], fade_in_s: f64) -> Result<Self, ReferenceError> {
        if sines.len() > MAX_SINES {
            return Err(ReferenceError::TooManySines(sines.len()));
        }
        if !(fade_in_s.is_finite() && fade_in_s >= 0.0) {
            return Err(ReferenceError::BadFadeIn(fade_in_s));
        }
        let mut stored = [Sine::default(); MAX_SINES];
        stored[..sines.len()].copy_from_slice(sines);
        Ok(Self { sines: stored, count: sines.len(), fade_in_s })
    }

    /// The zero reference.
    pub fn zero() -> Self {
        Self { sines: [Sine::default(); MAX_SINES], count: 0, fade_in_s: 0.0 }
    }

    pub fn sines(&self) -> &[Sine] {
        &self.sines[..self.count]
    }

    pub fn fade_in_s(&self) -> f64 {
        self.fade_in_s
    }

    /// The value only (cheaper than [`Reference::derivatives`]).
    pub fn value(&self, t_s: f64) -> f64 {
        let s = self.fade_factors(t_s)[0];
        if s == 0.0 {
            return 0.0;
        }
        let g: f64 = self.sines().iter().map(|c| c.amplitude * (2.0 * PI * c.frequency_hz * t_s + c.phase_rad).sin()).sum();
        s * g
    }

    fn fade_factors(&self, t_s: f64) -> [f64; 4] {
        if self.fade_in_s == 0.0 {
            return if t_s >= 0.0 { [1.0, 0.0, 0.0, 0.0] } else { [0.0; 4] };
        }
        let inv = 1.0 / self.fade_in_s;
        let d = fade(t_s * inv);
        [d[0], d[1] * inv, d[2] * inv * inv, d[3] * inv * inv * inv]
    }

    /// The value at `t_s` and the derivatives at `t_s + lead_s`, from one `sin_cos` per component
    /// (the value by the angle-difference identity, with cos/sin(ω·lead) from `lead`).
    pub fn value_and_lead_derivatives(&self, t_s: f64, lead: &Lead) -> (f64, ReferenceDerivatives) {
        let t_lead = t_s + lead.lead_s;
        let s = self.fade_factors(t_lead);
        let fade_now = self.fade_factors(t_s)[0];
        let mut g = [0.0; 4];
        let mut now = 0.0;
        for (c, &(cos_lead, sin_lead)) in self.sines().iter().zip(&lead.rotations) {
            let w = 2.0 * PI * c.frequency_hz;
            let (sin, cos) = (w * t_lead + c.phase_rad).sin_cos();
            let a = c.amplitude;
            now += a * (sin * cos_lead - cos * sin_lead);
            g[0] += a * sin;
            g[1] += a * w * cos;
            g[2] -= a * w * w * sin;
            g[3] -= a * w * w * w * cos;
        }
        (fade_now * now, Self::leibniz(s, g))
    }

    /// Precompute the rotations for [`Self::value_and_lead_derivatives`].
    pub fn lead(&self, lead_s: f64) -> Lead {
        let mut rotations = [(1.0, 0.0); MAX_SINES];
        for (r, c) in rotations.iter_mut().zip(self.sines()) {
            let (sin, cos) = (2.0 * PI * c.frequency_hz * lead_s).sin_cos();
            *r = (cos, sin);
        }
        Lead { lead_s, rotations }
    }

    fn leibniz(s: [f64; 4], g: [f64; 4]) -> ReferenceDerivatives {
        ReferenceDerivatives {
            x: s[0] * g[0],
            dx: s[1] * g[0] + s[0] * g[1],
            ddx: s[2] * g[0] + 2.0 * s[1] * g[1] + s[0] * g[2],
            dddx: s[3] * g[0] + 3.0 * s[2] * g[1] + 3.0 * s[1] * g[2] + s[0] * g[3],
        }
    }

    /// x_d and its first three time derivatives at `t_s` (Leibniz rule on S·g).
    pub fn derivatives(&self, t_s: f64) -> ReferenceDerivatives {
        let s = self.fade_factors(t_s);
        let mut g = [0.0; 4];
        for c in self.sines() {
            let w = 2.0 * PI * c.frequency_hz;
            let (sin, cos) = (w * t_s + c.phase_rad).sin_cos();
            let a = c.amplitude;
            g[0] += a * sin;
            g[1] += a * w * cos;
            g[2] -= a * w * w * sin;
            g[3] -= a * w * w * w * cos;
        }
        Self::leibniz(s, g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn nonperiodic() -> Reference {
        Reference::new(
            &[
                Sine { amplitude: 0.8e-6, frequency_hz: 5.0, phase_rad: 0.0 },
                Sine { amplitude: 0.6e-6, frequency_hz: 23.0, phase_rad: 0.7 },
                Sine { amplitude: 0.5e-6, frequency_hz: 47.0, phase_rad: 1.9 },
                Sine { amplitude: 0.5e-6, frequency_hz: 89.0, phase_rad: 2.6 },
            ],
            0.2,
        )
        .unwrap()
    }

    #[test]
    fn fade_is_c3_at_both_ends() {
        for d in fade(1e-9) {
            assert!(d.abs() < 1e-6);
        }
        let end = fade(1.0 - 1e-9);
        assert!((end[0] - 1.0).abs() < 1e-12);
        for d in &end[1..] {
            assert!(d.abs() < 1e-4, "{end:?}");
        }
    }

    #[test]
    fn value_matches_derivatives() {
        let r = nonperiodic();
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            assert_eq!(r.value(t), r.derivatives(t).x);
        }
    }

    #[test]
    fn lead_evaluation_matches_two_evaluations() {
        let r = nonperiodic();
        let lead = r.lead(0.5e-4);
        for k in 0..15_000 {
            let t = k as f64 * 1e-4;
            let (now, ahead) = r.value_and_lead_derivatives(t, &lead);
            // sin of phases up to ~840 rad carries ~1e-13 absolute error either way.
            assert!((now - r.value(t)).abs() <= 1e-12 * 2.5e-6, "k {k}: {now} vs {}", r.value(t));
            let exact = r.derivatives(t + 0.5e-4);
            assert!((ahead.x - exact.x).abs() <= 1e-21 && (ahead.dddx - exact.dddx).abs() <= 1e-12 * exact.dddx.abs().max(1.0));
        }
    }

    proptest! {
        /// Each analytic derivative equals the central finite difference of the one below it.
        #[test]
        fn derivatives_match_finite_differences(t in 0.0f64..1.5) {
            let r = nonperiodic();
            let h = 1e-6;
            let p = r.derivatives(t + h);
            let m = r.derivatives(t - h);
            let d = r.derivatives(t);
            let scales = [1e-6 * 2.0 * PI * 89.0, 1e-6 * (2.0 * PI * 89.0f64).powi(2), 1e-6 * (2.0 * PI * 89.0f64).powi(3)];
            prop_assert!(((p.x - m.x) / (2.0 * h) - d.dx).abs() < 1e-5 * scales[0]);
            prop_assert!(((p.dx - m.dx) / (2.0 * h) - d.ddx).abs() < 1e-5 * scales[1]);
            prop_assert!(((p.ddx - m.ddx) / (2.0 * h) - d.dddx).abs() < 1e-5 * scales[2]);
        }
    }

    #[test]
    fn rejects_too_many_sines_and_bad_fade() {
        let many = [Sine::default(); MAX_SINES + 1];
        assert_eq!(Reference::new(&many, 0.1), Err(ReferenceError::TooManySines(MAX_SINES + 1)));
        assert_eq!(Reference::new(&[], -1.0), Err(ReferenceError::BadFadeIn(-1.0)));
    }
}
