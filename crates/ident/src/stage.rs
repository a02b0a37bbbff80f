//! The Bouc-Wen hysteresis and the stage mechanics from the measured current and displacement, by
//! output error (DESIGN §10): the model F = K_l·I + K_h·h(I), G_s = b0/(s² + a1·s + a0) is
//! simulated from the measured current and (K_l, K_h, β, γ, n, a1, a0) minimize the squared
//! difference between its displacement and the measured one (Levenberg-Marquardt, the
//! `levenberg-marquardt` crate), started from the configured model. b0 and α are held: they are
//! the chain's two free scales (force is never measured; Bouc-Wen's h can be rescaled).
//!
//! The simulation: h follows dh/dI = f(h, sgn(dI·h)) (rate-independent) along the current,
//! linear between samples, by RK4 in I (two substeps, like the observer); the mechanics are
//! discretized exactly for a force linear between samples (first-order hold, a 4×4 matrix
//! exponential). Intervals: 95 %, from the Gauss-Newton covariance s²·(JᵀJ)⁻¹ at the optimum;
//! they assume white residuals, so an unmodeled resonance makes them optimistic. Pure math.

use crate::Estimate;
use galfenol_control::model::{BoucWenParams, MechanicsParams, sgn};
use galfenol_control::power::FixedPower;
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
use nalgebra::{DMatrix, Dyn, Matrix4, OMatrix, OVector, U7, Vector2};

/// The part of the model this fit is about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageModel {
    pub hysteresis: BoucWenParams,
    pub mechanics: MechanicsParams,
}

/// The fitted parameters, in the order of [`PARAMETER_NAMES`].
pub const PARAMETERS: usize = 7;
/// Names as in the configuration's `[model.hysteresis]` and `[model.mechanics]` tables.
pub const PARAMETER_NAMES: [&str; PARAMETERS] = ["k_l_n_per_a", "k_h_n_per_a", "beta", "gamma", "n", "a1", "a0"];

impl StageModel {
    fn parameters(&self) -> [f64; PARAMETERS] {
        let (h, m) = (&self.hysteresis, &self.mechanics);
        [h.k_l_n_per_a, h.k_h_n_per_a, h.beta, h.gamma, h.n, m.a1, m.a0]
    }

    fn with_parameters(&self, p: &[f64; PARAMETERS]) -> Self {
        Self {
            hysteresis: BoucWenParams {
                k_l_n_per_a: p[0],
                k_h_n_per_a: p[1],
                beta: p[2],
                gamma: p[3],
                n: p[4],
                alpha: self.hysteresis.alpha,
            },
            mechanics: MechanicsParams { a1: p[5], a0: p[6], b0: self.mechanics.b0 },
        }
    }
}

/// The fit's result.
#[derive(Debug, Clone, PartialEq)]
pub struct StageFit {
    pub model: StageModel,
    /// Per parameter, in the order of [`PARAMETER_NAMES`].
    pub estimates: [Estimate; PARAMETERS],
    /// rms of y − x_model over the fitted samples, m.
    pub residual_rms_m: f64,
    pub samples: usize,
    pub evaluations: usize,
    /// Why the optimizer stopped (its own words).
    pub termination: String,
    /// Correlation of the parameter estimates (|ρ| near 1: the data cannot tell them apart).
    pub correlation: [[f64; PARAMETERS]; PARAMETERS],
}

/// Why the fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    #[error("the record's current and displacement differ in length ({current} vs {displacement})")]
    Lengths { current: usize, displacement: usize },
    #[error("too few samples to fit ({0})")]
    TooFew(usize),
    #[error("the optimizer failed: {0}")]
    Optimizer(String),
}

/// Simulate the model's displacement x(t_k) from the current samples I(t_k), from rest. Writes one
/// value per sample into `out`. Returns false if the simulation left the finite numbers.
pub fn simulate(model: &StageModel, current_a: &[f64], period_s: f64, out: &mut [f64]) -> bool {
    let bw = model.hysteresis;
    let power = FixedPower::new(bw.n);
    let (phi, gamma_0, gamma_1) = foh(&model.mechanics, period_s);
    let mut h = 0.0;
    let mut s = Vector2::zeros();
    let Some(&first) = current_a.first() else { return true };
    let mut force = bw.force_n(first, 0.0);
    for k in 0..current_a.len() {
        out[k] = s[0];
        let Some(&next) = current_a.get(k + 1) else { break };
        let di = next - current_a[k];
        if di != 0.0 {
            // RK4 in I, two substeps; the branch s = sgn(dI·h) re-evaluated per stage.
            let step = 0.5 * di;
            let slope = |h: f64| bw.shape_from_power(power.of(h), sgn(di * h));
            for _ in 0..2 {
                let k1 = slope(h);
                let k2 = slope(h + 0.5 * step * k1);
                let k3 = slope(h + 0.5 * step * k2);
                let k4 = slope(h + step * k3);
                h += step / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
        }
        let next_force = bw.force_n(next, h);
        s = phi * s + gamma_0 * force + gamma_1 * (next_force - force);
        force = next_force;
        if !s[0].is_finite() {
            return false;
        }
    }
    true
}

/// Exact discretization of G_s for a force linear over each period: x[k+1] = Φ·x[k] + Γ0·F[k] +
/// Γ1·(F[k+1] − F[k]), from exp of the augmented 4×4 system.
fn foh(m: &MechanicsParams, period_s: f64) -> (nalgebra::Matrix2<f64>, Vector2<f64>, Vector2<f64>) {
    let t = period_s;
    #[rustfmt::skip]
    let augmented = Matrix4::new(
        0.0, 1.0, 0.0, 0.0,
        -m.a0, -m.a1, m.b0, 0.0,
        0.0, 0.0, 0.0, 1.0 / t,
        0.0, 0.0, 0.0, 0.0,
    ) * t;
    let e = augmented.exp();
    (e.fixed_view::<2, 2>(0, 0).into_owned(), e.fixed_view::<2, 1>(0, 2).into_owned(), e.fixed_view::<2, 1>(0, 3).into_owned())
}

/// The output-error problem, parameters scaled by their start values (all near 1).
struct OutputError<'a> {
    start: StageModel,
    scale: [f64; PARAMETERS],
    p: OVector<f64, U7>,
    current_a: &'a [f64],
    displacement_m: &'a [f64],
    /// The samples that count (a residual each).
    rows: &'a [usize],
    period_s: f64,
    threads: usize,
}

/// Residuals are in nm, so that the optimizer's tolerances see numbers near 1.
const RESIDUAL_UNIT_M: f64 = 1e-9;
/// A trial whose simulation diverged gets this residual everywhere (a rejected step, not a stop).
const DIVERGED_NM: f64 = 1e6;

impl OutputError<'_> {
    fn model_at(&self, p: &OVector<f64, U7>) -> StageModel {
        let mut raw = [0.0; PARAMETERS];
        for i in 0..PARAMETERS {
            raw[i] = p[i] * self.scale[i];
        }
        self.start.with_parameters(&raw)
    }

    fn residuals_at(&self, p: &OVector<f64, U7>, buffer: &mut [f64]) -> Vec<f64> {
        let model = self.model_at(p);
        let valid = model.hysteresis.n > 0.05 && model.mechanics.a0 > 0.0 && model.mechanics.a1 > 0.0;
        if !valid || !simulate(&model, self.current_a, self.period_s, buffer) {
            return vec![DIVERGED_NM; self.rows.len()];
        }
        self.rows.iter().map(|&k| (self.displacement_m[k] - buffer[k]) / RESIDUAL_UNIT_M).collect()
    }
}

impl LeastSquaresProblem<f64, Dyn, U7> for OutputError<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, U7>;
    type ParameterStorage = Owned<f64, U7>;

    fn set_params(&mut self, x: &OVector<f64, U7>) {
        self.p.copy_from(x);
    }

    fn params(&self) -> OVector<f64, U7> {
        self.p
    }

    fn residuals(&self) -> Option<OVector<f64, Dyn>> {
        let mut buffer = vec![0.0; self.current_a.len()];
        Some(OVector::<f64, Dyn>::from_vec(self.residuals_at(&self.p, &mut buffer)))
    }

    /// Forward differences, the columns computed on `threads` threads.
    fn jacobian(&self) -> Option<OMatrix<f64, Dyn, U7>> {
        let base = self.residuals_at(&self.p, &mut vec![0.0; self.current_a.len()]);
        let columns: Vec<Vec<f64>> = std::thread::scope(|scope| {
            let chunks: Vec<Vec<usize>> = (0..self.threads).map(|t| (t..PARAMETERS).step_by(self.threads).collect()).collect();
            let handles: Vec<_> = chunks
                .into_iter()
                .map(|cols| {
                    let base = &base;
                    scope.spawn(move || {
                        let mut buffer = vec![0.0; self.current_a.len()];
                        cols.into_iter()
                            .map(|j| {
                                let step = 1e-6;
                                let mut p = self.p;
                                p[j] += step;
                                let r = self.residuals_at(&p, &mut buffer);
                                (j, r.iter().zip(base).map(|(a, b)| (a - b) / step).collect::<Vec<f64>>())
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            let mut out = vec![Vec::new(); PARAMETERS];
            for h in handles {
                for (j, c) in h.join().expect("a Jacobian thread panicked") {
                    out[j] = c;
                }
            }
            out
        });
        let m = self.rows.len();
        Some(OMatrix::<f64, Dyn, U7>::from_fn(m, |i, j| columns[j][i]))
    }
}

/// Fit from `start` on the samples in `ranges`, using up to `threads` threads for the Jacobian.
pub fn fit_stage(
    start: StageModel,
    current_a: &[f64],
    displacement_m: &[f64],
    period_s: f64,
    ranges: &[std::ops::Range<usize>],
    threads: usize,
) -> Result<StageFit, StageError> {
    if current_a.len() != displacement_m.len() {
        return Err(StageError::Lengths { current: current_a.len(), displacement: displacement_m.len() });
    }
    let rows: Vec<usize> = ranges.iter().flat_map(|r| r.start..r.end.min(current_a.len())).collect();
    if rows.len() < 10 * PARAMETERS {
        return Err(StageError::TooFew(rows.len()));
    }
    let scale = start.parameters();
    let problem = OutputError {
        start,
        scale,
        p: OVector::<f64, U7>::repeat(1.0),
        current_a,
        displacement_m,
        rows: &rows,
        period_s,
        threads: threads.clamp(1, PARAMETERS),
    };
    let (problem, report) = LevenbergMarquardt::new().with_patience(60).minimize(problem);
    if !report.termination.was_successful() {
        return Err(StageError::Optimizer(format!("{:?}", report.termination)));
    }
    let model = problem.model_at(&problem.p);
    let residuals = problem.residuals().expect("always some");
    let m = rows.len();
    let rss_nm2 = residuals.norm_squared();
    let jac = problem.jacobian().expect("always some");
    let jtj = jac.transpose() * &jac;
    let s2 = rss_nm2 / (m - PARAMETERS) as f64;
    let cov = DMatrix::from_iterator(PARAMETERS, PARAMETERS, jtj.iter().copied())
        .try_inverse()
        .map(|inv| inv * s2)
        .unwrap_or_else(|| DMatrix::from_element(PARAMETERS, PARAMETERS, f64::INFINITY));
    let values = model.parameters();
    let mut estimates = [Estimate::new(0.0, 0.0); PARAMETERS];
    let mut correlation = [[0.0; PARAMETERS]; PARAMETERS];
    for i in 0..PARAMETERS {
        // Scaled parameter p_i = θ_i/θ0_i: var(θ_i) = θ0_i²·var(p_i).
        estimates[i] = Estimate::new(values[i], cov[(i, i)] * scale[i] * scale[i]);
        for j in 0..PARAMETERS {
            correlation[i][j] = cov[(i, j)] / (cov[(i, i)] * cov[(j, j)]).sqrt();
        }
    }
    Ok(StageFit {
        model,
        estimates,
        residual_rms_m: (rss_nm2 / m as f64).sqrt() * RESIDUAL_UNIT_M,
        samples: m,
        evaluations: report.number_of_evaluations,
        termination: format!("{:?}", report.termination),
        correlation,
    })
}

#[cfg(test)]
#[allow(clippy::single_range_in_vec_init)] // one stretch of samples, as the API takes several
mod tests {
    use super::*;
    use galfenol_control::NominalModel;
    use galfenol_control::model::AmplifierParams;
    use galfenol_twin::{Twin, TwinParams};

    fn table_1() -> StageModel {
        StageModel { hysteresis: BoucWenParams::TABLE_1, mechanics: MechanicsParams::PAPER }
    }

    /// Drive a nominal twin (τ = 0: the current is K1·u exactly at the samples, linear in between
    /// when u is a ramp) and compare with the simulation.
    #[test]
    fn the_simulation_agrees_with_the_twin_on_a_smooth_current() {
        let model = NominalModel {
            amplifier: AmplifierParams { gain_a_per_v: 0.2, time_constant_s: 1.5e-3 },
            hysteresis: BoucWenParams::TABLE_1,
            mechanics: MechanicsParams::PAPER,
        };
        let mut twin = Twin::new(TwinParams::nominal(&model, 1e-4, 10.0)).unwrap();
        let n = 20_000;
        let mut current = Vec::with_capacity(n);
        let mut twin_x = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 * 1e-4;
            current.push(twin.measurement().current_a);
            twin_x.push(twin.stage_displacement_m());
            twin.advance(8.0 * (2.0 * std::f64::consts::PI * 2.0 * t).sin() * (1.0 - (-t / 0.1).exp()));
        }
        let mut x = vec![0.0; n];
        assert!(simulate(&table_1(), &current, 1e-4, &mut x));
        let peak = twin_x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = x.iter().zip(&twin_x).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 2e-4 * peak, "worst {worst:e} of peak {peak:e}");
    }

    #[test]
    fn the_fit_recovers_the_model_from_noise_free_data() {
        // Data from a known model; start 5–10 % away from it.
        let truth = StageModel {
            hysteresis: BoucWenParams { k_l_n_per_a: 0.0072, k_h_n_per_a: 0.0081, alpha: -0.45, beta: 0.33, gamma: -0.10, n: 1.18 },
            mechanics: MechanicsParams { b0: 32.95, a1: 820.0, a0: 1.0e5 },
        };
        let t = 1e-4;
        let n = 30_000;
        let current: Vec<f64> = (0..n)
            .map(|k| {
                let s = k as f64 * t;
                let envelope = 1.8 * (-s / 2.0).exp();
                envelope * (2.0 * std::f64::consts::PI * s).sin()
                    + 0.15 * (2.0 * std::f64::consts::PI * 37.0 * s).sin()
                    + 0.05 * (2.0 * std::f64::consts::PI * 161.0 * s).sin()
            })
            .collect();
        let mut y = vec![0.0; n];
        assert!(simulate(&truth, &current, t, &mut y));
        let fit = fit_stage(table_1(), &current, &y, t, &[0..n], 2).unwrap();
        let want = truth.parameters();
        for (i, e) in fit.estimates.iter().enumerate() {
            assert!((e.value / want[i] - 1.0).abs() < 1e-4, "{} = {} (truth {}) {fit:?}", PARAMETER_NAMES[i], e.value, want[i]);
        }
        assert!(fit.residual_rms_m < 1e-13, "{}", fit.residual_rms_m);
    }
}
