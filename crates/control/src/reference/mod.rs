//! Reference generator: x_d(t) = S(t/T_r)·g(t) with the C³ fade-in S(q) = 35q⁴ − 84q⁵ + 70q⁶ − 20q⁷
//! (DESIGN §4.1; 1 after q = 1) for every kind of g, and its first three time derivatives by the
//! Leibniz rule (the half-sample preview needs them).
//!
//! The kinds: `sines` (DESIGN §4.1, components may have envelopes), `triangle` (raster scans),
//! `moves` (point-to-point with dwells), `samples` (a recorded or computed trajectory, the
//! configuration's `file`) and `combination` (a weighted sum of references: the decoupled
//! reference r = Ĉ⁻¹·x_d of a stage with several axes, DESIGN §12). Every kind is built once, may allocate then, and never allocates when
//! evaluated. It knows nothing of files, ticks or clocks (except [`ReferenceCursor`], which is
//! told the ticks): callers pass the time in seconds.

pub mod combination;
pub mod moves;
pub mod samples;
pub mod sines;
pub mod smooth;
pub mod triangle;

pub use combination::Combination;
pub use moves::{Move, MoveLimits, Moves, MovesError, Segment};
pub use samples::{Samples, SamplesError};
pub use sines::{Envelope, Lead, MAX_SINES, Sine, Sines, SinesError, TickPhases};
pub use triangle::{Triangle, TriangleError};

/// x and its first three time derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReferenceDerivatives {
    pub x: f64,
    pub dx: f64,
    pub ddx: f64,
    pub dddx: f64,
}

/// What g(t) is.
// Sines are fixed-capacity on purpose (evaluated in place, never allocated, golden traces
// bit-for-bit); a shape is built once per law, so the other variants' spare bytes cost nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Sines(Sines),
    Triangle(Triangle),
    Moves(Moves),
    Samples(Samples),
    /// Σ w_i·x_i: each part keeps its own fade-in ([`Reference::combination`]).
    Combination(Combination),
}

impl Shape {
    /// The configuration's name of this kind.
    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Sines(_) => "sines",
            Shape::Triangle(_) => "triangle",
            Shape::Moves(_) => "moves",
            Shape::Samples(_) => "file",
            Shape::Combination(_) => "combination",
        }
    }
}

/// A reference: a shape with a smooth fade-in; units of the shape are the caller's (m).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    shape: Shape,
    fade_in_s: f64,
}

/// Why a reference cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error(transparent)]
    Sines(#[from] SinesError),
    /// The fade-in time is negative or not finite.
    #[error("fade-in time {0} s must be finite and >= 0")]
    BadFadeIn(f64),
    /// A combination's weight is NaN or infinite.
    #[error("combination part {index}: weight {weight} must be finite")]
    BadWeight { index: usize, weight: f64 },
}

/// Per-tick evaluation state of a reference for one sample period and lead: for `sines` the
/// phases advanced by rotation ([`TickPhases`]); the other kinds need none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceCursor {
    period_s: f64,
    lead: Lead,
    phases: TickPhases,
}

impl ReferenceCursor {
    /// Forget the last tick.
    pub fn reset(&mut self) {
        self.phases.reset();
    }
}

impl Reference {
    /// A sum of sines with fade-in T_r (0: none).
    pub fn sines(sines: &[Sine], fade_in_s: f64) -> Result<Self, ReferenceError> {
        Self::new(Shape::Sines(Sines::new(sines)?), fade_in_s)
    }

    /// Any shape with fade-in T_r (0: none).
    pub fn new(shape: Shape, fade_in_s: f64) -> Result<Self, ReferenceError> {
        if !(fade_in_s.is_finite() && fade_in_s >= 0.0) {
            return Err(ReferenceError::BadFadeIn(fade_in_s));
        }
        Ok(Self { shape, fade_in_s })
    }

    /// Σ w_i·x_i (`parts` = (w_i, x_i)), its derivatives the weighted sums of the parts'; each
    /// part fades in as it does alone. Parts of weight 0 are left out; what is left of a single
    /// part of weight 1 is that part itself (so r = Ĉ⁻¹·x_d with Ĉ = I is x_d, evaluated exactly
    /// as before), and of nothing the zero reference.
    pub fn combination(parts: &[(f64, Reference)]) -> Result<Self, ReferenceError> {
        if let Some((index, &(weight, _))) = parts.iter().enumerate().find(|(_, (w, _))| !w.is_finite()) {
            return Err(ReferenceError::BadWeight { index, weight });
        }
        let kept: Vec<(f64, Reference)> = parts.iter().filter(|(w, _)| *w != 0.0).cloned().collect();
        Ok(match kept.as_slice() {
            [] => Self::zero(),
            [(w, r)] if *w == 1.0 => r.clone(),
            _ => Self { shape: Shape::Combination(Combination::new(kept)), fade_in_s: 0.0 },
        })
    }

    /// The zero reference.
    pub fn zero() -> Self {
        Self { shape: Shape::Sines(Sines::zero()), fade_in_s: 0.0 }
    }

    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// The components when this is a sum of sines.
    pub fn as_sines(&self) -> Option<&Sines> {
        match &self.shape {
            Shape::Sines(s) => Some(s),
            _ => None,
        }
    }

    /// The fade-in time, s: for a combination the longest of its own and its parts'.
    pub fn fade_in_s(&self) -> f64 {
        match &self.shape {
            Shape::Combination(c) => self.fade_in_s.max(c.fade_in_s()),
            _ => self.fade_in_s,
        }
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
        let d = smooth::step(t_s * inv);
        [d[0], d[1] * inv, d[2] * inv * inv, d[3] * inv * inv * inv]
    }

    /// g and its derivatives at `t_s`.
    #[inline]
    fn shape_derivatives(&self, t_s: f64) -> [f64; 4] {
        match &self.shape {
            Shape::Sines(s) => s.derivatives(t_s),
            Shape::Triangle(t) => t.derivatives(t_s),
            Shape::Moves(m) => m.derivatives(t_s),
            Shape::Samples(s) => s.derivatives(t_s),
            Shape::Combination(c) => c.derivatives(t_s),
        }
    }

    /// The value only (cheaper than [`Reference::derivatives`] for sines).
    #[inline]
    pub fn value(&self, t_s: f64) -> f64 {
        let s = self.fade_factors(t_s)[0];
        if s == 0.0 {
            return 0.0;
        }
        let g = match &self.shape {
            Shape::Sines(sines) => sines.value(t_s),
            Shape::Combination(c) => c.value(t_s),
            _ => self.shape_derivatives(t_s)[0],
        };
        s * g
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
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> ReferenceDerivatives {
        Self::leibniz(self.fade_factors(t_s), self.shape_derivatives(t_s))
    }

    /// The evaluation state for ticks of `period_s` with the derivatives led by `lead_s`.
    pub fn cursor(&self, period_s: f64, lead_s: f64) -> ReferenceCursor {
        let sines = self.as_sines().copied().unwrap_or_default();
        ReferenceCursor { period_s, lead: sines.lead(lead_s), phases: TickPhases::new(&sines, period_s, lead_s) }
    }

    /// x_d at tick `tick` (t = tick·T) and its derivatives at t + lead, advancing `cursor` (sines:
    /// one rotation per component instead of a `sin_cos`).
    #[inline]
    pub fn at_tick(&self, tick: u64, cursor: &mut ReferenceCursor) -> (f64, ReferenceDerivatives) {
        let t_s = tick as f64 * cursor.period_s;
        match &self.shape {
            Shape::Sines(sines) => {
                let phases = cursor.phases.at(sines, tick);
                self.value_and_lead_derivatives_from(sines, t_s, &cursor.lead, phases)
            }
            _ => (self.value(t_s), self.derivatives(t_s + cursor.lead.lead_s)),
        }
    }

    /// The value at `t_s` and the derivatives at `t_s + lead_s`, from one `sin_cos` per component.
    pub fn value_and_lead_derivatives(&self, t_s: f64, lead_s: f64) -> (f64, ReferenceDerivatives) {
        match &self.shape {
            Shape::Sines(sines) => {
                let lead = sines.lead(lead_s);
                let mut phases = [(0.0, 0.0); MAX_SINES];
                for (p, c) in phases.iter_mut().zip(sines.sines()) {
                    *p = (2.0 * std::f64::consts::PI * c.frequency_hz * (t_s + lead_s) + c.phase_rad).sin_cos();
                }
                self.value_and_lead_derivatives_from(sines, t_s, &lead, &phases)
            }
            _ => (self.value(t_s), self.derivatives(t_s + lead_s)),
        }
    }

    #[inline]
    fn value_and_lead_derivatives_from(
        &self,
        sines: &Sines,
        t_s: f64,
        lead: &Lead,
        phases: &[(f64, f64); MAX_SINES],
    ) -> (f64, ReferenceDerivatives) {
        let t_lead = t_s + lead.lead_s;
        let s = self.fade_factors(t_lead);
        let fade_now = self.fade_factors(t_s)[0];
        let (now, g) = sines.value_and_lead_derivatives_from(t_s, lead, phases);
        (fade_now * now, Self::leibniz(s, g))
    }

    /// The period in samples of `period_s` when g repeats exactly in whole samples of at most
    /// `max_samples`: a sum of sines without envelopes whose every f·N·T is whole, a triangle
    /// whose 1/f is, or a combination whose every part repeats (the common period); None
    /// otherwise (moves, files, bursts, or too long).
    pub fn period_samples(&self, period_s: f64, max_samples: usize) -> Option<usize> {
        let whole = |x: f64| (x - x.round()).abs() < 1e-9 * x.abs().max(1.0);
        match &self.shape {
            Shape::Sines(s) if !s.has_envelopes() => {
                (1..=max_samples).find(|&n| s.sines().iter().all(|c| whole(c.frequency_hz * n as f64 * period_s)))
            }
            Shape::Triangle(t) => {
                let n = 1.0 / (t.frequency_hz() * period_s);
                (whole(n) && n.round() >= 1.0 && n.round() <= max_samples as f64).then_some(n.round() as usize)
            }
            Shape::Combination(c) => c.period_samples(period_s, max_samples),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn nonperiodic() -> Reference {
        Reference::sines(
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

    fn every_kind() -> Vec<Reference> {
        let times: Vec<f64> = (0..3001).map(|i| i as f64 * 5e-4).collect();
        let xs: Vec<f64> = times.iter().map(|&t| nonperiodic().value(t)).collect();
        let mut kinds = vec![
            nonperiodic(),
            Reference::new(Shape::Triangle(Triangle::new(1e-6, 10.0, 0.1e-6, 0.1).unwrap()), 0.05).unwrap(),
            Reference::new(
                Shape::Moves(
                    Moves::new(
                        0.02,
                        &[Move { target_m: 0.5e-6, dwell_s: 0.05 }, Move { target_m: -1e-6, dwell_s: 0.02 }],
                        MoveLimits { velocity_m_per_s: 1e-4, acceleration_m_per_s2: 0.3, jerk_m_per_s3: f64::INFINITY },
                    )
                    .unwrap(),
                ),
                0.0,
            )
            .unwrap(),
            Reference::new(Shape::Samples(Samples::new(&times, &xs).unwrap()), 0.1).unwrap(),
        ];
        let parts: Vec<(f64, Reference)> = [0.7, -0.3, 0.5].into_iter().zip(kinds[..3].iter().cloned()).collect();
        kinds.push(Reference::combination(&parts).unwrap());
        kinds
    }

    #[test]
    fn a_combination_is_the_weighted_sum_of_its_parts() {
        let kinds = every_kind();
        let weights = [0.7, -0.3, 0.5];
        let combined = &kinds[4];
        assert_eq!(combined.shape().kind(), "combination");
        // Each part fades in as it does alone: the combination's fade-in is the longest.
        assert_eq!(combined.fade_in_s(), 0.2);
        for k in 0..3000 {
            let t = k as f64 * 5e-4;
            let d = combined.derivatives(t);
            let mut sum = [0.0; 4];
            for (w, r) in weights.iter().zip(&kinds) {
                let p = r.derivatives(t);
                for (s, v) in sum.iter_mut().zip([p.x, p.dx, p.ddx, p.dddx]) {
                    *s += w * v;
                }
            }
            assert_eq!([d.x, d.dx, d.ddx, d.dddx], sum, "t {t}");
            assert_eq!(combined.value(t), sum[0]);
        }
    }

    #[test]
    fn a_combination_repeats_with_the_common_period_and_simplifies() {
        let sine = |f: f64| Reference::sines(&[Sine { amplitude: 1e-6, frequency_hz: f, phase_rad: 0.0 }], 0.1).unwrap();
        let tri = Reference::new(Shape::Triangle(Triangle::new(1e-6, 20.0, 0.0, 0.1).unwrap()), 0.2).unwrap();
        // 20 Hz (500 samples) and 8 Hz (1250 samples): 2500 samples in common.
        let both = Reference::combination(&[(1.0, tri.clone()), (0.03, sine(8.0))]).unwrap();
        assert_eq!(both.period_samples(1e-4, 100_000), Some(2500));
        assert_eq!(both.period_samples(1e-4, 2000), None);
        let with_moves = Reference::combination(&[(1.0, tri.clone()), (0.5, every_kind()[2].clone())]).unwrap();
        assert_eq!(with_moves.period_samples(1e-4, 100_000), None);
        // Weight 0 parts are left out; one part of weight 1 is that part, bit for bit.
        assert_eq!(Reference::combination(&[(1.0, tri.clone()), (0.0, sine(8.0))]).unwrap(), tri);
        assert_eq!(Reference::combination(&[]).unwrap(), Reference::zero());
        assert!(matches!(
            Reference::combination(&[(1.0, tri), (f64::NAN, sine(8.0))]),
            Err(ReferenceError::BadWeight { index: 1, weight }) if weight.is_nan()
        ));
    }

    #[test]
    fn value_matches_derivatives_for_every_kind() {
        for r in every_kind() {
            for k in 0..2000 {
                let t = k as f64 * 1e-3;
                assert_eq!(r.value(t), r.derivatives(t).x, "{}", r.shape().kind());
            }
        }
    }

    #[test]
    fn every_kind_starts_at_rest_and_its_cursor_matches_direct_evaluation() {
        for r in every_kind() {
            let d = r.derivatives(0.0);
            assert!(d.x.abs() < 1e-18 && d.dx.abs() < 1e-12, "{}: {d:?}", r.shape().kind());
            let mut cursor = r.cursor(1e-4, 0.5e-4);
            for tick in (0..12_000u64).chain(20_000..20_100) {
                let (now, ahead) = r.at_tick(tick, &mut cursor);
                let t = tick as f64 * 1e-4;
                let exact = r.derivatives(t + 0.5e-4);
                assert!((now - r.value(t)).abs() <= 1e-12 * 2.5e-6, "{} tick {tick}", r.shape().kind());
                assert!((ahead.dddx - exact.dddx).abs() <= 1e-9 * exact.dddx.abs().max(1.0), "{} tick {tick}", r.shape().kind());
            }
        }
    }

    #[test]
    fn lead_evaluation_matches_two_evaluations() {
        let r = nonperiodic();
        for k in 0..15_000 {
            let t = k as f64 * 1e-4;
            let (now, ahead) = r.value_and_lead_derivatives(t, 0.5e-4);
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

        /// The same through the fade-in for the kinds that are not sines.
        #[test]
        fn faded_kinds_match_finite_differences(t in 0.0f64..1.4, kind in 1usize..5) {
            let r = &every_kind()[kind];
            let h = 1e-7;
            let (p, m, d) = (r.derivatives(t + h), r.derivatives(t - h), r.derivatives(t));
            // Scales: ~1 µm over the fastest feature of each (10 ms turnarounds, ~1 ms ramps).
            let scales = [1e-6 / 1e-3, 1e-6 / 1e-6, 1e-6 / 1e-9];
            prop_assert!(((p.x - m.x) / (2.0 * h) - d.dx).abs() < 1e-5 * scales[0]);
            prop_assert!(((p.dx - m.dx) / (2.0 * h) - d.ddx).abs() < 1e-5 * scales[1]);
            prop_assert!(((p.ddx - m.ddx) / (2.0 * h) - d.dddx).abs() < 1e-5 * scales[2]);
        }
    }

    #[test]
    fn tick_phases_track_direct_evaluation() {
        let r = nonperiodic();
        let sines = *r.as_sines().unwrap();
        let (period, lead) = (1e-4, 0.5e-4);
        let mut phases = TickPhases::new(&sines, period, lead);
        let mut worst: f64 = 0.0;
        // Consecutive ticks (rotation), a jump (re-anchor) and consecutive ticks again.
        for tick in (0..40_000u64).chain(123_456..130_000) {
            let got = *phases.at(&sines, tick);
            let t = tick as f64 * period + lead;
            for (c, &(sin, cos)) in sines.sines().iter().zip(&got) {
                let (s2, c2) = (2.0 * PI * c.frequency_hz * t + c.phase_rad).sin_cos();
                worst = worst.max((sin - s2).abs()).max((cos - c2).abs());
            }
        }
        // At t = 13 s the 89 Hz phase is ~7300 rad: the direct argument ω·t + φ itself carries
        // ~7300·ε ≈ 1.6e-12 of rounding, so that is the scale of agreement.
        assert!(worst < 5e-12, "worst phase error {worst}");
    }

    #[test]
    fn periods_in_samples() {
        assert_eq!(nonperiodic().period_samples(1e-4, 100_000), Some(10_000));
        let tri = |f| Reference::new(Shape::Triangle(Triangle::new(1e-6, f, 0.0, 0.1).unwrap()), 0.0).unwrap();
        assert_eq!(tri(10.0).period_samples(1e-4, 100_000), Some(1000));
        assert_eq!(tri(30.0).period_samples(1e-4, 100_000), None);
        assert_eq!(every_kind()[2].period_samples(1e-4, 100_000), None);
        assert_eq!(every_kind()[3].period_samples(1e-4, 100_000), None);
    }

    #[test]
    fn rejects_too_many_sines_and_bad_fade() {
        let many = [Sine::default(); MAX_SINES + 1];
        assert_eq!(Reference::sines(&many, 0.1), Err(ReferenceError::Sines(SinesError::TooMany(MAX_SINES + 1))));
        assert_eq!(Reference::sines(&[], -1.0), Err(ReferenceError::BadFadeIn(-1.0)));
    }
}
