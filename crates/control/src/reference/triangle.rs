//! The `triangle` kind: a raster scan g(t) = offset + A·tri(f·t), rising from the offset at t = 0,
//! with linear ramps at a constant speed and a C³ turnaround at each peak and trough.
//!
//! In each turnaround (a fraction ρ of the half-period) the velocity swings from +v to −v along the
//! smooth step S, so x'' and x''' are continuous and vanish where the ramps begin. The ramp speed is
//! what makes the peaks land exactly on offset ± A. The wave is a function of the phase f·t alone:
//! when 1/f is a whole number of samples it repeats in samples. It never allocates.

use super::smooth;

/// ∫₀^{1/2} (1 − 2S(q)) dq: what a half-turnaround adds to the displacement, per unit of v·D.
const HALF_TURN: f64 = 0.36328125;

/// Why a triangle cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangleError {
    #[error("triangle amplitude {0} m must be finite")]
    Amplitude(f64),
    #[error("triangle frequency {0} Hz must be finite and > 0")]
    Frequency(f64),
    #[error("triangle offset {0} m must be finite")]
    Offset(f64),
    #[error("triangle turnaround fraction {0} must be in (0, 1]")]
    Turnaround(f64),
}

/// A triangle wave with smooth turnarounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle {
    amplitude_m: f64,
    frequency_hz: f64,
    offset_m: f64,
    /// Turnaround length in periods (ρ/2).
    turn: f64,
    /// Ramp speed in amplitudes per period.
    speed: f64,
}

impl Triangle {
    pub fn new(amplitude_m: f64, frequency_hz: f64, offset_m: f64, turnaround_fraction: f64) -> Result<Self, TriangleError> {
        if !amplitude_m.is_finite() {
            return Err(TriangleError::Amplitude(amplitude_m));
        }
        if !(frequency_hz.is_finite() && frequency_hz > 0.0) {
            return Err(TriangleError::Frequency(frequency_hz));
        }
        if !offset_m.is_finite() {
            return Err(TriangleError::Offset(offset_m));
        }
        if !(turnaround_fraction > 0.0 && turnaround_fraction <= 1.0) {
            return Err(TriangleError::Turnaround(turnaround_fraction));
        }
        let turn = 0.5 * turnaround_fraction;
        // From trough to peak: a ramp of 1/2 − D and two half-turnarounds rise by 2 amplitudes.
        let speed = 2.0 / (0.5 - turn + 2.0 * HALF_TURN * turn);
        Ok(Self { amplitude_m, frequency_hz, offset_m, turn, speed })
    }

    pub fn amplitude_m(&self) -> f64 {
        self.amplitude_m
    }

    pub fn frequency_hz(&self) -> f64 {
        self.frequency_hz
    }

    pub fn offset_m(&self) -> f64 {
        self.offset_m
    }

    pub fn turnaround_fraction(&self) -> f64 {
        2.0 * self.turn
    }

    /// The ramps' speed in m/s.
    pub fn ramp_speed_m_per_s(&self) -> f64 {
        self.speed * self.amplitude_m.abs() * self.frequency_hz
    }

    /// tri and its derivatives with respect to the phase u measured from a trough (u in [0, 1),
    /// peak at u = 1/2): values in amplitudes, derivatives per period.
    #[inline]
    fn unit(&self, u: f64) -> [f64; 4] {
        let (d, v) = (self.turn, self.speed);
        let half = 0.5 * d;
        // Value where a ramp leaves a turnaround: ±(1 − v·D·HALF_TURN).
        let edge = 1.0 - v * d * HALF_TURN;
        // A turnaround swinging the velocity from −sign·v to +sign·v, at its own q in [0, 1),
        // relative to its centre value `centre`.
        let turnaround = |q: f64, sign: f64, centre: f64| {
            let s = smooth::step(q);
            // ∫ (2S − 1) from the turnaround's centre (q = 1/2) to q, in periods.
            let area = (2.0 * (smooth::step_integral(q) - smooth::step_integral(0.5)) - (q - 0.5)) * d;
            [centre + sign * v * area, sign * v * (2.0 * s[0] - 1.0), sign * 2.0 * v * s[1] / d, sign * 2.0 * v * s[2] / (d * d)]
        };
        if u < half {
            turnaround((u + half) / d, 1.0, -1.0)
        } else if u < 0.5 - half {
            [-edge + v * (u - half), v, 0.0, 0.0]
        } else if u < 0.5 + half {
            turnaround((u - 0.5 + half) / d, -1.0, 1.0)
        } else if u < 1.0 - half {
            [edge - v * (u - 0.5 - half), -v, 0.0, 0.0]
        } else {
            turnaround((u - 1.0 + half) / d, 1.0, -1.0)
        }
    }

    /// g and its first three time derivatives at `t_s`.
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> [f64; 4] {
        // The wave's phase from a trough: x(0) = offset on a rising ramp, a quarter after it.
        let phase = self.frequency_hz * t_s + 0.25;
        let u = phase - phase.floor();
        let d = self.unit(u);
        let (a, f) = (self.amplitude_m, self.frequency_hz);
        [self.offset_m + a * d[0], a * f * d[1], a * f * f * d[2], a * f * f * f * d[3]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan() -> Triangle {
        Triangle::new(1e-6, 10.0, 0.2e-6, 0.1).unwrap()
    }

    #[test]
    fn peaks_land_on_offset_plus_minus_amplitude_and_it_starts_at_the_offset() {
        let t = scan();
        assert!((t.derivatives(0.0)[0] - 0.2e-6).abs() < 1e-20);
        assert!((t.derivatives(0.025)[0] - 1.2e-6).abs() < 1e-18, "{:?}", t.derivatives(0.025));
        assert!((t.derivatives(0.075)[0] + 0.8e-6).abs() < 1e-18);
        assert!(t.derivatives(0.025)[1].abs() < 1e-12 && t.derivatives(0.0)[1] > 0.0);
        // The ramp speed: 2 A over a half-period less what the turnarounds take.
        assert!((t.ramp_speed_m_per_s() - t.derivatives(0.0)[1]).abs() < 1e-15);
        // ρ = 1: no ramp at all, still exact peaks.
        let smooth = Triangle::new(1e-6, 10.0, 0.0, 1.0).unwrap();
        assert!((smooth.derivatives(0.025)[0] - 1e-6).abs() < 1e-18);
    }

    #[test]
    fn derivatives_match_finite_differences_everywhere_in_a_period() {
        let t = scan();
        let h = 1e-8;
        let (a, f, d): (f64, f64, f64) = (1e-6, 10.0, 0.05);
        let scales = [a * f * 8.0, a * f * f * 8.0 / d, a * f.powi(3) * 20.0 / (d * d)];
        for i in 0..2000 {
            let time = i as f64 * 0.1 / 2000.0 + 3e-6;
            let (p, m, c) = (t.derivatives(time + h), t.derivatives(time - h), t.derivatives(time));
            for k in 0..3 {
                assert!(((p[k] - m[k]) / (2.0 * h) - c[k + 1]).abs() < 1e-5 * scales[k], "t {time} k {k}: {p:?} {m:?} {c:?}");
            }
        }
    }

    #[test]
    fn it_is_c3_at_every_turnaround_boundary() {
        let t = scan();
        let jerk_range = 1e-6 * 1000.0 * t.speed * 2.0 * smooth::step_curvature_max() / (0.05 * 0.05);
        // Boundaries in phase from a trough: ±D/2 around 0 and 1/2, i.e. t = (u − 1/4)/f.
        for u in [0.025, 0.475, 0.525, 0.975] {
            let edge = (u - 0.25) / 10.0 + 0.1;
            let (l, r) = (t.derivatives(edge - 1e-12), t.derivatives(edge + 1e-12));
            assert!((l[0] - r[0]).abs() < 1e-15 && (l[1] - r[1]).abs() < 1e-12 && (l[2] - r[2]).abs() < 1e-6, "u {u}: {l:?} vs {r:?}");
            assert!((l[3] - r[3]).abs() < 1e-9 * jerk_range, "u {u}: {} vs {}", l[3], r[3]);
        }
    }

    #[test]
    fn refuses_bad_parameters() {
        assert_eq!(Triangle::new(1e-6, 0.0, 0.0, 0.1), Err(TriangleError::Frequency(0.0)));
        assert_eq!(Triangle::new(1e-6, 10.0, 0.0, 0.0), Err(TriangleError::Turnaround(0.0)));
        assert_eq!(Triangle::new(1e-6, 10.0, 0.0, 1.5), Err(TriangleError::Turnaround(1.5)));
        assert!(Triangle::new(f64::NAN, 10.0, 0.0, 0.1).is_err());
    }
}
