//! The `moves` kind: point-to-point moves from rest at 0, each to a target position followed by a
//! dwell, each within a velocity, an acceleration and (optionally) a jerk limit.
//!
//! A move's velocity rises along the smooth step S to its peak, cruises, and falls back along S:
//! acceleration and jerk are continuous and zero at every phase boundary, so x is C³ everywhere
//! (C⁴ in fact), and snap is bounded. A move too short to reach the velocity limit peaks lower,
//! at the highest speed the acceleration (and jerk) limits allow. All segments are planned at
//! construction; evaluating never allocates.

use super::smooth;
use std::sync::Arc;

/// One move: go to `target_m`, then hold it for `dwell_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    pub target_m: f64,
    pub dwell_s: f64,
}

/// The profile limits (m/s, m/s², m/s³; the jerk limit may be +∞: none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveLimits {
    pub velocity_m_per_s: f64,
    pub acceleration_m_per_s2: f64,
    pub jerk_m_per_s3: f64,
}

/// Why a move sequence cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MovesError {
    #[error("a move sequence needs at least one move")]
    Empty,
    #[error("{name} limit {value} must be finite and > 0")]
    Limit { name: &'static str, value: f64 },
    #[error("jerk limit {0} must be > 0 (or absent)")]
    Jerk(f64),
    #[error("move {index}: target {target_m} m must be finite")]
    Target { index: usize, target_m: f64 },
    #[error("move {index}: dwell {dwell_s} s must be finite and >= 0")]
    Dwell { index: usize, dwell_s: f64 },
    #[error("start time {0} s must be finite and >= 0")]
    Start(f64),
}

/// One planned move and its dwell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// When the move starts, s.
    pub start_s: f64,
    pub from_m: f64,
    pub target_m: f64,
    /// Peak speed (≥ 0), m/s.
    pub peak_speed_m_per_s: f64,
    /// Length of the acceleration (and of the deceleration) phase, s.
    pub ramp_s: f64,
    /// Length of the cruise at peak speed, s.
    pub cruise_s: f64,
    pub dwell_s: f64,
}

impl Segment {
    /// When the move arrives at its target, s.
    pub fn arrival_s(&self) -> f64 {
        self.start_s + 2.0 * self.ramp_s + self.cruise_s
    }

    /// When its dwell ends (the next move starts), s.
    pub fn end_s(&self) -> f64 {
        self.arrival_s() + self.dwell_s
    }

    /// x and its first three derivatives at `t_s` (at or after the start).
    #[inline]
    fn at(&self, t_s: f64) -> [f64; 4] {
        let tau = t_s - self.start_s;
        let (r, c, v) = (self.ramp_s, self.cruise_s, self.peak_speed_m_per_s);
        let sign = if self.target_m >= self.from_m { 1.0 } else { -1.0 };
        if r == 0.0 || tau >= 2.0 * r + c {
            return [self.target_m, 0.0, 0.0, 0.0];
        }
        if tau < r {
            let q = tau / r;
            let s = smooth::step(q);
            return [
                self.from_m + sign * v * r * smooth::step_integral(q),
                sign * v * s[0],
                sign * v * s[1] / r,
                sign * v * s[2] / (r * r),
            ];
        }
        if tau < r + c {
            return [self.from_m + sign * v * (0.5 * r + (tau - r)), sign * v, 0.0, 0.0];
        }
        // The deceleration mirrors the acceleration about the arrival.
        let q = (2.0 * r + c - tau) / r;
        let s = smooth::step(q);
        [self.target_m - sign * v * r * smooth::step_integral(q), sign * v * s[0], -sign * v * s[1] / r, sign * v * s[2] / (r * r)]
    }
}

/// A planned sequence of moves.
#[derive(Debug, Clone)]
pub struct Moves {
    segments: Arc<[Segment]>,
    limits: MoveLimits,
}

impl PartialEq for Moves {
    fn eq(&self, other: &Self) -> bool {
        (Arc::ptr_eq(&self.segments, &other.segments) || self.segments == other.segments) && self.limits == other.limits
    }
}

impl Moves {
    /// Plan `moves` from rest at 0 m, the first starting at `start_s`.
    pub fn new(start_s: f64, moves: &[Move], limits: MoveLimits) -> Result<Self, MovesError> {
        if moves.is_empty() {
            return Err(MovesError::Empty);
        }
        for (name, value) in [("velocity", limits.velocity_m_per_s), ("acceleration", limits.acceleration_m_per_s2)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(MovesError::Limit { name, value });
            }
        }
        if limits.jerk_m_per_s3.is_nan() || limits.jerk_m_per_s3 <= 0.0 {
            return Err(MovesError::Jerk(limits.jerk_m_per_s3));
        }
        if !(start_s.is_finite() && start_s >= 0.0) {
            return Err(MovesError::Start(start_s));
        }
        let curvature = smooth::step_curvature_max();
        let mut segments = Vec::with_capacity(moves.len());
        let (mut at_s, mut from_m) = (start_s, 0.0);
        for (index, m) in moves.iter().enumerate() {
            if !m.target_m.is_finite() {
                return Err(MovesError::Target { index, target_m: m.target_m });
            }
            if !(m.dwell_s.is_finite() && m.dwell_s >= 0.0) {
                return Err(MovesError::Dwell { index, dwell_s: m.dwell_s });
            }
            let distance = (m.target_m - from_m).abs();
            // The ramp a peak speed v needs: v·S'max/a for the acceleration, √(v·S''max/j) for
            // the jerk. A whole move covers v·(ramp + cruise).
            let ramp =
                |v: f64| (v * smooth::STEP_SLOPE_MAX / limits.acceleration_m_per_s2).max((v * curvature / limits.jerk_m_per_s3).sqrt());
            let v_max = limits.velocity_m_per_s;
            let (speed, ramp_s, cruise_s) = if distance == 0.0 {
                (0.0, 0.0, 0.0)
            } else if v_max * ramp(v_max) <= distance {
                (v_max, ramp(v_max), distance / v_max - ramp(v_max))
            } else {
                // v·ramp(v) = distance: the smaller of the acceleration-bound and jerk-bound
                // speeds (each ramp grows with v, so the longer one binds).
                let by_acceleration = (distance * limits.acceleration_m_per_s2 / smooth::STEP_SLOPE_MAX).sqrt();
                let by_jerk = (distance / (curvature / limits.jerk_m_per_s3).sqrt()).powf(2.0 / 3.0);
                let v = by_acceleration.min(by_jerk);
                (v, distance / v, 0.0)
            };
            let segment =
                Segment { start_s: at_s, from_m, target_m: m.target_m, peak_speed_m_per_s: speed, ramp_s, cruise_s, dwell_s: m.dwell_s };
            at_s = segment.end_s();
            from_m = m.target_m;
            segments.push(segment);
        }
        Ok(Self { segments: segments.into(), limits })
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn limits(&self) -> MoveLimits {
        self.limits
    }

    /// When the last dwell ends, s.
    pub fn end_s(&self) -> f64 {
        self.segments.last().map_or(0.0, Segment::end_s)
    }

    /// x and its first three derivatives at `t_s`: 0 before the first move, the last target after
    /// the last.
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> [f64; 4] {
        let i = self.segments.partition_point(|s| s.start_s <= t_s);
        if i == 0 {
            return [0.0; 4];
        }
        self.segments[i - 1].at(t_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> MoveLimits {
        MoveLimits { velocity_m_per_s: 200e-6, acceleration_m_per_s2: 0.2, jerk_m_per_s3: f64::INFINITY }
    }

    fn five_steps() -> Moves {
        let moves: Vec<Move> = (1..=5).map(|k| Move { target_m: k as f64 * 0.5e-6, dwell_s: 0.05 }).collect();
        Moves::new(0.01, &moves, limits()).unwrap()
    }

    #[test]
    fn moves_arrive_on_target_within_their_limits() {
        let m = five_steps();
        let (mut v_peak, mut a_peak): (f64, f64) = (0.0, 0.0);
        for i in 0..40_000 {
            let d = m.derivatives(i as f64 * 1e-5);
            v_peak = v_peak.max(d[1].abs());
            a_peak = a_peak.max(d[2].abs());
        }
        assert!(v_peak <= 200e-6 * (1.0 + 1e-12) && a_peak <= 0.2 * (1.0 + 1e-9), "v {v_peak} a {a_peak}");
        for s in m.segments() {
            let d = m.derivatives(s.arrival_s() + 1e-6);
            assert!((d[0] - s.target_m).abs() < 1e-18 && d[1] == 0.0);
        }
        assert_eq!(m.derivatives(0.005), [0.0; 4]);
        assert!((m.derivatives(10.0)[0] - 2.5e-6).abs() < 1e-20, "{:?}", m.derivatives(10.0));
    }

    #[test]
    fn a_long_move_cruises_and_a_jerk_limit_stretches_the_ramps() {
        let long = Moves::new(0.0, &[Move { target_m: 50e-6, dwell_s: 0.0 }], limits()).unwrap();
        let s = long.segments()[0];
        assert!(s.cruise_s > 0.0 && s.peak_speed_m_per_s == 200e-6);
        assert!((long.derivatives(s.start_s + s.ramp_s + 0.5 * s.cruise_s)[1] - 200e-6).abs() < 1e-18);
        let jerky = Moves::new(0.0, &[Move { target_m: 0.5e-6, dwell_s: 0.0 }], MoveLimits { jerk_m_per_s3: 100.0, ..limits() }).unwrap();
        let j_peak = (0..20_000).map(|i| jerky.derivatives(i as f64 * 1e-6)[3].abs()).fold(0.0, f64::max);
        assert!(j_peak <= 100.0 * (1.0 + 1e-6), "jerk {j_peak}");
        assert!(jerky.segments()[0].ramp_s > five_steps().segments()[0].ramp_s);
    }

    #[test]
    fn derivatives_match_finite_differences_and_are_c3_at_every_boundary() {
        for m in [
            five_steps(),
            Moves::new(0.0, &[Move { target_m: 50e-6, dwell_s: 0.01 }, Move { target_m: -10e-6, dwell_s: 0.0 }], limits()).unwrap(),
        ] {
            let h = 1e-9;
            let s0 = m.segments()[0];
            let jerk_range = s0.peak_speed_m_per_s * smooth::step_curvature_max() / (s0.ramp_s * s0.ramp_s);
            let scales = [s0.peak_speed_m_per_s, s0.peak_speed_m_per_s * 3.0 / s0.ramp_s, jerk_range];
            for i in 0..5000 {
                let t = i as f64 * m.end_s() / 5000.0 + 1.3e-7;
                let (p, q, d) = (m.derivatives(t + h), m.derivatives(t - h), m.derivatives(t));
                for k in 0..3 {
                    assert!(((p[k] - q[k]) / (2.0 * h) - d[k + 1]).abs() < 1e-5 * scales[k], "t {t} k {k}");
                }
            }
            for s in m.segments() {
                for edge in [s.start_s, s.start_s + s.ramp_s, s.start_s + s.ramp_s + s.cruise_s, s.arrival_s()] {
                    let (l, r) = (m.derivatives(edge - 1e-13), m.derivatives(edge + 1e-13));
                    assert!((l[0] - r[0]).abs() < 1e-15 && (l[1] - r[1]).abs() < 1e-12, "edge {edge}: {l:?} vs {r:?}");
                    assert!((l[3] - r[3]).abs() < 1e-9 * jerk_range, "edge {edge}: {} vs {}", l[3], r[3]);
                }
            }
        }
    }

    #[test]
    fn refuses_bad_plans() {
        assert_eq!(Moves::new(0.0, &[], limits()).unwrap_err(), MovesError::Empty);
        let m = [Move { target_m: 1e-6, dwell_s: 0.0 }];
        assert!(matches!(
            Moves::new(0.0, &m, MoveLimits { velocity_m_per_s: 0.0, ..limits() }),
            Err(MovesError::Limit { name: "velocity", .. })
        ));
        assert!(matches!(
            Moves::new(0.0, &[Move { target_m: f64::NAN, dwell_s: 0.0 }], limits()),
            Err(MovesError::Target { index: 0, .. })
        ));
        assert!(matches!(Moves::new(0.0, &[Move { target_m: 0.0, dwell_s: -1.0 }], limits()), Err(MovesError::Dwell { index: 0, .. })));
    }
}
