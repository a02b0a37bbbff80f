//! The `combination` kind: g(t) = Σ w_i·x_i(t), a weighted sum of other references (each with
//! its own shape and fade-in), and its derivatives, which combine linearly. A stage with several
//! axes needs it (DESIGN §12): each axis's law tracks r = Ĉ⁻¹·x_d, the combination of every axis's
//! reference with the weights of one row of Ĉ⁻¹.
//!
//! Built once (one allocation, shared by clones); evaluating never allocates. It repeats in
//! samples when every part does (the common period). It knows nothing of axes or couplings: the
//! weights are the caller's.

use super::Reference;
use std::sync::Arc;

/// A weighted sum of references, built by [`Reference::combination`].
#[derive(Debug, Clone, PartialEq)]
pub struct Combination {
    parts: Arc<[(f64, Reference)]>,
}

impl Combination {
    pub(super) fn new(parts: Vec<(f64, Reference)>) -> Self {
        Self { parts: parts.into() }
    }

    /// The (weight, reference) pairs.
    pub fn parts(&self) -> &[(f64, Reference)] {
        &self.parts
    }

    /// The longest fade-in of the parts, s (after it every part runs at full amplitude).
    pub fn fade_in_s(&self) -> f64 {
        self.parts.iter().map(|(_, r)| r.fade_in_s()).fold(0.0, f64::max)
    }

    /// g(t) only.
    #[inline]
    pub fn value(&self, t_s: f64) -> f64 {
        self.parts.iter().map(|(w, r)| w * r.value(t_s)).sum()
    }

    /// g and its first three derivatives at `t_s`: the weighted sums of the parts' (each part with
    /// its own fade-in).
    #[inline]
    pub fn derivatives(&self, t_s: f64) -> [f64; 4] {
        let mut g = [0.0; 4];
        for (w, r) in self.parts.iter() {
            let d = r.derivatives(t_s);
            g[0] += w * d.x;
            g[1] += w * d.dx;
            g[2] += w * d.ddx;
            g[3] += w * d.dddx;
        }
        g
    }

    /// The common period in samples of every part (their least common multiple, at most
    /// `max_samples`), None when a part does not repeat or the multiple is too long.
    pub fn period_samples(&self, period_s: f64, max_samples: usize) -> Option<usize> {
        let gcd = |mut a: usize, mut b: usize| {
            while b != 0 {
                (a, b) = (b, a % b);
            }
            a
        };
        self.parts.iter().try_fold(1usize, |common, (_, r)| {
            let n = r.period_samples(period_s, max_samples)?;
            let lcm = (common / gcd(common, n)).checked_mul(n)?;
            (lcm <= max_samples).then_some(lcm)
        })
    }
}
