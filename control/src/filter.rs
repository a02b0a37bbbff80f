//! Discrete filters in transposed direct form II (TDF-II), fixed size, allocation-free.
//!
//! [`Tdf2`] is a single-input filter; [`TwoInputTdf2`] sums two inputs through two numerators over
//! one shared denominator (the DOB's d̂ = [B_a·d_app + B_e·e]/a). Both split each sample into
//! `output()` (what the filter emits now, from its state and the present inputs) and `commit()`
//! (advance the state), so a caller can close an algebraic loop between the two. This module must
//! never know what the signals mean.

use crate::tustin::{DiscreteTf, MAX_ORDER};

/// Single-input TDF-II filter B(z⁻¹)/A(z⁻¹), a[0] = 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tdf2 {
    b: [f64; MAX_ORDER + 1],
    a: [f64; MAX_ORDER + 1],
    order: usize,
    state: [f64; MAX_ORDER],
}

impl Tdf2 {
    pub fn new(tf: DiscreteTf) -> Self {
        Self { b: tf.b, a: tf.a, order: tf.order, state: [0.0; MAX_ORDER] }
    }

    /// The output for input `x` without advancing the state.
    #[inline]
    pub fn output(&self, x: f64) -> f64 {
        self.b[0] * x + if self.order > 0 { self.state[0] } else { 0.0 }
    }

    /// Advance the state with input `x` and the output `y` that the filter produced for it.
    #[inline]
    pub fn commit(&mut self, x: f64, y: f64) {
        let n = self.order;
        for i in 0..n {
            let next = if i + 1 < n { self.state[i + 1] } else { 0.0 };
            self.state[i] = self.b[i + 1] * x - self.a[i + 1] * y + next;
        }
    }

    /// Filter one sample: output then commit.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.output(x);
        self.commit(x, y);
        y
    }

    /// Zero the state.
    pub fn reset(&mut self) {
        self.state = [0.0; MAX_ORDER];
    }
}

/// Two-input TDF-II filter y = [B_u(z⁻¹)·u + B_v(z⁻¹)·v] / A(z⁻¹), a[0] = 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoInputTdf2 {
    b_u: [f64; MAX_ORDER + 1],
    b_v: [f64; MAX_ORDER + 1],
    a: [f64; MAX_ORDER + 1],
    order: usize,
    state: [f64; MAX_ORDER],
}

impl TwoInputTdf2 {
    pub fn new(b_u: [f64; MAX_ORDER + 1], b_v: [f64; MAX_ORDER + 1], a: [f64; MAX_ORDER + 1], order: usize) -> Self {
        Self { b_u, b_v, a, order, state: [0.0; MAX_ORDER] }
    }

    /// The part of the present output that does not depend on the present inputs (state[0]).
    #[inline]
    pub fn free_response(&self) -> f64 {
        if self.order > 0 { self.state[0] } else { 0.0 }
    }

    /// Direct feedthrough coefficients (b_u[0], b_v[0]).
    #[inline]
    pub fn feedthrough(&self) -> (f64, f64) {
        (self.b_u[0], self.b_v[0])
    }

    /// The output for inputs (u, v) without advancing the state.
    #[inline]
    pub fn output(&self, u: f64, v: f64) -> f64 {
        self.b_u[0] * u + self.b_v[0] * v + self.free_response()
    }

    /// Advance the state with the inputs (u, v) and the output y the filter produced for them.
    #[inline]
    pub fn commit(&mut self, u: f64, v: f64, y: f64) {
        let n = self.order;
        for i in 0..n {
            let next = if i + 1 < n { self.state[i + 1] } else { 0.0 };
            self.state[i] = self.b_u[i + 1] * u + self.b_v[i + 1] * v - self.a[i + 1] * y + next;
        }
    }

    /// Zero the state.
    pub fn reset(&mut self) {
        self.state = [0.0; MAX_ORDER];
    }

    pub fn numerators(&self) -> (&[f64; MAX_ORDER + 1], &[f64; MAX_ORDER + 1]) {
        (&self.b_u, &self.b_v)
    }

    pub fn denominator(&self) -> &[f64; MAX_ORDER + 1] {
        &self.a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tustin::ContinuousTf;

    /// Direct-form difference equation, the textbook definition, to check TDF-II against.
    fn direct_form(b: &[f64], a: &[f64], x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; x.len()];
        for k in 0..x.len() {
            let mut acc = 0.0;
            for (i, bi) in b.iter().enumerate() {
                if k >= i {
                    acc += bi * x[k - i];
                }
            }
            for (i, ai) in a.iter().enumerate().skip(1) {
                if k >= i {
                    acc -= ai * y[k - i];
                }
            }
            y[k] = acc;
        }
        y
    }

    #[test]
    fn tdf2_equals_direct_form() {
        let tf = ContinuousTf::new(&[1.0, 2e-3], &[1.0, 3e-3, 2e-6, 4e-10]).tustin(1e-4).unwrap();
        let x: Vec<f64> = (0..200).map(|k| ((k as f64) * 0.37).sin() + if k % 17 == 0 { 1.0 } else { 0.0 }).collect();
        let reference = direct_form(&tf.b[..=tf.order], &tf.a[..=tf.order], &x);
        let mut f = Tdf2::new(tf);
        for (k, &xk) in x.iter().enumerate() {
            let y = f.step(xk);
            assert!((y - reference[k]).abs() <= 1e-12 * (1.0 + reference[k].abs()), "k={k}");
        }
    }

    #[test]
    fn two_input_is_the_sum_of_two_single_filters() {
        let den = [1.0, 3e-3, 2e-6];
        let t = 1e-4;
        let (nums, a, order) = crate::tustin::tustin_shared(&[&[1.0][..], &[0.5, 1e-3][..]], &den, t).unwrap();
        let mut two = TwoInputTdf2::new(nums[0], nums[1], a, order);
        let mut fu = Tdf2::new(DiscreteTf { b: nums[0], a, order });
        let mut fv = Tdf2::new(DiscreteTf { b: nums[1], a, order });
        for k in 0..300 {
            let u = (k as f64 * 0.1).cos();
            let v = (k as f64 * 0.23).sin();
            let y = two.output(u, v);
            two.commit(u, v, y);
            let expected = fu.step(u) + fv.step(v);
            assert!((y - expected).abs() < 1e-12, "k={k}: {y} vs {expected}");
        }
    }
}
