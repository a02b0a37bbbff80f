//! The check before anything moves: for each scenario, the command the controller's model
//! predicts over its whole reference (the HOB feedforward with perfect tracking, unclamped) against
//! the command limit, and what the reference asks of the DOB. `galfenol check-reference`,
//! `galfenol run`, `galfenol experiment` and the daemon all ask here.
//!
//! It computes and words verdicts; it never prints, never exits and never reads a file.

use crate::validate::{Config, Scenario};
use galfenol_control::feasibility::{self, Prediction};
use galfenol_control::{ControlLawError, ControlLawParams};

/// Above this fraction of the limit the check warns that the DOB has little headroom left.
pub const HEADROOM_WARNING: f64 = 0.9;
/// Above this fraction of the reference's rms beyond the DOB bandwidth the check warns.
pub const BANDWIDTH_WARNING: f64 = 0.01;
/// A start further than this from 0 m is a step at t = 0.
pub const START_TOLERANCE_M: f64 = 1e-12;

/// One scenario's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioCheck {
    pub scenario: String,
    pub prediction: Prediction,
    pub limit_v: f64,
    /// The scenario asks to run clamped (`allow_clamping = true`).
    pub allow_clamping: bool,
}

impl ScenarioCheck {
    /// Whether the predicted peak exceeds the limit.
    pub fn exceeds_limit(&self) -> bool {
        self.prediction.peak_v.is_nan() || self.prediction.peak_v > self.limit_v
    }

    /// Why the run must not start, if it must not.
    pub fn refusal(&self) -> Option<String> {
        (self.exceeds_limit() && !self.allow_clamping).then(|| {
            format!(
                "scenario \"{}\": the model predicts {:.1} V at t = {:.4} s, beyond the command limit ±{} V (the feedforward with perfect tracking; lower the amplitude or the speed, or set allow_clamping = true to run it clamped)",
                self.scenario, self.prediction.peak_v, self.prediction.peak_at_s, self.limit_v
            )
        })
    }

    /// What the user should know before it runs.
    pub fn warnings(&self) -> Vec<String> {
        let p = &self.prediction;
        let mut w = Vec::new();
        if self.exceeds_limit() && self.allow_clamping {
            w.push(format!(
                "scenario \"{}\": the model predicts {:.1} V at t = {:.4} s, beyond ±{} V: it will clamp (allow_clamping = true)",
                self.scenario, p.peak_v, p.peak_at_s, self.limit_v
            ));
        } else if !self.exceeds_limit() && p.peak_v > HEADROOM_WARNING * self.limit_v {
            w.push(format!(
                "scenario \"{}\": the feedforward alone needs {:.1} V of ±{} V, leaving the DOB and the feedback {:.1} V",
                self.scenario,
                p.peak_v,
                self.limit_v,
                self.limit_v - p.peak_v
            ));
        }
        if let Some(f_b) = p.bandwidth_hz
            && p.above_bandwidth_fraction > BANDWIDTH_WARNING
        {
            w.push(format!(
                "scenario \"{}\": {:.1} % of the reference (rms) lies above the DOB bandwidth {f_b} Hz: the DOB does not correct it there, only the feedforward tracks it",
                self.scenario,
                100.0 * p.above_bandwidth_fraction
            ));
        }
        if p.start_m.abs() > START_TOLERANCE_M {
            w.push(format!(
                "scenario \"{}\": x_d(0) = {:.4} µm: the stage starts at rest at 0, so the run starts with a step (set fade_in_s > 0)",
                self.scenario,
                p.start_m * 1e6
            ));
        }
        w
    }

    /// One line for every scenario: the predicted peak and where it occurs.
    pub fn summary(&self) -> String {
        let p = &self.prediction;
        let band = match p.bandwidth_hz {
            Some(f) => format!(", {:.2} % above the DOB's {f} Hz", 100.0 * p.above_bandwidth_fraction),
            None => String::new(),
        };
        format!(
            "{}: predicted peak {:.2} V at t = {:.4} s ({:.0} % of ±{} V), rms {:.2} V{band}",
            self.scenario,
            p.peak_v,
            p.peak_at_s,
            100.0 * p.peak_v / self.limit_v,
            self.limit_v,
            p.rms_v
        )
    }
}

/// Check `scenario` against `controller` (its kind decides whether the DOB bandwidth matters).
pub fn check_scenario(controller: &ControlLawParams, scenario: &Scenario) -> Result<ScenarioCheck, ControlLawError> {
    let params = scenario.law_params(*controller);
    let prediction = feasibility::predict(&params, &scenario.reference, scenario.ticks)?;
    Ok(ScenarioCheck {
        scenario: scenario.name.clone(),
        prediction,
        limit_v: controller.command_limit_v,
        allow_clamping: scenario.allow_clamping,
    })
}

/// Check the scenarios of `config` named in `names` (all when empty), in file order.
pub fn check_scenarios(config: &Config, controller: &ControlLawParams, names: &[String]) -> Result<Vec<ScenarioCheck>, ControlLawError> {
    config.scenarios.iter().filter(|s| names.is_empty() || names.contains(&s.name)).map(|s| check_scenario(controller, s)).collect()
}
