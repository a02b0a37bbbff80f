//! |x|^n for one fixed exponent n, the Bouc-Wen power that dominates the HOB's and the twin's cost
//! (RK4 needs it at every stage, each depending on the last, so its latency adds up).
//!
//! Method: |x| = 2^e · m with m in [1, 2); m = m_i·(1 + t) from the start m_i of one of 1024
//! buckets, 0 ≤ t < 2^-10 (so powers of two come out exact); then |x|^n = 2^(e·n) · m_i^n ·
//! (1 + t)^n with 2^(e·n) and m_i^n from tables built once for n, and (1 + t)^n by its binomial
//! series to degree 5 (Estrin's scheme): truncation |C(n,6)|·2^-60, below 1e-20 for Bouc-Wen
//! exponents (n ≤ 2) and a few ulp at worst up to n = 12. Agrees with `powf` to a few ulp (tested); exponents or inputs outside
//! the tables fall back to `powf`. Pure arithmetic: never allocates after construction.

/// Mantissa buckets: 2^BITS.
const BITS: u32 = 10;
const BUCKETS: usize = 1 << BITS;
/// 2^(e·n) is tabulated for e in [E_MIN, E_MAX].
const E_MIN: i32 = -96;
const E_MAX: i32 = 8;
/// Above this exponent the series' coefficients grow too large for degree 5: `powf` instead.
const N_MAX: f64 = 12.0;

/// |x|^n for a fixed n.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedPower {
    n: f64,
    /// Binomial coefficients C(n, k), k = 0..=5.
    c: [f64; 6],
    /// (m_i^n, 1/m_i) per bucket, m_i = 1 + i/2^BITS. Shared by a law's copies (the daemon's
    /// prediction helper keeps one per law: 17 KiB of locked memory each otherwise).
    buckets: std::sync::Arc<[(f64, f64); BUCKETS]>,
    /// 2^(e·n) for e = E_MIN..=E_MAX.
    scale: std::sync::Arc<[f64; (E_MAX - E_MIN + 1) as usize]>,
    tabulated: bool,
}

impl FixedPower {
    pub fn new(n: f64) -> Self {
        let mut c = [0.0; 6];
        let mut ck = 1.0;
        for (k, slot) in c.iter_mut().enumerate() {
            *slot = ck;
            ck *= (n - k as f64) / (k as f64 + 1.0);
        }
        let mut buckets = Box::new([(0.0, 0.0); BUCKETS]);
        for (i, b) in buckets.iter_mut().enumerate() {
            let start = 1.0 + i as f64 / BUCKETS as f64;
            *b = (start.powf(n), 1.0 / start);
        }
        let mut scale = Box::new([0.0; (E_MAX - E_MIN + 1) as usize]);
        for (j, s) in scale.iter_mut().enumerate() {
            // powf of the exact 2^e: exp2(e·n) would carry e·n's rounding, ~30 ulp at e = −96.
            *s = 2f64.powi(E_MIN + j as i32).powf(n);
        }
        Self { n, c, buckets: buckets.into(), scale: scale.into(), tabulated: n.is_finite() && n > 0.0 && n <= N_MAX }
    }

    pub fn exponent(&self) -> f64 {
        self.n
    }

    /// |x|^n.
    #[inline]
    pub fn of(&self, x: f64) -> f64 {
        let bits = x.to_bits() & !(1u64 << 63);
        let biased = (bits >> 52) as i32;
        let e = biased - 1023;
        // Zero, subnormals, inf/NaN, exponents off the table, or an exponent the series cannot take.
        if !(E_MIN..=E_MAX).contains(&e) || biased == 0 || !self.tabulated {
            return x.abs().powf(self.n);
        }
        let i = ((bits >> (52 - BITS)) & (BUCKETS as u64 - 1)) as usize;
        let m = f64::from_bits((bits & ((1u64 << 52) - 1)) | (1023u64 << 52));
        let (m_pow_n, inv_start) = self.buckets[i];
        let t = m.mul_add(inv_start, -1.0);
        let c = &self.c;
        // Estrin: (c0 + c1 t) + (c2 + c3 t) t² + (c4 + c5 t) t⁴.
        let t2 = t * t;
        let t4 = t2 * t2;
        let a = c[1].mul_add(t, c[0]);
        let b = c[3].mul_add(t, c[2]);
        let d = c[5].mul_add(t, c[4]);
        let low = b.mul_add(t2, a);
        let series = d.mul_add(t4, low);
        self.scale[(e - E_MIN) as usize] * m_pow_n * series
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ulps(a: f64, b: f64) -> f64 {
        if a == b {
            return 0.0;
        }
        (a - b).abs() / (f64::EPSILON * b.abs().max(f64::MIN_POSITIVE))
    }

    #[test]
    fn edge_values() {
        for n in [1.12, 1.13, 0.5, 2.0, 3.7] {
            let p = FixedPower::new(n);
            assert_eq!(p.of(0.0), 0.0);
            assert_eq!(p.of(-0.0), 0.0);
            assert_eq!(p.of(1.0), 1.0);
            assert!(p.of(f64::NAN).is_nan());
            assert_eq!(p.of(f64::INFINITY), f64::INFINITY);
            assert!(ulps(p.of(-2.0), 2f64.powf(n)) <= 4.0);
            assert_eq!(p.of(1e-300), 1e-300f64.powf(n), "off the table: powf itself");
            assert_eq!(p.of(5e-324), 5e-324f64.powf(n), "subnormal: powf itself");
        }
    }

    #[test]
    fn every_bucket_and_exponent_agrees_with_powf() {
        let p = FixedPower::new(1.12);
        let mut worst: f64 = 0.0;
        for e in E_MIN..=E_MAX {
            for i in 0..BUCKETS * 4 {
                let m = 1.0 + (i as f64 + 0.37) / (BUCKETS * 4) as f64;
                let x = m * f64::from(e).exp2();
                worst = worst.max(ulps(p.of(x), x.powf(1.12)));
            }
        }
        assert!(worst <= 4.0, "worst {worst} ulp");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4096))]
        #[test]
        fn agrees_with_powf_within_a_few_ulp(x in -4.0f64..4.0, n in 0.05f64..12.0) {
            let p = FixedPower::new(n);
            let (ours, libm) = (p.of(x), x.abs().powf(n));
            prop_assert!(ulps(ours, libm) <= 8.0, "{x}^{n}: {ours} vs {libm}");
        }

        #[test]
        fn bouc_wen_range_is_within_four_ulp(x in -1.2f64..1.2) {
            for n in [1.12, 1.13] {
                let p = FixedPower::new(n);
                prop_assert!(ulps(p.of(x), x.abs().powf(n)) <= 4.0);
            }
        }
    }
}
