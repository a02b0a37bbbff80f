//! The `file` kind's interpolant: a C³ curve through recorded (t, x) points.
//!
//! Septic Hermite interpolation: on each interval the degree-7 polynomial that matches x, x', x''
//! and x''' at both ends, with the three derivatives at every point estimated from the 7 nearest
//! points (Fornberg's finite-difference weights, exact for polynomials up to degree 6, for any
//! spacing). Neighbouring intervals share all four values at their common point, so the curve is
//! C³, and a bad point only bends its neighbourhood. Built once (one allocation); evaluating is a
//! binary search and a polynomial, never an allocation. Outside [t₀, t_last] it holds the end
//! values.

use std::sync::Arc;

/// Fewest points a curve needs (one 7-point stencil and an interval).
pub const MIN_POINTS: usize = 8;

/// Points within a stencil.
const STENCIL: usize = 7;

/// Why points cannot be interpolated (indices are 0-based point numbers).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplesError {
    #[error("{0} points given, at least {MIN_POINTS} are needed")]
    TooFew(usize),
    #[error("{times} times but {positions} positions")]
    Lengths { times: usize, positions: usize },
    #[error("point {index}: time {t_s} s is not finite")]
    Time { index: usize, t_s: f64 },
    #[error("point {index}: position {x_m} m is not finite")]
    Position { index: usize, x_m: f64 },
    #[error("point {index}: time {t_s} s is not after the previous point's {previous_s} s")]
    NotIncreasing { index: usize, t_s: f64, previous_s: f64 },
}

/// A point with its estimated derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Knot {
    t_s: f64,
    x: [f64; 4],
}

/// The interpolating curve.
#[derive(Debug, Clone)]
pub struct Samples {
    knots: Arc<[Knot]>,
}

impl PartialEq for Samples {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.knots, &other.knots) || self.knots == other.knots
    }
}

/// Weights of the derivatives 0..=3 at `z` from values at `nodes` (Fornberg 1988).
fn fornberg(z: f64, nodes: &[f64; STENCIL]) -> [[f64; STENCIL]; 4] {
    let mut c = [[0.0; STENCIL]; 4];
    c[0][0] = 1.0;
    let mut c1 = 1.0;
    let mut c4 = nodes[0] - z;
    for i in 1..STENCIL {
        let mn = i.min(3);
        let mut c2 = 1.0;
        let c5 = c4;
        c4 = nodes[i] - z;
        for j in 0..i {
            let c3 = nodes[i] - nodes[j];
            c2 *= c3;
            if j == i - 1 {
                for k in (1..=mn).rev() {
                    c[k][i] = c1 * (k as f64 * c[k - 1][i - 1] - c5 * c[k][i - 1]) / c2;
                }
                c[0][i] = -c1 * c5 * c[0][i - 1] / c2;
            }
            for k in (1..=mn).rev() {
                c[k][j] = (c4 * c[k][j] - k as f64 * c[k - 1][j]) / c3;
            }
            c[0][j] = c4 * c[0][j] / c3;
        }
        c1 = c2;
    }
    c
}

impl Samples {
    /// The curve through (`times_s[i]`, `positions_m[i]`), times strictly increasing.
    pub fn new(times_s: &[f64], positions_m: &[f64]) -> Result<Self, SamplesError> {
        if times_s.len() != positions_m.len() {
            return Err(SamplesError::Lengths { times: times_s.len(), positions: positions_m.len() });
        }
        let n = times_s.len();
        if n < MIN_POINTS {
            return Err(SamplesError::TooFew(n));
        }
        for (index, (&t_s, &x_m)) in times_s.iter().zip(positions_m).enumerate() {
            if !t_s.is_finite() {
                return Err(SamplesError::Time { index, t_s });
            }
            if !x_m.is_finite() {
                return Err(SamplesError::Position { index, x_m });
            }
            if index > 0 && t_s <= times_s[index - 1] {
                return Err(SamplesError::NotIncreasing { index, t_s, previous_s: times_s[index - 1] });
            }
        }
        let knots: Vec<Knot> = (0..n)
            .map(|i| {
                let first = i.saturating_sub(STENCIL / 2).min(n - STENCIL);
                // Offsets from t_i keep the weights well conditioned far from t = 0.
                let mut nodes = [0.0; STENCIL];
                for (node, t) in nodes.iter_mut().zip(&times_s[first..first + STENCIL]) {
                    *node = t - times_s[i];
                }
                let w = fornberg(0.0, &nodes);
                let mut x = [positions_m[i], 0.0, 0.0, 0.0];
                for (k, weights) in w.iter().enumerate().skip(1) {
                    x[k] = weights.iter().zip(&positions_m[first..first + STENCIL]).map(|(w, p)| w * p).sum();
                }
                Knot { t_s: times_s[i], x }
            })
            .collect();
        Ok(Self { knots: knots.into() })
    }

    pub fn len(&self) -> usize {
        self.knots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.knots.is_empty()
    }

    pub fn first_s(&self) -> f64 {
        self.knots[0].t_s
    }

    pub fn last_s(&self) -> f64 {
        self.knots[self.knots.len() - 1].t_s
    }

    /// x and its first three derivatives at `t_s`.
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> [f64; 4] {
        let k = &self.knots;
        if t_s <= k[0].t_s {
            return [k[0].x[0], 0.0, 0.0, 0.0];
        }
        let last = k.len() - 1;
        if t_s >= k[last].t_s {
            return [k[last].x[0], 0.0, 0.0, 0.0];
        }
        let i = k.partition_point(|p| p.t_s <= t_s) - 1;
        let (a, b) = (&k[i], &k[i + 1]);
        let h = b.t_s - a.t_s;
        let (h2, h3) = (h * h, h * h * h);
        let c = [a.x[0], h * a.x[1], h2 * a.x[2] / 2.0, h3 * a.x[3] / 6.0];
        let r0 = b.x[0] - (c[0] + c[1] + c[2] + c[3]);
        let r1 = h * b.x[1] - (c[1] + 2.0 * c[2] + 3.0 * c[3]);
        let r2 = h2 * b.x[2] - (2.0 * c[2] + 6.0 * c[3]);
        let r3 = h3 * b.x[3] - 6.0 * c[3];
        let c4 = 35.0 * r0 - 15.0 * r1 + 2.5 * r2 - r3 / 6.0;
        let c5 = -84.0 * r0 + 39.0 * r1 - 7.0 * r2 + 0.5 * r3;
        let c6 = 70.0 * r0 - 34.0 * r1 + 6.5 * r2 - 0.5 * r3;
        let c7 = -20.0 * r0 + 10.0 * r1 - 2.0 * r2 + r3 / 6.0;
        let s = (t_s - a.t_s) / h;
        // p(s) and its s-derivatives by Horner, then d/dt = (1/h)·d/ds.
        let p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c4 + s * (c5 + s * (c6 + s * c7))))));
        let p1 = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c4 + s * (5.0 * c5 + s * (6.0 * c6 + s * 7.0 * c7)))));
        let p2 = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c4 + s * (20.0 * c5 + s * (30.0 * c6 + s * 42.0 * c7))));
        let p3 = 6.0 * c[3] + s * (24.0 * c4 + s * (60.0 * c5 + s * (120.0 * c6 + s * 210.0 * c7)));
        [p, p1 / h, p2 / h2, p3 / h3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn sine(t: f64) -> [f64; 4] {
        let w = 2.0 * PI * 47.0;
        let a = 0.5e-6;
        [a * (w * t).sin(), a * w * (w * t).cos(), -a * w * w * (w * t).sin(), -a * w * w * w * (w * t).cos()]
    }

    #[test]
    fn fornberg_weights_are_the_textbook_central_differences() {
        let nodes = [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0];
        let w = fornberg(0.0, &nodes);
        let d1 = [-1.0 / 60.0, 3.0 / 20.0, -3.0 / 4.0, 0.0, 3.0 / 4.0, -3.0 / 20.0, 1.0 / 60.0];
        let d3 = [1.0 / 8.0, -1.0, 13.0 / 8.0, 0.0, -13.0 / 8.0, 1.0, -1.0 / 8.0];
        for i in 0..7 {
            assert!((w[1][i] - d1[i]).abs() < 1e-14 && (w[3][i] - d3[i]).abs() < 1e-13, "{:?}", w);
        }
    }

    #[test]
    fn a_sampled_sine_is_recovered_with_its_derivatives() {
        // 10 kHz samples of 47 Hz over 0.2 s, read back between the samples.
        let times: Vec<f64> = (0..2001).map(|i| i as f64 * 1e-4).collect();
        let xs: Vec<f64> = times.iter().map(|&t| sine(t)[0]).collect();
        let s = Samples::new(&times, &xs).unwrap();
        let w = 2.0 * PI * 47.0;
        let mut worst = [0.0f64; 4];
        for i in 30..19_970 {
            let t = i as f64 * 1e-5 + 3.3e-7;
            let (got, want) = (s.derivatives(t), sine(t));
            for k in 0..4 {
                worst[k] = worst[k].max((got[k] - want[k]).abs() / (0.5e-6 * w.powi(k as i32)));
            }
        }
        assert!(worst[0] < 1e-9 && worst[1] < 1e-8 && worst[2] < 1e-6 && worst[3] < 1e-4, "{worst:?}");
    }

    #[test]
    fn uneven_spacing_still_interpolates_and_is_c3_at_the_points() {
        let times: Vec<f64> = (0..400).map(|i| i as f64 * 1e-4 + 2e-5 * ((i * 7 % 5) as f64)).collect();
        let xs: Vec<f64> = times.iter().map(|&t| sine(t)[0]).collect();
        let s = Samples::new(&times, &xs).unwrap();
        let w = 2.0 * PI * 47.0;
        for (i, (&t, &x)) in times.iter().zip(&xs).enumerate().skip(1).take(397) {
            assert!((s.derivatives(t)[0] - x).abs() < 1e-20, "point {i}");
            let (l, r) = (s.derivatives(t - 1e-12), s.derivatives(t + 1e-12));
            let jerk_range = 0.5e-6 * w.powi(3);
            assert!((l[3] - r[3]).abs() < 1e-9 * jerk_range, "point {i}: {} vs {}", l[3], r[3]);
        }
        assert!((s.derivatives(0.01)[0] - sine(0.01)[0]).abs() < 1e-6 * 0.5e-6);
    }

    #[test]
    fn refuses_bad_points_naming_the_point() {
        let t: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let x = vec![0.0; 10];
        assert_eq!(Samples::new(&t[..5], &x[..5]).unwrap_err(), SamplesError::TooFew(5));
        let mut bad = t.clone();
        bad[4] = 3.0;
        assert_eq!(Samples::new(&bad, &x).unwrap_err(), SamplesError::NotIncreasing { index: 4, t_s: 3.0, previous_s: 3.0 });
        bad[4] = f64::NAN;
        assert!(matches!(Samples::new(&bad, &x).unwrap_err(), SamplesError::Time { index: 4, .. }));
        let mut nan = x.clone();
        nan[7] = f64::NAN;
        assert!(matches!(Samples::new(&t, &nan).unwrap_err(), SamplesError::Position { index: 7, .. }));
    }

    #[test]
    fn holds_the_end_values_outside_its_span() {
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.1).collect();
        let x: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let s = Samples::new(&t, &x).unwrap();
        assert_eq!(s.derivatives(-1.0), [0.0, 0.0, 0.0, 0.0]);
        assert_eq!(s.derivatives(5.0), [9.0, 0.0, 0.0, 0.0]);
        assert!((s.derivatives(0.55)[0] - 5.5).abs() < 1e-12 && (s.derivatives(0.55)[1] - 10.0).abs() < 1e-9);
    }
}
