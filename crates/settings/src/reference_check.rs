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

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn check(peak_v: f64, allow_clamping: bool, bandwidth_hz: Option<f64>, above_bandwidth_fraction: f64, start_m: f64) -> ScenarioCheck {
        ScenarioCheck {
            scenario: "s".into(),
            prediction: Prediction { peak_v, peak_at_s: 0.0125, rms_v: 0.5 * peak_v, bandwidth_hz, above_bandwidth_fraction, start_m },
            limit_v: 10.0,
            allow_clamping,
        }
    }

    #[test]
    fn beyond_the_limit_is_refused_unless_the_scenario_allows_clamping_then_it_warns() {
        let refused = check(12.0, false, None, 0.0, 0.0);
        let why = refused.refusal().expect("refused");
        assert!(why.contains("predicts 12.0 V at t = 0.0125 s, beyond the command limit ±10 V"), "{why}");
        assert!(refused.warnings().is_empty(), "a refusal is not also a warning");
        let clamped = check(12.0, true, None, 0.0, 0.0);
        assert_eq!(clamped.refusal(), None);
        let w = clamped.warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("it will clamp (allow_clamping = true)"), "{w:?}");
        // A model that predicts NaN cannot vouch for the run.
        assert!(check(f64::NAN, false, None, 0.0, 0.0).refusal().is_some());
        // At the limit exactly: allowed (the clamp is ±limit inclusive).
        assert_eq!(check(10.0, false, None, 0.0, 0.0).refusal(), None);
    }

    #[test]
    fn little_headroom_left_for_the_dob_is_a_warning_above_ninety_percent() {
        let w = check(9.5, false, None, 0.0, 0.0).warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("needs 9.5 V of ±10 V, leaving the DOB and the feedback 0.5 V"), "{w:?}");
        assert!(check(0.89 * 10.0, false, None, 0.0, 0.0).warnings().is_empty());
    }

    #[test]
    fn content_above_the_dob_bandwidth_is_a_warning_only_with_a_dob() {
        let w = check(1.0, false, Some(600.0), 0.02, 0.0).warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("2.0 % of the reference (rms) lies above the DOB bandwidth 600 Hz"), "{w:?}");
        assert!(check(1.0, false, Some(600.0), 0.5 * BANDWIDTH_WARNING, 0.0).warnings().is_empty());
        assert!(check(1.0, false, None, 0.5, 0.0).warnings().is_empty(), "no DOB: no bandwidth to compare with");
    }

    #[test]
    fn a_reference_that_starts_off_zero_warns_of_a_step() {
        let w = check(1.0, false, None, 0.0, 1e-6).warnings();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("x_d(0) = 1.0000 µm") && w[0].contains("set fade_in_s > 0"), "{w:?}");
        assert!(check(1.0, false, None, 0.0, 0.1 * START_TOLERANCE_M).warnings().is_empty());
    }

    /// The lab file with its 100 Hz scenario changed by `edit` (a text replacement).
    fn lab_with(edits: &[(&str, &str)]) -> Config {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let mut text = std::fs::read_to_string(&path).unwrap();
        for (from, to) in edits {
            assert!(text.contains(from), "{from}");
            text = text.replacen(from, to, 1);
        }
        crate::parse(&path, &text).unwrap()
    }

    const SINE_100HZ: &str = "{ amplitude_um = 0.2, frequency_hz = 100.0, phase_rad = 0.0 }";

    #[test]
    fn the_lab_scenarios_are_checked_in_file_order_and_a_too_fast_one_is_refused_by_the_model() {
        let config = lab_with(&[]);
        let all = check_scenarios(&config, &config.controller, &[]).unwrap();
        let names: Vec<&str> = all.iter().map(|c| c.scenario.as_str()).collect();
        assert_eq!(names, config.scenarios.iter().map(|s| s.name.as_str()).collect::<Vec<_>>());
        for c in &all {
            assert!(c.refusal().is_none() && c.prediction.peak_v > 0.0 && c.prediction.peak_v < c.limit_v, "{}", c.summary());
        }
        // Fifty times the amplitude at 100 Hz asks far more than ±10 V of the feedforward.
        let fast = lab_with(&[(SINE_100HZ, "{ amplitude_um = 10.0, frequency_hz = 100.0, phase_rad = 0.0 }")]);
        let c = check_scenarios(&fast, &fast.controller, &["100hz".to_owned()]).unwrap();
        assert_eq!(c.len(), 1);
        assert!(c[0].prediction.peak_v > 10.0, "{}", c[0].summary());
        assert!(c[0].refusal().unwrap().starts_with("scenario \"100hz\": the model predicts"));
        // allow_clamping turns the refusal into a warning.
        let allowed = lab_with(&[
            (SINE_100HZ, "{ amplitude_um = 10.0, frequency_hz = 100.0, phase_rad = 0.0 }"),
            ("duration_s = 0.25\n", "duration_s = 0.25\nallow_clamping = true\n"),
        ]);
        let c = check_scenarios(&allowed, &allowed.controller, &["100hz".to_owned()]).unwrap();
        assert!(c[0].refusal().is_none() && c[0].warnings().iter().any(|w| w.contains("it will clamp")), "{:?}", c[0].warnings());
    }

    #[test]
    fn a_cosine_without_a_fade_in_starts_with_a_step() {
        let config = lab_with(&[
            (SINE_100HZ, "{ amplitude_um = 0.2, frequency_hz = 100.0, phase_rad = 1.5707963267948966 }"),
            ("fade_in_s = 0.02\n", "fade_in_s = 0.0\n"),
        ]);
        let c = check_scenarios(&config, &config.controller, &["100hz".to_owned()]).unwrap();
        assert!((c[0].prediction.start_m - 0.2e-6).abs() < 1e-12, "{:?}", c[0].prediction);
        assert!(c[0].warnings().iter().any(|w| w.contains("x_d(0) = 0.2000 µm")), "{:?}", c[0].warnings());
    }
}
