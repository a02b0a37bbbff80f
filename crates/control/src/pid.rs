//! The `pid` baseline (DESIGN §4.8): feedback only,
//! C(s) = K_c (s + z1)(s + z2) / (s (1 + s/ω_p)), discretized with Tustin.
//!
//! Anti-windup by feeding back the clamped command: with C(z) = B(z⁻¹)/A(z⁻¹), A monic, the filter
//! runs as u = B·e + (1 − A)·u_c, which equals B/A·e whenever nothing clamps and keeps the integrator
//! from winding up when the DAC saturates. Allocation-free; knows nothing of the plant.

use std::f64::consts::PI;

use crate::filter::Tdf2;
use crate::tustin::{ContinuousTf, TustinError};

/// Parameters of the PID baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidParams {
    /// K_c in V/m.
    pub gain_v_per_m: f64,
    /// First zero in rad/s.
    pub zero1_rad_s: f64,
    /// Second zero in rad/s.
    pub zero2_rad_s: f64,
    /// Roll-off pole in Hz.
    pub rolloff_hz: f64,
}

impl PidParams {
    /// DESIGN §4.8: K_c = 1.464e4 V/m, zeros at 130.03 and 666.7 rad/s, roll-off at 1 kHz.
    pub const DESIGN: Self = Self { gain_v_per_m: 1.464e4, zero1_rad_s: 130.03, zero2_rad_s: 666.7, rolloff_hz: 1000.0 };

    /// The continuous C(s).
    pub fn continuous(&self) -> ContinuousTf {
        let (z1, z2) = (self.zero1_rad_s, self.zero2_rad_s);
        let k = self.gain_v_per_m;
        ContinuousTf::new(&[k * z1 * z2, k * (z1 + z2), k], &[0.0, 1.0, 1.0 / (2.0 * PI * self.rolloff_hz)])
    }
}

/// The discretized PID baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pid {
    filter: Tdf2,
}

impl Pid {
    pub fn new(params: &PidParams, period_s: f64) -> Result<Self, TustinError> {
        Ok(Self { filter: Tdf2::new(params.continuous().tustin(period_s)?) })
    }

    /// The command for tracking error `error_m`, before any clamp.
    #[inline]
    pub fn command(&self, error_m: f64) -> f64 {
        self.filter.output(error_m)
    }

    /// Advance with the error and the command that was really applied (after the clamp).
    #[inline]
    pub fn commit(&mut self, error_m: f64, applied_v: f64) {
        self.filter.commit(error_m, applied_v);
    }

    pub fn reset(&mut self) {
        self.filter.reset();
    }

    /// A bumpless start from what happened: the filter put where it would be had it seen the
    /// errors `errors_m` and commanded `commands_v` (most recent first), the integrator holding
    /// the command the stage has now.
    pub fn preset_from_history(&mut self, errors_m: &[f64], commands_v: &[f64]) {
        self.filter.preset_from_history(errors_m, commands_v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tustin::warped_rad_s;

    #[test]
    fn frequency_response_matches_continuous() {
        let t = 1e-4;
        let c = PidParams::DESIGN.continuous();
        let d = c.tustin(t).unwrap();
        for f in [1.0, 10.0, 100.0, 1000.0] {
            let w = 2.0 * PI * f;
            let hd = d.response(w, t);
            assert!((hd - c.response(warped_rad_s(w, t))).norm() / hd.norm() < 1e-9);
            if f <= 100.0 {
                assert!((hd - c.response(w)).norm() / hd.norm() < 5e-3, "f {f}");
            }
        }
    }

    #[test]
    fn integrates_a_constant_error() {
        let mut pid = Pid::new(&PidParams::DESIGN, 1e-4).unwrap();
        let mut last = 0.0;
        for k in 0..1000 {
            let u = pid.command(1e-6);
            pid.commit(1e-6, u);
            if k > 10 {
                assert!(u > last, "integral action must keep growing");
            }
            last = u;
        }
    }

    /// Samples until the command leaves the +10 V limit after the error reverses, following a long
    /// saturation; `protect` chooses whether the clamped command is fed back.
    fn samples_to_leave_saturation(protect: bool) -> usize {
        let mut pid = Pid::new(&PidParams::DESIGN, 1e-4).unwrap();
        for _ in 0..10_000 {
            let u = pid.command(1e-3);
            pid.commit(1e-3, if protect { u.clamp(-10.0, 10.0) } else { u });
        }
        for k in 0..100_000 {
            let u = pid.command(-1e-3);
            pid.commit(-1e-3, if protect { u.clamp(-10.0, 10.0) } else { u });
            if u < 10.0 {
                return k;
            }
        }
        usize::MAX
    }

    #[test]
    fn clamped_command_does_not_wind_up() {
        let protected = samples_to_leave_saturation(true);
        let unprotected = samples_to_leave_saturation(false);
        assert!(protected < 20, "left saturation after {protected} samples");
        assert!(unprotected > 1000, "the unprotected filter should wind up ({unprotected})");
    }
}
