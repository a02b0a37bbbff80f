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

    #[inline]
    fn fade_factors(&self, t_s: f64) -> [f64; 4] {
        if self.fade_in_s == 0.0 {
            return if t_s >= 0.0 { [1.0, 0.0, 0.0, 0.0] } else { [0.0; 4] };
        }
        if t_s >= self.fade_in_s {
            return [1.0, 0.0, 0.0, 0.0];
        }
        let inv = 1.0 / self.fade_in_s;
        let d = fade(t_s * inv);
        [d[0], d[1] * inv, d[2] * inv * inv, d[3] * inv * inv * inv]
    }

    /// The value at `t_s` and the derivatives at `t_s + lead_s`, from one `sin_cos` per component
    /// (the value by the angle-difference identity, with cos/sin(ω·lead) from `lead`).
    pub fn value_and_lead_derivatives(&self, t_s: f64, lead: &Lead) -> (f64, ReferenceDerivatives) {
        let t_lead = t_s + lead.lead_s;
        let mut phases = [(0.0, 0.0); MAX_SINES];
        for (p, c) in phases.iter_mut().zip(self.sines()) {
            *p = (2.0 * PI * c.frequency_hz * t_lead + c.phase_rad).sin_cos();
        }
        self.value_and_lead_derivatives_from(t_s, lead, &phases)
    }

    /// [`Self::value_and_lead_derivatives`] with (sin, cos) of every component's phase at
    /// `t_s + lead_s` already known (from [`TickPhases`]).
    #[inline]
    pub fn value_and_lead_derivatives_from(&self, t_s: f64, lead: &Lead, phases: &[(f64, f64); MAX_SINES]) -> (f64, ReferenceDerivatives) {
        let t_lead = t_s + lead.lead_s;
        let s = self.fade_factors(t_lead);
        let fade_now = self.fade_factors(t_s)[0];
        let mut g = [0.0; 4];
        let mut now = 0.0;
        for ((c, &(cos_lead, sin_lead)), &(sin, cos)) in self.sines().iter().zip(&lead.rotations).zip(phases) {
            let w = 2.0 * PI * c.frequency_hz;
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

/// (sin, cos) of every component's phase ω·(k·T + lead) + φ for consecutive ticks k, advanced by
/// one exact rotation by ω·T per tick instead of a `sin_cos` per component, and re-anchored with
/// `sin_cos` every [`TickPhases::RESYNC`] ticks and on any tick that does not follow the last one
/// (so rounding drift stays below ~1e-14 and any tick can be asked for).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickPhases {
    period_s: f64,
    lead_s: f64,
    /// (cos ω·T, sin ω·T).
    step: [(f64, f64); MAX_SINES],
    phases: [(f64, f64); MAX_SINES],
    next_tick: Option<u64>,
}

impl TickPhases {
    /// Ticks between exact re-anchorings.
    pub const RESYNC: u64 = 256;

    pub fn new(reference: &Reference, period_s: f64, lead_s: f64) -> Self {
        let mut step = [(1.0, 0.0); MAX_SINES];
        for (r, c) in step.iter_mut().zip(reference.sines()) {
            let (sin, cos) = (2.0 * PI * c.frequency_hz * period_s).sin_cos();
            *r = (cos, sin);
        }
        Self { period_s, lead_s, step, phases: [(0.0, 1.0); MAX_SINES], next_tick: None }
    }

    /// Forget the last tick (the next call re-anchors).
    pub fn reset(&mut self) {
        self.next_tick = None;
    }

    /// The phases at tick `tick`.
    #[inline]
    pub fn at(&mut self, reference: &Reference, tick: u64) -> &[(f64, f64); MAX_SINES] {
        let n = reference.sines().len();
        if self.next_tick == Some(tick) && !tick.is_multiple_of(Self::RESYNC) {
            for (p, &(cos_d, sin_d)) in self.phases[..n].iter_mut().zip(&self.step) {
                let (sin, cos) = *p;
                *p = (sin.mul_add(cos_d, cos * sin_d), cos.mul_add(cos_d, -(sin * sin_d)));
            }
        } else {
            let t = tick as f64 * self.period_s + self.lead_s;
            for (p, c) in self.phases[..n].iter_mut().zip(reference.sines()) {
                *p = (2.0 * PI * c.frequency_hz * t + c.phase_rad).sin_cos();
            }
        }
        self.next_tick = tick.checked_add(1);
        &self.phases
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
    fn tick_phases_track_direct_evaluation() {
        let r = nonperiodic();
        let (period, lead) = (1e-4, 0.5e-4);
        let mut phases = TickPhases::new(&r, period, lead);
        let mut worst: f64 = 0.0;
        // Consecutive ticks (rotation), a jump (re-anchor) and consecutive ticks again.
        for tick in (0..40_000u64).chain(123_456..130_000) {
            let got = *phases.at(&r, tick);
            let t = tick as f64 * period + lead;
            for (c, &(sin, cos)) in r.sines().iter().zip(&got) {
                let (s2, c2) = (2.0 * PI * c.frequency_hz * t + c.phase_rad).sin_cos();
                worst = worst.max((sin - s2).abs()).max((cos - c2).abs());
            }
        }
        // At t = 13 s the 89 Hz phase is ~7300 rad: the direct argument ω·t + φ itself carries
        // ~7300·ε ≈ 1.6e-12 of rounding, so that is the scale of agreement.
        assert!(worst < 5e-12, "worst phase error {worst}");
        let (t_s, lead_r) = (0.3, r.lead(lead));
        let a = r.value_and_lead_derivatives(t_s, &lead_r);
        let b = r.value_and_lead_derivatives_from(t_s, &lead_r, phases.at(&r, 3000));
        assert!((a.0 - b.0).abs() < 1e-18 && (a.1.dddx - b.1.dddx).abs() < 1e-9 * a.1.dddx.abs().max(1.0));
    }

    #[test]
    fn rejects_too_many_sines_and_bad_fade() {
        let many = [Sine::default(); MAX_SINES + 1];
        assert_eq!(Reference::new(&many, 0.1), Err(ReferenceError::TooManySines(MAX_SINES + 1)));
        assert_eq!(Reference::new(&[], -1.0), Err(ReferenceError::BadFadeIn(-1.0)));
    }
}
