//! The daemon's live parameter set as Foxglove parameters, and back: each leaf key of the live
//! tables (`controller.dob.bandwidth_hz`, …) is one parameter with its TOML value; a set becomes
//! the `KEY=VALUE` lines that `galfenol set` sends, validated by the daemon like any other.
//!
//! Pure text conversion: it never talks to the daemon and never validates a value itself (the
//! daemon's refusal, with its key and reason, is what a client sees).

use foxglove::websocket::{Parameter, ParameterValue};
use std::collections::BTreeMap;

/// Every live leaf key of `live_toml` (a `galfenol params` text) with its value, sorted by key: a
/// key the daemon would refuse as "not live" is not offered.
pub fn parameters_of(live_toml: &str) -> Vec<Parameter> {
    galfenol_settings::live::flatten_live(live_toml)
        .into_iter()
        .filter(|(key, _)| galfenol_settings::live::not_live(key).is_none())
        .filter_map(|(key, value)| parameter(key, &value))
        .collect()
}

/// The first parameter of a set that may not change while the daemon runs, with the daemon's
/// reason (`controller.sample_rate_hz: not live: restart needed …`).
pub fn not_live(parameters: &[Parameter]) -> Option<String> {
    parameters.iter().find_map(|p| galfenol_settings::live::not_live(&p.name).map(|why| format!("{}: {why}", p.name)))
}

fn parameter(name: String, v: &toml_edit::Value) -> Option<Parameter> {
    use toml_edit::Value as V;
    Some(match v {
        V::Integer(i) => Parameter::integer(name, *i.value()),
        V::Float(f) => Parameter::float64(name, *f.value()),
        V::Boolean(b) => Parameter::bool(name, *b.value()),
        V::String(s) => Parameter::string(name, s.value().clone()),
        V::Array(a) => {
            let numbers: Option<Vec<f64>> = a.iter().map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64))).collect();
            Parameter::float64_array(name, numbers?)
        }
        _ => Parameter { name, r#type: None, value: Some(ParameterValue::String(v.to_string().trim().to_owned())) },
    })
}

/// The `KEY=VALUE` lines of a set request, or which parameter cannot be one and why.
pub fn assignments(parameters: &[Parameter]) -> Result<Vec<String>, String> {
    parameters
        .iter()
        .map(|p| {
            let value = p.value.as_ref().ok_or_else(|| format!("{}: no value (parameters cannot be deleted)", p.name))?;
            Ok(format!("{}={}", p.name, toml_value(&p.name, value)?))
        })
        .collect()
}

fn toml_value(name: &str, v: &ParameterValue) -> Result<String, String> {
    Ok(match v {
        ParameterValue::Integer(i) => i.to_string(),
        // `{:?}` keeps a float a float (2.0, not 2) and prints it exactly.
        ParameterValue::Float64(f) if f.is_finite() => format!("{f:?}"),
        ParameterValue::Float64(f) => return Err(format!("{name}: {f} is not a finite number")),
        ParameterValue::Bool(b) => b.to_string(),
        ParameterValue::String(s) => toml_edit::Value::from(s.as_str()).to_string().trim().to_owned(),
        ParameterValue::Array(items) => {
            let parts: Result<Vec<String>, String> = items.iter().map(|x| toml_value(name, x)).collect();
            format!("[{}]", parts?.join(", "))
        }
        ParameterValue::Dict(_) => return Err(format!("{name}: a dictionary is not a parameter value here; set its keys one by one")),
    })
}

/// The parameters of `live_toml` named in `names` (all of them for an empty list).
pub fn select(live_toml: &str, names: &[String]) -> Vec<Parameter> {
    let all = parameters_of(live_toml);
    if names.is_empty() {
        return all;
    }
    let by_name: BTreeMap<&str, &Parameter> = all.iter().map(|p| (p.name.as_str(), p)).collect();
    names.iter().filter_map(|n| by_name.get(n.as_str()).map(|p| (*p).clone())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIVE: &str = "[controller]\nkind = \"hobdob\"\nsample_rate_hz = 10000\n[controller.dob]\nbandwidth_hz = 600.0\n[controller.learning]\nenabled = true\n";

    #[test]
    fn each_leaf_key_is_a_parameter_with_its_type() {
        let p = parameters_of(LIVE);
        let names: Vec<&str> = p.iter().map(|p| p.name.as_str()).collect();
        // controller.sample_rate_hz is in the file but not live: not offered.
        assert_eq!(names, ["controller.dob.bandwidth_hz", "controller.kind", "controller.learning.enabled"]);
        assert_eq!(p[0].value, Some(ParameterValue::Float64(600.0)));
        assert_eq!(p[1].value, Some(ParameterValue::String("hobdob".into())));
        assert_eq!(p[2].value, Some(ParameterValue::Bool(true)));
        assert_eq!(select(LIVE, &["controller.kind".into(), "nope".into()]).len(), 1);
        assert!(select(LIVE, &["controller.sample_rate_hz".into()]).is_empty());
    }

    #[test]
    fn a_set_of_a_key_that_is_not_live_is_named_with_the_daemons_reason() {
        let why =
            not_live(&[Parameter::float64("controller.dob.bandwidth_hz", 1.0), Parameter::integer("controller.sample_rate_hz", 5000)])
                .unwrap();
        assert!(why.starts_with("controller.sample_rate_hz: not live: restart needed"), "{why}");
        assert_eq!(not_live(&[Parameter::string("daemon.cpu", "3")]).map(|w| w.starts_with("daemon.cpu: not live")), Some(true));
        assert_eq!(not_live(&[Parameter::float64("controller.dob.bandwidth_hz", 1.0)]), None);
    }

    #[test]
    fn a_set_becomes_the_lines_galfenol_set_sends() {
        let lines = assignments(&[
            Parameter::float64("controller.dob.bandwidth_hz", 450.0),
            Parameter::string("controller.kind", "hob"),
            Parameter::integer("controller.x", 2),
        ])
        .unwrap();
        assert_eq!(lines, ["controller.dob.bandwidth_hz=450.0", "controller.kind=\"hob\"", "controller.x=2"]);
        let e = assignments(&[Parameter::float64("controller.dob.bandwidth_hz", f64::NAN)]).unwrap_err();
        assert!(e.starts_with("controller.dob.bandwidth_hz:"), "{e}");
        assert!(assignments(&[Parameter::empty("controller.kind")]).unwrap_err().contains("no value"));
    }
}
