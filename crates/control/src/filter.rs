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

    /// A bumpless start: the state the filter would have after input `x0` and output `y0` held
    /// for ever, with its free response corrected so that the next output for `x0` is exactly
    /// `y0` (for a filter with an integrator, or inputs that were not constant, the steady state
    /// is only approximate; the first output is exact either way).
    pub fn preset(&mut self, x0: f64, y0: f64) {
        let n = self.order;
        for i in (0..n).rev() {
            let next = if i + 1 < n { self.state[i + 1] } else { 0.0 };
            self.state[i] = self.b[i + 1] * x0 - self.a[i + 1] * y0 + next;
        }
        if n > 0 {
            self.state[0] = y0 - self.b[0] * x0;
        }
    }

    /// The state this filter would have after inputs `xs` and outputs `ys` (most recent first;
    /// missing ones count as 0): a new filter taking over continues as if it had produced the old
    /// one's outputs (exact for `order` samples of history).
    pub fn preset_from_history(&mut self, xs: &[f64], ys: &[f64]) {
        let n = self.order;
        let at = |v: &[f64], m: usize| v.get(m).copied().unwrap_or(0.0);
        for i in 0..n {
            self.state[i] = (0..n - i).map(|m| self.b[i + 1 + m] * at(xs, m) - self.a[i + 1 + m] * at(ys, m)).sum();
        }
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

    /// A bumpless start, as [`Tdf2::preset`]: inputs (`u0`, `v0`) and output `y0` held, the next
    /// output for (`u0`, `v0`) exactly `y0`.
    pub fn preset(&mut self, u0: f64, v0: f64, y0: f64) {
        let n = self.order;
        for i in (0..n).rev() {
            let next = if i + 1 < n { self.state[i + 1] } else { 0.0 };
            self.state[i] = self.b_u[i + 1] * u0 + self.b_v[i + 1] * v0 - self.a[i + 1] * y0 + next;
        }
        if n > 0 {
            self.state[0] = y0 - self.b_u[0] * u0 - self.b_v[0] * v0;
        }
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

    #[test]
    fn a_preset_filter_starts_where_it_is_told_and_stays_in_steady_state() {
        // A low-pass (DC gain 1): preset at (x0, y0 = x0) it outputs x0 for ever.
        let tf = ContinuousTf::new(&[1.0], &[1.0, 2.0 * 0.7 / 500.0, 1.0 / (500.0 * 500.0)]).tustin(1e-4).unwrap();
        let mut f = Tdf2::new(tf);
        f.preset(2.5, 2.5);
        for _ in 0..1000 {
            assert!((f.step(2.5) - 2.5).abs() < 1e-9);
        }
        // Any (x0, y0): the first output is y0 exactly.
        f.preset(1.0, -3.0);
        assert_eq!(f.output(1.0), -3.0);
        let mut g = TwoInputTdf2::new(tf.b, tf.b, tf.a, tf.order);
        g.preset(1.0, 2.0, 7.0);
        assert_eq!(g.output(1.0, 2.0), 7.0);
        g.preset(1.0, 0.5, 1.5);
        for _ in 0..1000 {
            let y = g.output(1.0, 0.5);
            assert!((y - 1.5).abs() < 1e-9, "{y}");
            g.commit(1.0, 0.5, y);
        }
    }

    #[test]
    fn a_filter_preset_from_history_continues_the_original() {
        let tf = ContinuousTf::new(&[1.0, 3.0e3], &[1.0, 2.0 * 0.5 / 800.0, 1.0 / (800.0 * 800.0)]).tustin(1e-4).unwrap();
        let x = |k: usize| ((k as f64) * 0.37).sin() + 0.3 * ((k as f64) * 1.7).cos();
        let mut a = Tdf2::new(tf);
        let ys: Vec<f64> = (0..200).map(|k| a.step(x(k))).collect();
        let xs_hist: Vec<f64> = (0..tf.order).map(|m| x(199 - m)).collect();
        let ys_hist: Vec<f64> = (0..tf.order).map(|m| ys[199 - m]).collect();
        let mut b = Tdf2::new(tf);
        b.preset_from_history(&xs_hist, &ys_hist);
        for k in 200..400 {
            let (ya, yb) = (a.step(x(k)), b.step(x(k)));
            assert!((ya - yb).abs() <= 1e-12 * ya.abs().max(1.0), "tick {k}: {ya} vs {yb}");
        }
    }
}
