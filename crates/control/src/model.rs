//! The physical models of the stage (DESIGN §3): amplifier, Bouc-Wen hysteresis, mechanics.
//!
//! Shared by the controller (its nominal model) and the digital twin (the "true" stage), so the two
//! can never disagree on what a parameter means. Parameters only and the Bouc-Wen shape function;
//! no state, no integration policy.

/// Eq. (2): power amplifier G_p(s) = K1 / (1 + τ s), command voltage to galfenol current.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AmplifierParams {
    /// K1, amplifier gain in A/V.
    pub gain_a_per_v: f64,
    /// τ, amplifier time constant in s.
    pub time_constant_s: f64,
}

/// Eq. (5) with Table 1: F = K_l·I + K_h·h, dh/dt = f(h, s)·dI/dt,
/// f(h, s) = α − (β·s + γ)|h|^n, s = sgn(dI/dt · h) (DESIGN §2: |h|^n, not |ḣ|^n).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoucWenParams {
    /// K_l, linear force coefficient in N/A.
    pub k_l_n_per_a: f64,
    /// K_h, hysteresis force coefficient in N/A.
    pub k_h_n_per_a: f64,
    /// α (dimensionless); negative in Table 1, still a bounded loop (DESIGN §2).
    pub alpha: f64,
    /// β (A^-n).
    pub beta: f64,
    /// γ (A^-n).
    pub gamma: f64,
    /// n, the Bouc-Wen exponent (dimensionless, > 0).
    pub n: f64,
}

/// Eq. (13): stage mechanics G_s(s) = b0 / (s² + a1·s + a0), force in N to displacement in m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MechanicsParams {
    /// b0 in m/(N·s²).
    pub b0: f64,
    /// a1 in 1/s.
    pub a1: f64,
    /// a0 in 1/s².
    pub a0: f64,
}

/// Everything the controller believes about the stage (DESIGN §3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalModel {
    pub amplifier: AmplifierParams,
    pub hysteresis: BoucWenParams,
    pub mechanics: MechanicsParams,
}

impl AmplifierParams {
    /// Table values of the paper: K1 = 0.2 A/V, τ = 1.5 ms.
    pub const PAPER: Self = Self { gain_a_per_v: 0.2, time_constant_s: 1.5e-3 };
}

impl MechanicsParams {
    /// Eq. (13) of the paper: b0 = 32.95, a1 = 866, a0 = 9.57e4.
    pub const PAPER: Self = Self { b0: 32.95, a1: 866.0, a0: 9.57e4 };

    /// DC gain of G_s in m/N.
    pub fn dc_gain_m_per_n(&self) -> f64 {
        self.b0 / self.a0
    }
}

impl NominalModel {
    /// The paper's nominal model (Table 1, eqs. 2 and 13).
    pub const PAPER: Self =
        Self { amplifier: AmplifierParams::PAPER, hysteresis: BoucWenParams::TABLE_1, mechanics: MechanicsParams::PAPER };
}

/// |x|^n.
#[inline]
pub fn abs_pow(x: f64, n: f64) -> f64 {
    x.abs().powf(n)
}

/// sgn with the convention sgn(0) := −1 (DESIGN §2; harmless because h = 0 zeroes |h|^n and
/// dI = 0 zeroes ḣ).
#[inline]
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 { 1.0 } else { -1.0 }
}

impl BoucWenParams {
    /// Table 1 of the paper.
    pub const TABLE_1: Self = Self { k_l_n_per_a: 0.0069, k_h_n_per_a: 0.0085, alpha: -0.45, beta: 0.31, gamma: -0.11, n: 1.12 };

    /// Eq. (5): f(h, s) = α − (β·s + γ)|h|^n, the slope dh/dI on the branch selected by s.
    #[inline]
    pub fn shape(&self, h_a: f64, s: f64) -> f64 {
        self.shape_from_power(abs_pow(h_a, self.n), s)
    }

    /// f(h, s) given |h|^n already computed (the expensive part).
    #[inline]
    pub fn shape_from_power(&self, h_pow_n: f64, s: f64) -> f64 {
        self.alpha - (self.beta * s + self.gamma) * h_pow_n
    }

    /// Saturation of h: h_sat = (|α| / (β − γ))^(1/n) (DESIGN §2: 1.0635 A for Table 1).
    /// `None` when β ≤ γ (the loop does not close and h is unbounded).
    pub fn h_saturation_a(&self) -> Option<f64> {
        let denom = self.beta - self.gamma;
        (denom > 0.0).then(|| (self.alpha.abs() / denom).powf(1.0 / self.n))
    }

    /// Force F = K_l·I + K_h·h in N.
    #[inline]
    pub fn force_n(&self, current_a: f64, h_a: f64) -> f64 {
        self.k_l_n_per_a * current_a + self.k_h_n_per_a * h_a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_1_saturation_matches_design() {
        let h_sat = BoucWenParams::TABLE_1.h_saturation_a().unwrap();
        assert!((h_sat - 1.0635).abs() < 5e-5, "h_sat = {h_sat}");
    }

    #[test]
    fn force_slope_range_matches_design() {
        // DESIGN §2: dF/dI = K_l + K_h·f(h) runs from 0.00125 N/A just after a reversal to
        // 0.0069 N/A on the saturated branch.
        let p = BoucWenParams::TABLE_1;
        let h_sat = p.h_saturation_a().unwrap();
        let saturated = p.k_l_n_per_a + p.k_h_n_per_a * p.shape(h_sat, -1.0);
        let reversal = p.k_l_n_per_a + p.k_h_n_per_a * p.shape(h_sat, 1.0);
        assert!((saturated - 0.0069).abs() < 1e-6, "saturated slope {saturated}");
        assert!((reversal - 0.00125).abs() < 1e-5, "reversal slope {reversal}");
    }

    #[test]
    fn sign_of_zero_is_negative() {
        assert_eq!(sgn(0.0), -1.0);
        assert_eq!(sgn(1e-300), 1.0);
        assert_eq!(sgn(-2.0), -1.0);
    }

    #[test]
    fn mechanics_dc_gain() {
        assert!((MechanicsParams::PAPER.dc_gain_m_per_n() - 3.443e-4).abs() < 1e-7);
    }
}
