//! `galfenol check-reference`: the check before anything moves (issue 17), one line per scenario
//! with its predicted peak command and where it occurs, its warnings, and a refusal (exit 2) for
//! a scenario whose peak exceeds the command limit. [`before_running`] is the same check as
//! `galfenol run` and `galfenol experiment` make before they start anything.

use crate::cli::CheckReferenceArgs;
use crate::exit::BadInput;
use galfenol_control::{ControlLawParams, ControllerKind};
use galfenol_settings::Config;
use galfenol_settings::reference_check::{ScenarioCheck, check_scenarios};

pub fn run(args: CheckReferenceArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config.path)?;
    let kind = controller_kind(&config, args.controller.as_deref())?;
    let checks = checks(&config, &ControlLawParams { kind, ..config.controller }, &args.scenarios)?;
    println!(
        "reference check of {} (model feedforward, perfect tracking; command limit ±{} V):",
        args.config.path.display(),
        config.controller.command_limit_v
    );
    let mut refusals = Vec::new();
    for c in &checks {
        let verdict = if c.refusal().is_some() {
            "REFUSED"
        } else if c.exceeds_limit() {
            "clamps (allowed)"
        } else {
            "ok"
        };
        println!("  {} — {verdict}", c.summary());
        for w in c.warnings() {
            println!("    warning: {w}");
        }
        refusals.extend(c.refusal());
    }
    if refusals.is_empty() { Ok(()) } else { Err(BadInput(refusals.join("\n")).into()) }
}

/// The controller `--controller` names, or the file's; an unknown name is bad input.
pub(crate) fn controller_kind(config: &Config, name: Option<&str>) -> Result<ControllerKind, BadInput> {
    match name {
        None => Ok(config.controller.kind),
        Some(name) => ControllerKind::parse_among(name.trim(), &ControllerKind::ALL).map_err(|e| BadInput(format!("--controller: {e}"))),
    }
}

/// The checks of `names` (all when empty); an unknown name is bad input.
fn checks(config: &Config, controller: &ControlLawParams, names: &[String]) -> anyhow::Result<Vec<ScenarioCheck>> {
    if let Some(unknown) = names.iter().find(|n| !config.scenarios.iter().any(|s| &s.name == *n)) {
        return Err(BadInput(format!(
            "--scenario: no scenario named \"{unknown}\" (the file has: {})",
            config.scenarios.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
        ))
        .into());
    }
    Ok(check_scenarios(config, controller, names)?)
}

/// Before `run` or `experiment` starts anything: each scenario's predicted peak and warnings on
/// stderr, and bad input naming every refused scenario.
pub(crate) fn before_running(config: &Config, kind: ControllerKind, names: &[String]) -> anyhow::Result<()> {
    let checks = checks(config, &ControlLawParams { kind, ..config.controller }, names)?;
    let mut refusals = Vec::new();
    for c in &checks {
        eprintln!("reference check: {}", c.summary());
        for w in c.warnings() {
            eprintln!("reference check: warning: {w}");
        }
        refusals.extend(c.refusal());
    }
    if refusals.is_empty() { Ok(()) } else { Err(BadInput(format!("reference check: {}", refusals.join("; "))).into()) }
}
