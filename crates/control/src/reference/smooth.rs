//! The C³ smooth step S(q) = 35q⁴ − 84q⁵ + 70q⁶ − 20q⁷ (DESIGN §4.1), its derivatives and its
//! integral: the one polynomial every reference kind builds its fades, turnarounds and moves from.
//!
//! S', S'' and S''' vanish at q = 0 and q = 1, so anything glued together from pieces of S is C³.
//! Pure functions of q; they never allocate.

/// S(q) and its derivatives with respect to q; 0 before q = 0, 1 after q = 1.
#[inline]
pub fn step(q: f64) -> [f64; 4] {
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

/// ∫₀^q S(r) dr = 7q⁵ − 14q⁶ + 10q⁷ − 2.5q⁸ for q in [0, 1] (0 before; 1/2 + (q − 1) after).
#[inline]
pub fn step_integral(q: f64) -> f64 {
    if q <= 0.0 {
        return 0.0;
    }
    if q >= 1.0 {
        return 0.5 + (q - 1.0);
    }
    let q5 = q.powi(5);
    q5 * (7.0 - 14.0 * q + 10.0 * q * q - 2.5 * q * q * q)
}

/// max S' = S'(1/2) = 35/16.
pub const STEP_SLOPE_MAX: f64 = 35.0 / 16.0;

/// max |S''|, at q = (5 − √5)/10 where S''' = 0.
pub fn step_curvature_max() -> f64 {
    step((5.0 - 5.0f64.sqrt()) / 10.0)[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_vanish_at_both_ends_and_the_integral_is_a_half() {
        for d in &step(1e-9)[1..] {
            assert!(d.abs() < 1e-6);
        }
        let end = step(1.0 - 1e-9);
        assert!((end[0] - 1.0).abs() < 1e-12);
        for d in &end[1..] {
            assert!(d.abs() < 1e-4, "{end:?}");
        }
        assert!((step_integral(1.0) - 0.5).abs() < 1e-15);
        assert!((step_integral(0.5) - 0.068359375).abs() < 1e-15);
        assert_eq!(step(0.5)[1], STEP_SLOPE_MAX);
        assert!((step_curvature_max() - 7.5131884044).abs() < 1e-9, "{}", step_curvature_max());
    }

    #[test]
    fn the_integral_differentiates_to_the_step() {
        for i in 1..100 {
            let q = i as f64 / 100.0;
            let h = 1e-6;
            let fd = (step_integral(q + h) - step_integral(q - h)) / (2.0 * h);
            assert!((fd - step(q)[0]).abs() < 1e-9, "q {q}");
        }
    }
}
