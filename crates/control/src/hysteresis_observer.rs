//! Eq. (7)–(9): the Bouc-Wen hysteresis observer (HOB) in the force domain, without an algebraic
//! loop (DESIGN §4.5), plus the current-domain advance the anti-windup needs (DESIGN §4.7).
//!
//! With Î = (F − K_h·ĥ)/K_l the observer state obeys dĥ/dF = f/(K_l + K_h·f), so ĥ is integrated
//! over the commanded force with RK4 (F linear over the step, the branch s re-evaluated per stage,
//! the denominator floored at `slope_floor_fraction`·K_l). This module owns no clock and never
//! allocates.

use crate::model::{BoucWenParams, sgn};
use crate::power::FixedPower;

/// The observer's state: ĥ with the force and current it corresponds to.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HobState {
    /// ĥ in A.
    pub h_a: f64,
    /// The force the state was last advanced to, in N.
    pub force_n: f64,
    /// The current the state was last advanced to, in A.
    pub current_a: f64,
}

/// The inverse hysteresis model's output for one commanded force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HobOutput {
    /// ĥ after integrating to the commanded force, in A.
    pub h_a: f64,
    /// Î = (F − K_h·ĥ)/K_l, in A.
    pub current_a: f64,
    /// dÎ/dt = dF/dt / max(K_l + K_h·f(ĥ, sgn(dF·ĥ)), floor), in A/s.
    pub current_rate_a_per_s: f64,
    /// |ĥ|^n (computed for dÎ; reused by the next step).
    pub h_pow_n: f64,
}

/// Eq. (7)–(9) hysteresis observer.
#[derive(Debug, Clone, PartialEq)]
pub struct HysteresisObserver {
    params: BoucWenParams,
    /// |h|^n for this n (the dominant cost: one per RK4 stage, each depending on the last).
    power: FixedPower,
    substeps: u32,
    slope_floor_n_per_a: f64,
    state: HobState,
    /// |state.h_a|^n, kept so that each step's first RK4 stage needs no `powf`.
    state_h_pow_n: f64,
    /// |ĥ| is kept within twice the model's saturation h_sat (the model's own h never exceeds
    /// h_sat; RK4 over a normal step overshoots it by a little, which is left alone): an
    /// integration step that overshoots it far (a demanded force far beyond anything physical,
    /// e.g. a learned correction of huge derivatives) is held there, and one that is not a number
    /// keeps the previous ĥ, so that the observer never runs away to NaN.
    h_bound_a: f64,
}

/// RK4 over `substeps` equal steps of an autonomous, branch-switching ODE dh/dq = g(h, |h|^n, s),
/// s = sgn(Δq·h) re-evaluated at every stage. `h0_pow_n` is |h0|^n, known from the previous step,
/// so the first stage costs no `powf`.
#[inline]
fn rk4_branching(h0: f64, h0_pow_n: f64, power: &FixedPower, delta_q: f64, substeps: u32, g: impl Fn(f64, f64) -> f64) -> f64 {
    if delta_q == 0.0 {
        return h0;
    }
    let step = delta_q / substeps as f64;
    let slope = |h: f64, h_pow_n: f64| g(h_pow_n, sgn(delta_q * h));
    let at = |h: f64| slope(h, power.of(h));
    let mut h = h0;
    for sub in 0..substeps {
        let k1 = if sub == 0 { slope(h, h0_pow_n) } else { at(h) };
        let k2 = at(h + 0.5 * step * k1);
        let k3 = at(h + 0.5 * step * k2);
        let k4 = at(h + step * k3);
        h += step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
    h
}

/// `h` within ±`bound` (NaN: `fallback`).
#[inline]
fn bounded(h: f64, bound: f64, fallback: f64) -> f64 {
    if h.abs() <= bound {
        h
    } else if h.is_nan() {
        fallback
    } else {
        bound.copysign(h)
    }
}

impl HysteresisObserver {
    /// `substeps` RK4 substeps per sample (DESIGN: 2), `slope_floor_fraction` the floor of
    /// K_l + K_h·f as a fraction of K_l (DESIGN: 0.05).
    pub fn new(params: BoucWenParams, substeps: u32, slope_floor_fraction: f64) -> Self {
        Self {
            params,
            power: FixedPower::new(params.n),
            substeps: substeps.max(1),
            slope_floor_n_per_a: slope_floor_fraction * params.k_l_n_per_a,
            state: HobState::default(),
            state_h_pow_n: 0.0,
            h_bound_a: params.h_saturation_a().map_or(f64::INFINITY, |h| 2.0 * h),
        }
    }

    pub fn state(&self) -> HobState {
        self.state
    }

    pub fn set_state(&mut self, state: HobState) {
        self.commit(state);
    }

    pub fn params(&self) -> &BoucWenParams {
        &self.params
    }

    /// dF/dI = K_l + K_h·f, floored, for f(h, s) already computed.
    #[inline]
    fn force_slope(&self, shape: f64) -> f64 {
        (self.params.k_l_n_per_a + self.params.k_h_n_per_a * shape).max(self.slope_floor_n_per_a)
    }

    /// Eq. (7)–(9): the current that produces force `force_n` rising at `force_rate_n_per_s`,
    /// integrating ĥ from the state's force. Does not change the state; see [`Self::commit`].
    #[inline]
    pub fn invert(&self, force_n: f64, force_rate_n_per_s: f64) -> HobOutput {
        let p = &self.params;
        let h_a =
            rk4_branching(self.state.h_a, self.state_h_pow_n, &self.power, force_n - self.state.force_n, self.substeps, |h_pow_n, s| {
                let f = p.shape_from_power(h_pow_n, s);
                f / self.force_slope(f)
            });
        let h_a = bounded(h_a, self.h_bound_a, self.state.h_a);
        let current_a = (force_n - p.k_h_n_per_a * h_a) / p.k_l_n_per_a;
        let h_pow_n = self.power.of(h_a);
        let shape = p.shape_from_power(h_pow_n, sgn(force_rate_n_per_s * h_a));
        let current_rate_a_per_s = force_rate_n_per_s / self.force_slope(shape);
        HobOutput { h_a, current_a, current_rate_a_per_s, h_pow_n }
    }

    /// DESIGN §4.7: advance h by dh/dI = f from the state's current to `current_a` (RK4, same
    /// substeps) and return the state that current really produces.
    #[inline]
    pub fn advance_by_current(&self, current_a: f64) -> HobState {
        let p = &self.params;
        let h_a = rk4_branching(
            self.state.h_a,
            self.state_h_pow_n,
            &self.power,
            current_a - self.state.current_a,
            self.substeps,
            |h_pow_n, s| p.shape_from_power(h_pow_n, s),
        );
        let h_a = bounded(h_a, self.h_bound_a, self.state.h_a);
        HobState { h_a, force_n: p.force_n(current_a, h_a), current_a }
    }

    /// Make `state` the observer's state.
    #[inline]
    pub fn commit(&mut self, state: HobState) {
        self.state_h_pow_n = self.power.of(state.h_a);
        self.state = state;
    }

    /// Make the state produced by [`Self::invert`] (`output`, at force `force_n`) the observer's
    /// state, reusing the |ĥ|^n it already computed.
    #[inline]
    pub fn commit_inverse(&mut self, output: &HobOutput, force_n: f64) {
        self.state = HobState { h_a: output.h_a, force_n, current_a: output.current_a };
        self.state_h_pow_n = output.h_pow_n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The forward Bouc-Wen model driven by current, integrated finely, as the ground truth.
    fn forward_force(p: &BoucWenParams, currents: &[f64]) -> Vec<(f64, f64)> {
        let mut h = 0.0;
        let mut prev = 0.0;
        currents
            .iter()
            .map(|&i| {
                let power = FixedPower::new(p.n);
                h = rk4_branching(h, power.of(h), &power, i - prev, 64, |h_pow_n, s| p.shape_from_power(h_pow_n, s));
                prev = i;
                (p.force_n(i, h), h)
            })
            .collect()
    }

    #[test]
    fn inverse_recovers_the_current_of_the_forward_model() {
        let p = BoucWenParams::TABLE_1;
        let currents: Vec<f64> = (0..4000).map(|k| 1.5 * (k as f64 * 2.0 * std::f64::consts::PI / 1000.0).sin()).collect();
        let forces = forward_force(&p, &currents);
        let mut hob = HysteresisObserver::new(p, 8, 0.05);
        let mut worst: f64 = 0.0;
        for (k, &(force, _)) in forces.iter().enumerate() {
            let out = hob.invert(force, 0.0);
            hob.commit_inverse(&out, force);
            worst = worst.max((out.current_a - currents[k]).abs());
        }
        assert!(worst < 1e-4, "worst current error {worst} A");
    }

    #[test]
    fn advance_by_current_matches_forward_model() {
        let p = BoucWenParams::TABLE_1;
        let hob = HysteresisObserver::new(p, 2, 0.05);
        let st = hob.advance_by_current(0.3);
        let truth = forward_force(&p, &[0.3]);
        // One 0.3 A step with 2 RK4 substeps against 64: within 0.1 % of the swing in h.
        assert!((st.h_a - truth[0].1).abs() < 1e-3 * truth[0].1.abs(), "{} vs {}", st.h_a, truth[0].1);
        assert!((st.force_n - truth[0].0).abs() < 1e-3 * truth[0].0.abs());
        assert_eq!(st.current_a, 0.3);
    }

    proptest! {
        /// DESIGN §2: h stays within h_sat = 1.0635 A whatever the current does.
        #[test]
        fn bouc_wen_state_is_bounded_by_saturation(steps in proptest::collection::vec(-3.0f64..3.0, 1..400)) {
            let p = BoucWenParams::TABLE_1;
            let h_sat = p.h_saturation_a().unwrap();
            let mut hob = HysteresisObserver::new(p, 2, 0.05);
            let mut current = 0.0;
            for di in steps {
                current = (current + di * 0.1f64).clamp(-20.0, 20.0);
                let st = hob.advance_by_current(current);
                prop_assert!(st.h_a.abs() <= h_sat * (1.0 + 1e-3), "h = {} beyond h_sat {}", st.h_a, h_sat);
                hob.commit(st);
            }
        }

        /// The inverse model's output current reproduces the commanded force through the forward
        /// relation F = K_l·Î + K_h·ĥ exactly (the observer has no algebraic loop to leave open),
        /// and ĥ stays within h_sat. Force increments up to 2 mN a sample: five times what a 2 µm,
        /// 100 Hz reference asks of a 10 kHz loop (about 0.4 mN a sample).
        #[test]
        fn inverse_is_consistent_with_force_law(steps in proptest::collection::vec(-2e-3f64..2e-3, 1..2000)) {
            let p = BoucWenParams::TABLE_1;
            let h_sat = p.h_saturation_a().unwrap();
            let mut hob = HysteresisObserver::new(p, 2, 0.05);
            let mut f = 0.0;
            for df in steps {
                f = (f + df).clamp(-0.05, 0.05);
                let out = hob.invert(f, 1.0);
                prop_assert!((p.force_n(out.current_a, out.h_a) - f).abs() < 1e-12);
                prop_assert!(out.current_rate_a_per_s > 0.0);
                prop_assert!(out.h_a.abs() <= h_sat * (1.0 + 1e-3), "h = {}", out.h_a);
                hob.commit_inverse(&out, f);
            }
        }
    }

    #[test]
    fn a_force_far_beyond_anything_physical_leaves_the_state_a_saturated_number() {
        // A learned correction with huge derivatives once asked for this: RK4 over such a step
        // overshoots, and an unbounded ĥ went to NaN and stayed there (the law commanded 0 V
        // for the rest of the run).
        let p = BoucWenParams::TABLE_1;
        let h_sat = p.h_saturation_a().unwrap();
        let mut hob = HysteresisObserver::new(p, 2, 0.05);
        for (force_n, rate) in [(1e3, 1e9), (-1e6, -1e12), (f64::MAX, 0.0)] {
            let out = hob.invert(force_n, rate);
            assert!(out.h_a.is_finite() && out.h_a.abs() <= 2.0 * h_sat, "{force_n} N: h = {}", out.h_a);
            hob.commit_inverse(&out, force_n);
            let st = hob.advance_by_current(-1e9);
            assert!(st.h_a.is_finite() && st.h_a.abs() <= 2.0 * h_sat, "h = {}", st.h_a);
        }
        // And it comes back: a normal force afterwards is followed again.
        hob.set_state(HobState::default());
        let out = hob.invert(1e-3, 0.0);
        assert!(out.h_a.abs() < h_sat);
    }
}
