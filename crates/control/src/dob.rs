//! Eq. (10)–(12): the disturbance observer in Q-loop form (DESIGN §4.3).
//!
//! d̂ = Q·(d_app + G_s⁻¹·e), which equals the paper's Q/(1−Q)·G_s⁻¹·e while nothing saturates.
//! With the default 4th-order Q both Q·G_s⁻¹ and s·Q·G_s⁻¹ are proper, so d̂ and its exact
//! derivative come from two two-input filters over one denominator. The paper's own 2nd-order Q is
//! kept as an option; its derivative then needs a separate filtered differentiator. Filters are
//! discretized here, once, from the configuration; this module never allocates after `new`.

use std::f64::consts::PI;

use crate::filter::{Tdf2, TwoInputTdf2};
use crate::model::MechanicsParams;
use crate::tustin::{ContinuousTf, TustinError, tustin_shared};

/// Which Q filter the observer uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QFilter {
    /// Q(s) = 1/(s²/ω_b² + 2ζ·s/ω_b + 1)², ω_b = 2π·bandwidth (DESIGN default).
    FourthOrder { bandwidth_hz: f64, damping: f64 },
    /// The paper's Q(s) = ω_Q²/(s² + 2ζ·ω_Q·s + ω_Q²), with dd̂ from a filtered derivative
    /// s/(1 + s/ω_d) of d̂.
    PaperSecondOrder { cutoff_hz: f64, damping: f64, derivative_cutoff_hz: f64 },
}

/// Where dd̂ comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Derivative {
    /// [C_a·d_app + C_e·e]/a, exact.
    Exact(TwoInputTdf2),
    /// A filtered differentiator applied to d̂.
    Filtered(Tdf2),
}

/// The disturbance observer's output for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DobOutput {
    /// d̂, the disturbance force estimate in N.
    pub force_n: f64,
    /// dd̂/dt in N/s.
    pub force_rate_n_per_s: f64,
}

/// Eq. (10)–(12) disturbance observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceObserver {
    estimate: TwoInputTdf2,
    derivative: Derivative,
}

fn poly_mul<const A: usize, const B: usize>(a: [f64; A], b: [f64; B]) -> Vec<f64> {
    let mut out = vec![0.0; A + B - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

impl DisturbanceObserver {
    /// Discretize the observer for the nominal mechanics at `period_s`.
    pub fn new(q: QFilter, mechanics: &MechanicsParams, period_s: f64) -> Result<Self, TustinError> {
        let MechanicsParams { b0, a1, a0 } = *mechanics;
        let inverse_plant = [a0 / b0, a1 / b0, 1.0 / b0];
        match q {
            QFilter::FourthOrder { bandwidth_hz, damping } => {
                let w = 2.0 * PI * bandwidth_hz;
                let w4 = w.powi(4);
                let quad = [w * w, 2.0 * damping * w, 1.0];
                let den = poly_mul(quad, quad);
                let q_num = [w4];
                let qg_num = inverse_plant.map(|c| c * w4);
                let sq_num = [0.0, w4];
                let sqg_num = poly_mul([0.0, 1.0], qg_num);
                let (nums, a, order) = tustin_shared(&[&q_num[..], &qg_num[..], &sq_num[..], &sqg_num[..]], &den, period_s)?;
                Ok(Self {
                    estimate: TwoInputTdf2::new(nums[0], nums[1], a, order),
                    derivative: Derivative::Exact(TwoInputTdf2::new(nums[2], nums[3], a, order)),
                })
            }
            QFilter::PaperSecondOrder { cutoff_hz, damping, derivative_cutoff_hz } => {
                let w = 2.0 * PI * cutoff_hz;
                let den = [w * w, 2.0 * damping * w, 1.0];
                let q_num = [w * w];
                let qg_num = inverse_plant.map(|c| c * w * w);
                let (nums, a, order) = tustin_shared(&[&q_num[..], &qg_num[..]], &den, period_s)?;
                let wd = 2.0 * PI * derivative_cutoff_hz;
                let differentiator = ContinuousTf::new(&[0.0, 1.0], &[1.0, 1.0 / wd]).tustin(period_s)?;
                Ok(Self {
                    estimate: TwoInputTdf2::new(nums[0], nums[1], a, order),
                    derivative: Derivative::Filtered(Tdf2::new(differentiator)),
                })
            }
        }
    }

    /// The d̂ filter [B_a·d_app + B_e·e]/a (for tests and analysis).
    pub fn estimate_filter(&self) -> &TwoInputTdf2 {
        &self.estimate
    }

    /// The exact dd̂ filter [C_a·d_app + C_e·e]/a, if the Q filter has one.
    pub fn derivative_filter(&self) -> Option<&TwoInputTdf2> {
        match &self.derivative {
            Derivative::Exact(f) => Some(f),
            Derivative::Filtered(_) => None,
        }
    }

    /// d̂ and dd̂ for tracking error `error_m`, closing the algebraic loop with d_app = d̂:
    /// d̂ = (be0·e + z0)/(1 − ba0). Does not change the state; see [`Self::commit`].
    #[inline]
    pub fn estimate(&self, error_m: f64) -> DobOutput {
        let (ba0, be0) = self.estimate.feedthrough();
        let d_hat = (be0 * error_m + self.estimate.free_response()) / (1.0 - ba0);
        let rate = match &self.derivative {
            Derivative::Exact(f) => f.output(d_hat, error_m),
            Derivative::Filtered(f) => f.output(d_hat),
        };
        DobOutput { force_n: d_hat, force_rate_n_per_s: rate }
    }

    /// Advance both filters with the disturbance force that was really applied (`applied_n`, equal
    /// to d̂ unless back-calculation is on), the error, and the estimate d̂ this sample produced.
    #[inline]
    pub fn commit(&mut self, error_m: f64, estimate_n: f64, applied_n: f64) {
        let y = self.estimate.output(applied_n, error_m);
        self.estimate.commit(applied_n, error_m, y);
        match &mut self.derivative {
            Derivative::Exact(f) => {
                let y = f.output(applied_n, error_m);
                f.commit(applied_n, error_m, y);
            }
            Derivative::Filtered(f) => {
                f.step(estimate_n);
            }
        }
    }

    /// A bumpless start (a new observer taking over from another): the filters preset so that,
    /// for error `error_m`, this observer's next d̂ and dd̂ are `last`'s (the old observer's last
    /// output, with d_app = d̂).
    pub fn preset(&mut self, error_m: f64, last: DobOutput) {
        self.estimate.preset(last.force_n, error_m, last.force_n);
        match &mut self.derivative {
            Derivative::Exact(f) => f.preset(last.force_n, error_m, last.force_rate_n_per_s),
            Derivative::Filtered(f) => f.preset(last.force_n, last.force_rate_n_per_s),
        }
    }

    /// Zero every filter state.
    pub fn reset(&mut self) {
        self.estimate.reset();
        match &mut self.derivative {
            Derivative::Exact(f) => f.reset(),
            Derivative::Filtered(f) => f.reset(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tustin::discrete_response;

    fn close(actual: &[f64], expected: &[f64], rel: f64) {
        for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
            let scale = expected.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!((a - e).abs() <= rel * scale, "coefficient {i}: {a} vs {e}");
        }
    }

    #[test]
    fn coefficients_match_design_check_values_800hz() {
        let dob =
            DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: 800.0, damping: 0.8 }, &MechanicsParams::PAPER, 1e-4).unwrap();
        let (b_a, b_e) = dob.estimate_filter().numerators();
        let (c_a, c_e) = dob.derivative_filter().unwrap().numerators();
        close(dob.estimate_filter().denominator(), &[1.0, -2.55740491394, 2.53734766348, -1.15373191206, 0.203521746109], 1e-10);
        close(b_a, &[0.0018582864737, 0.0074331458948, 0.0111497188422, 0.0074331458948, 0.0018582864737], 1e-10);
        close(b_e, &[23541.0606743, 1975.1865102, -45085.346005, -1932.0088433, 21587.4629976], 1e-10);
        close(c_a, &[37.165729474, 74.331458948, 0.0, -74.331458948, -37.165729474], 1e-10);
        close(c_e, &[470821213.487, -902138696.77, -39071953.535, 902138696.77, -431749259.952], 1e-10);
    }

    #[test]
    fn coefficients_match_design_check_values_600hz() {
        let dob =
            DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, &MechanicsParams::PAPER, 1e-4).unwrap();
        close(dob.estimate_filter().denominator(), &[1.0, -2.8852067752, 3.17889048599, -1.58366973332, 0.301283499142], 1e-10);
        close(dob.estimate_filter().numerators().1, &[8944.88639466, 750.510743183, -17131.0589467, -734.104544221, 8202.57875096], 1e-10);
    }

    /// Every discretized DOB filter against its continuous transfer function: within 0.5 % at 1, 10
    /// and 100 Hz directly; and exactly (1e-9) at the Tustin-warped frequency for 1, 10, 100 and
    /// 1000 Hz. DESIGN §4 fixes Tustin without prewarp, so at 1000 Hz the direct comparison differs by
    /// the frequency warping (2/T·tan(ωT/2) is 3.4 % above ω there), not by a discretization error.
    #[test]
    fn frequency_responses_match_continuous() {
        let t = 1e-4;
        for (fb, zeta) in [(600.0, 0.8), (800.0, 0.8)] {
            let m = MechanicsParams::PAPER;
            let dob = DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: fb, damping: zeta }, &m, t).unwrap();
            let w = 2.0 * PI * fb;
            let quad = [w * w, 2.0 * zeta * w, 1.0];
            let den = poly_mul(quad, quad);
            let w4 = w.powi(4);
            let qg = [m.a0 / m.b0 * w4, m.a1 / m.b0 * w4, w4 / m.b0];
            let continuous = [
                ContinuousTf::new(&[w4], &den),
                ContinuousTf::new(&qg, &den),
                ContinuousTf::new(&[0.0, w4], &den),
                ContinuousTf::new(&poly_mul([0.0, 1.0], qg), &den),
            ];
            let (b_a, b_e) = dob.estimate_filter().numerators();
            let (c_a, c_e) = dob.derivative_filter().unwrap().numerators();
            let a = dob.estimate_filter().denominator();
            for (tf, b) in continuous.iter().zip([b_a, b_e, c_a, c_e]) {
                for f in [1.0, 10.0, 100.0, 1000.0] {
                    let omega = 2.0 * PI * f;
                    let hd = discrete_response(b, a, omega, t);
                    let warped = tf.response(crate::tustin::warped_rad_s(omega, t));
                    assert!((hd - warped).norm() / warped.norm() < 1e-9, "fb {fb} f {f}: {hd} vs {warped}");
                    if f <= 100.0 {
                        let direct = tf.response(omega);
                        assert!((hd - direct).norm() / direct.norm() < 5e-3, "fb {fb} f {f}: {hd} vs {direct}");
                    }
                }
            }
            // DC gains: Q(0) = 1, (Q·G⁻¹)(0) = a0/b0, s·Q(0) = 0.
            let dc = |b: &[f64]| b.iter().sum::<f64>() / a.iter().sum::<f64>();
            assert!((dc(b_a) - 1.0).abs() < 1e-9);
            assert!((dc(b_e) / (m.a0 / m.b0) - 1.0).abs() < 1e-9);
            assert!(dc(c_a).abs() < 1e-9);
        }
    }

    #[test]
    fn paper_second_order_filters_match_continuous() {
        let t = 1e-4;
        let m = MechanicsParams::PAPER;
        let (fq, zeta, fd) = (500.0, 0.8, 2000.0);
        let dob =
            DisturbanceObserver::new(QFilter::PaperSecondOrder { cutoff_hz: fq, damping: zeta, derivative_cutoff_hz: fd }, &m, t).unwrap();
        let w = 2.0 * PI * fq;
        let den = [w * w, 2.0 * zeta * w, 1.0];
        let q = ContinuousTf::new(&[w * w], &den);
        let qg = ContinuousTf::new(&[m.a0 / m.b0 * w * w, m.a1 / m.b0 * w * w, w * w / m.b0], &den);
        let (b_a, b_e) = dob.estimate_filter().numerators();
        let a = dob.estimate_filter().denominator();
        for f in [1.0, 10.0, 100.0, 1000.0] {
            let omega = 2.0 * PI * f;
            for (tf, b) in [(&q, b_a), (&qg, b_e)] {
                let hd = discrete_response(b, a, omega, t);
                let hc = tf.response(crate::tustin::warped_rad_s(omega, t));
                assert!((hd - hc).norm() / hc.norm() < 1e-9, "f {f}");
                if f <= 100.0 {
                    assert!((hd - tf.response(omega)).norm() / tf.response(omega).norm() < 5e-3, "f {f}");
                }
            }
        }
    }

    /// Prints how far each 4th-order filter is from its continuous response at 1000 Hz without the
    /// warping correction (for README.md, "Deviations a user should know"); asserts the warping is the whole difference.
    #[test]
    fn warping_at_1000hz_is_the_only_difference() {
        let t = 1e-4;
        let m = MechanicsParams::PAPER;
        let dob = DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: 800.0, damping: 0.8 }, &m, t).unwrap();
        let w = 2.0 * PI * 800.0;
        let quad = [w * w, 1.6 * w, 1.0];
        let q = ContinuousTf::new(&[w.powi(4)], &poly_mul(quad, quad));
        let omega = 2.0 * PI * 1000.0;
        let (b_a, _) = dob.estimate_filter().numerators();
        let hd = discrete_response(b_a, dob.estimate_filter().denominator(), omega, t);
        let direct = (hd - q.response(omega)).norm() / q.response(omega).norm();
        let warped = (hd - q.response(crate::tustin::warped_rad_s(omega, t))).norm() / hd.norm();
        println!("Q(800 Hz) at 1000 Hz: {:.2} % from continuous, {warped:e} after warping", direct * 100.0);
        assert!(warped < 1e-9);
        assert!(direct > 5e-3, "if this fails the statement about warping in README.md's deviations is stale");
    }

    fn run_loop(dob: &mut DisturbanceObserver, disturbance: impl Fn(f64) -> f64, seconds: f64) -> (f64, f64) {
        // Nominal plant G_s driven by d + d̂ (F = F_ff + d̂ with F_ff = 0): d̂ must converge to −d.
        let t = 1e-4;
        let m = MechanicsParams::PAPER;
        let plant = ContinuousTf::new(&[m.b0], &[m.a0, m.a1, 1.0]).tustin(t).unwrap();
        let mut g = Tdf2::new(plant);
        let mut y = 0.0;
        let mut worst_late: f64 = 0.0;
        let mut last = 0.0;
        let n = (seconds / t) as usize;
        for k in 0..n {
            let e = -y;
            let out = dob.estimate(e);
            dob.commit(e, out.force_n, out.force_n);
            let tk = k as f64 * t;
            y = g.step(disturbance(tk) + out.force_n);
            if tk > seconds * 0.5 {
                worst_late = worst_late.max(y.abs());
            }
            last = out.force_n;
        }
        (worst_late, last)
    }

    #[test]
    fn removes_a_constant_disturbance() {
        let mut dob =
            DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, &MechanicsParams::PAPER, 1e-4).unwrap();
        let d = 0.01; // N: about 3.4 µm open loop
        let (worst, estimate) = run_loop(&mut dob, |_| d, 0.5);
        assert!(worst < 1e-6 * 3.4e-6, "residual {worst} m");
        assert!((estimate + d).abs() < 1e-9, "estimate {estimate} N");
    }

    #[test]
    fn attenuates_a_15hz_disturbance() {
        let mut dob =
            DisturbanceObserver::new(QFilter::FourthOrder { bandwidth_hz: 600.0, damping: 0.8 }, &MechanicsParams::PAPER, 1e-4).unwrap();
        let d = |t: f64| 0.01 * (2.0 * PI * 15.0 * t).sin();
        // Q-loop theory: y = G_s·(1 − Q)·d; with a 4th-order Q at 600 Hz |1 − Q| ≈ 0.08 at 15 Hz.
        let m = MechanicsParams::PAPER;
        let w = 2.0 * PI * 15.0;
        let wb = 2.0 * PI * 600.0;
        let quad = [wb * wb, 2.0 * 0.8 * wb, 1.0];
        let q = ContinuousTf::new(&[wb.powi(4)], &poly_mul(quad, quad)).response(w);
        let g = ContinuousTf::new(&[m.b0], &[m.a0, m.a1, 1.0]).response(w);
        let expected = 0.01 * ((1.0 - q) * g).norm();
        let open_loop = 0.01 * g.norm();
        let (worst, _) = run_loop(&mut dob, d, 1.0);
        assert!(worst < open_loop / 10.0, "residual {worst} m vs open loop {open_loop} m");
        assert!((worst / expected - 1.0).abs() < 0.3, "residual {worst} m vs Q-loop theory {expected} m");
    }

    #[test]
    fn paper_second_order_option_removes_a_constant() {
        let q = QFilter::PaperSecondOrder { cutoff_hz: 500.0, damping: 0.8, derivative_cutoff_hz: 2000.0 };
        let mut dob = DisturbanceObserver::new(q, &MechanicsParams::PAPER, 1e-4).unwrap();
        let (worst, estimate) = run_loop(&mut dob, |_| 0.01, 0.5);
        assert!(worst < 1e-6 * 3.4e-6, "residual {worst} m");
        assert!((estimate + 0.01).abs() < 1e-9, "estimate {estimate} N");
    }
}
