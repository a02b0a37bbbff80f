//! The `sines` kind (DESIGN §4.1): g(t) = Σ A_i·E_i(t)·sin(2π f_i t + φ_i), each component with an
//! optional amplitude envelope E_i (a C³ smooth start and end, for bursts), and its first three
//! derivatives analytically. Also the twin's voltage disturbance, which is a sum of sines too.
//!
//! Fixed capacity ([`MAX_SINES`] components) so that evaluating it never allocates. It knows
//! nothing of ticks or clocks (except [`TickPhases`], which is told them): callers pass the time
//! in seconds. It must never change the arithmetic of a component without an envelope: the golden
//! traces are bit-for-bit.

use super::smooth;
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

/// A component's amplitude envelope: 0 before `start_s`, rising along S over `ramp_s` to 1, 1 until
/// `end_s − ramp_s`, falling along 1 − S to 0 at `end_s` (which may be +∞: no end).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    pub start_s: f64,
    pub end_s: f64,
    pub ramp_s: f64,
}

impl Envelope {
    /// E(t) and its first three derivatives.
    #[inline]
    pub fn at(&self, t_s: f64) -> [f64; 4] {
        if t_s <= self.start_s || t_s >= self.end_s {
            return [0.0; 4];
        }
        let inv = 1.0 / self.ramp_s;
        let scaled = |d: [f64; 4], sign: f64| [d[0], sign * d[1] * inv, sign * d[2] * inv * inv, sign * d[3] * inv * inv * inv];
        if t_s < self.start_s + self.ramp_s {
            return scaled(smooth::step((t_s - self.start_s) * inv), 1.0);
        }
        if t_s > self.end_s - self.ramp_s {
            let d = scaled(smooth::step((t_s - (self.end_s - self.ramp_s)) * inv), -1.0);
            return [1.0 - d[0], d[1], d[2], d[3]];
        }
        [1.0, 0.0, 0.0, 0.0]
    }
}

/// Why a sum of sines cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SinesError {
    /// More components than [`MAX_SINES`].
    #[error("{0} sine components given, at most {MAX_SINES} are supported")]
    TooMany(usize),
    /// An envelope whose ramp is not > 0, or that does not fit two ramps between start and end.
    #[error("sine {index}: envelope start {start_s} s, end {end_s} s, ramp {ramp_s} s: needs ramp > 0 and end − start ≥ 2·ramp")]
    BadEnvelope { index: usize, start_s: f64, end_s: f64, ramp_s: f64 },
}

/// A sum of sine components, some with envelopes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sines {
    sines: [Sine; MAX_SINES],
    envelopes: [Option<Envelope>; MAX_SINES],
    count: usize,
}

impl Default for Sines {
    fn default() -> Self {
        Self::zero()
    }
}

/// The fixed lead of the half-sample preview with its per-component rotations (cos ω·lead,
/// sin ω·lead).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lead {
    pub(super) lead_s: f64,
    rotations: [(f64, f64); MAX_SINES],
}

impl Sines {
    /// Components without envelopes.
    pub fn new(sines: &[Sine]) -> Result<Self, SinesError> {
        Self::with_envelopes(&sines.iter().map(|&s| (s, None)).collect::<Vec<_>>())
    }

    /// Components, each with an optional envelope.
    pub fn with_envelopes(components: &[(Sine, Option<Envelope>)]) -> Result<Self, SinesError> {
        if components.len() > MAX_SINES {
            return Err(SinesError::TooMany(components.len()));
        }
        let mut stored = Self::zero();
        for (i, &(sine, envelope)) in components.iter().enumerate() {
            if let Some(e) = envelope
                && !(e.ramp_s > 0.0 && e.ramp_s.is_finite() && e.start_s.is_finite() && e.end_s - e.start_s >= 2.0 * e.ramp_s)
            {
                return Err(SinesError::BadEnvelope { index: i, start_s: e.start_s, end_s: e.end_s, ramp_s: e.ramp_s });
            }
            stored.sines[i] = sine;
            stored.envelopes[i] = envelope;
        }
        stored.count = components.len();
        Ok(stored)
    }

    /// No components.
    pub const fn zero() -> Self {
        Self { sines: [Sine { amplitude: 0.0, frequency_hz: 0.0, phase_rad: 0.0 }; MAX_SINES], envelopes: [None; MAX_SINES], count: 0 }
    }

    pub fn sines(&self) -> &[Sine] {
        &self.sines[..self.count]
    }

    pub fn envelopes(&self) -> &[Option<Envelope>] {
        &self.envelopes[..self.count]
    }

    /// Whether any component has an envelope (a burst: not periodic).
    pub fn has_envelopes(&self) -> bool {
        self.envelopes().iter().any(Option::is_some)
    }

    /// g(t) only.
    #[inline]
    pub fn value(&self, t_s: f64) -> f64 {
        self.sines()
            .iter()
            .zip(self.envelopes())
            .map(|(c, e)| {
                let v = c.amplitude * (2.0 * PI * c.frequency_hz * t_s + c.phase_rad).sin();
                match e {
                    None => v,
                    Some(e) => e.at(t_s)[0] * v,
                }
            })
            .sum()
    }

    /// g and its first three derivatives at `t_s`.
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> [f64; 4] {
        let mut g = [0.0; 4];
        for (c, e) in self.sines().iter().zip(self.envelopes()) {
            let w = 2.0 * PI * c.frequency_hz;
            let (sin, cos) = (w * t_s + c.phase_rad).sin_cos();
            let a = c.amplitude;
            match e {
                None => {
                    g[0] += a * sin;
                    g[1] += a * w * cos;
                    g[2] -= a * w * w * sin;
                    g[3] -= a * w * w * w * cos;
                }
                Some(e) => add_enveloped(&mut g, e.at(t_s), [a * sin, a * w * cos, -a * w * w * sin, -a * w * w * w * cos]),
            }
        }
        g
    }

    /// Precompute the rotations for [`Self::value_and_lead_derivatives_from`].
    pub fn lead(&self, lead_s: f64) -> Lead {
        let mut rotations = [(1.0, 0.0); MAX_SINES];
        for (r, c) in rotations.iter_mut().zip(self.sines()) {
            let (sin, cos) = (2.0 * PI * c.frequency_hz * lead_s).sin_cos();
            *r = (cos, sin);
        }
        Lead { lead_s, rotations }
    }

    /// g at `t_s` and g's derivatives at `t_s + lead_s`, from (sin, cos) of every component's
    /// phase at `t_s + lead_s` (the value by the angle-difference identity).
    #[inline]
    pub fn value_and_lead_derivatives_from(&self, t_s: f64, lead: &Lead, phases: &[(f64, f64); MAX_SINES]) -> (f64, [f64; 4]) {
        let t_lead = t_s + lead.lead_s;
        let mut g = [0.0; 4];
        let mut now = 0.0;
        for (((c, e), &(cos_lead, sin_lead)), &(sin, cos)) in self.sines().iter().zip(self.envelopes()).zip(&lead.rotations).zip(phases) {
            let w = 2.0 * PI * c.frequency_hz;
            let a = c.amplitude;
            match e {
                None => {
                    now += a * (sin * cos_lead - cos * sin_lead);
                    g[0] += a * sin;
                    g[1] += a * w * cos;
                    g[2] -= a * w * w * sin;
                    g[3] -= a * w * w * w * cos;
                }
                Some(e) => {
                    now += e.at(t_s)[0] * a * (sin * cos_lead - cos * sin_lead);
                    add_enveloped(&mut g, e.at(t_lead), [a * sin, a * w * cos, -a * w * w * sin, -a * w * w * w * cos]);
                }
            }
        }
        (now, g)
    }
}

/// g += E·c by the Leibniz rule (E and c each with their first three derivatives).
#[inline]
fn add_enveloped(g: &mut [f64; 4], e: [f64; 4], c: [f64; 4]) {
    g[0] += e[0] * c[0];
    g[1] += e[1] * c[0] + e[0] * c[1];
    g[2] += e[2] * c[0] + 2.0 * e[1] * c[1] + e[0] * c[2];
    g[3] += e[3] * c[0] + 3.0 * e[2] * c[1] + 3.0 * e[1] * c[2] + e[0] * c[3];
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

    pub fn new(sines: &Sines, period_s: f64, lead_s: f64) -> Self {
        let mut step = [(1.0, 0.0); MAX_SINES];
        for (r, c) in step.iter_mut().zip(sines.sines()) {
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
    pub fn at(&mut self, sines: &Sines, tick: u64) -> &[(f64, f64); MAX_SINES] {
        let n = sines.sines().len();
        if self.next_tick == Some(tick) && !tick.is_multiple_of(Self::RESYNC) {
            for (p, &(cos_d, sin_d)) in self.phases[..n].iter_mut().zip(&self.step) {
                let (sin, cos) = *p;
                *p = (sin.mul_add(cos_d, cos * sin_d), cos.mul_add(cos_d, -(sin * sin_d)));
            }
        } else {
            let t = tick as f64 * self.period_s + self.lead_s;
            for (p, c) in self.phases[..n].iter_mut().zip(sines.sines()) {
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

    #[test]
    fn an_envelope_rises_holds_and_falls_smoothly() {
        let e = Envelope { start_s: 0.1, end_s: 0.5, ramp_s: 0.05 };
        assert_eq!(e.at(0.05), [0.0; 4]);
        assert_eq!(e.at(0.3), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(e.at(0.6), [0.0; 4]);
        assert!((e.at(0.125)[0] - 0.5).abs() < 1e-12 && (e.at(0.475)[0] - 0.5).abs() < 1e-12);
        // Each derivative is the central difference of the one below it.
        let h = 1e-7;
        for t in [0.11, 0.13, 0.149, 0.46, 0.48, 0.499] {
            let (p, m, d) = (e.at(t + h), e.at(t - h), e.at(t));
            for k in 0..3 {
                let scale = 0.05f64.powi(-(k as i32 + 1)) * 10.0;
                assert!(((p[k] - m[k]) / (2.0 * h) - d[k + 1]).abs() < 1e-5 * scale, "t {t} k {k}");
            }
        }
    }

    #[test]
    fn a_burst_matches_its_finite_differences_and_is_zero_outside() {
        let s = Sines::with_envelopes(&[
            (Sine { amplitude: 1e-7, frequency_hz: 200.0, phase_rad: 0.3 }, Some(Envelope { start_s: 0.2, end_s: 0.4, ramp_s: 0.03 })),
            (Sine { amplitude: 2e-7, frequency_hz: 10.0, phase_rad: 0.0 }, None),
        ])
        .unwrap();
        assert_eq!(s.value(0.1), 2e-7 * (2.0 * PI * 10.0 * 0.1f64).sin());
        let h = 1e-7;
        for i in 0..400 {
            let t = 0.18 + i as f64 * 0.0006;
            let (p, m, d) = (s.derivatives(t + h), s.derivatives(t - h), s.derivatives(t));
            assert_eq!(s.value(t), d[0]);
            let w = 2.0 * PI * 200.0;
            for k in 0..3 {
                let scale = 1e-7 * (w + 1.0 / 0.03).powi(k as i32 + 1);
                assert!(((p[k] - m[k]) / (2.0 * h) - d[k + 1]).abs() < 1e-5 * scale, "t {t} k {k}");
            }
        }
        let lead = s.lead(5e-5);
        let mut phases = TickPhases::new(&s, 1e-4, 5e-5);
        for tick in 1500..4500u64 {
            let t = tick as f64 * 1e-4;
            let (now, g) = s.value_and_lead_derivatives_from(t, &lead, phases.at(&s, tick));
            let exact = s.derivatives(t + 5e-5);
            assert!((now - s.value(t)).abs() < 1e-19 && (g[3] - exact[3]).abs() < 1e-9 * exact[3].abs().max(1.0), "tick {tick}");
        }
    }

    #[test]
    fn refuses_too_many_sines_and_a_bad_envelope() {
        assert_eq!(Sines::new(&[Sine::default(); MAX_SINES + 1]), Err(SinesError::TooMany(MAX_SINES + 1)));
        let bad = Envelope { start_s: 0.0, end_s: 0.1, ramp_s: 0.06 };
        assert!(matches!(Sines::with_envelopes(&[(Sine::default(), Some(bad))]), Err(SinesError::BadEnvelope { index: 0, .. })));
        let zero_ramp = Envelope { start_s: 0.0, end_s: 0.1, ramp_s: 0.0 };
        assert!(Sines::with_envelopes(&[(Sine::default(), Some(zero_ramp))]).is_err());
    }
}
