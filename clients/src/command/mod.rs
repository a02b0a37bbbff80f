//! One module per subcommand; `run` dispatches.

mod chaos;
mod check_reference;
mod clear_fault;
mod doctor;
mod experiment;
mod frf;
mod identify;
mod io_check;
mod ipc;
mod loadtest;
mod model;
mod monitor;
pub mod params;
mod plot;
pub mod record;
mod remote;
mod run;

use crate::cli::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<std::process::ExitCode> {
    let ok = |r: anyhow::Result<()>| r.map(|()| std::process::ExitCode::SUCCESS);
    match cli.command {
        Command::Doctor(args) => doctor::run(args),
        Command::Experiment(args) => ok(experiment::run(args)),
        Command::Model(args) => ok(model::run(args)),
        Command::Identify(args) => ok(identify::run(args)),
        Command::Frf(args) => ok(frf::run(args)),
        Command::CheckReference(args) => ok(check_reference::run(args)),
        Command::Run(args) => ok(run::run(args)),
        Command::Monitor(args) => ok(monitor::run(args)),
        Command::Record(args) => ok(record::run(args)),
        Command::Foxglove(_) | Command::Bridge(_) => remote::run(),
        Command::Plot(args) => ok(plot::run(args)),
        Command::Loadtest(args) => ok(loadtest::run(args)),
        Command::ClearFault(args) => clear_fault::run(args),
        Command::IoCheck(args) => io_check::run(args),
        Command::Chaos(args) => chaos::run(args),
        Command::Params(args) => params::params(args),
        Command::Set(args) => params::set(args),
        Command::Apply(args) => params::apply(args),
        Command::Switch(args) => params::switch(args),
    }
}

/// Load a configuration, marking its errors as bad input.
pub(crate) fn load_config(path: &std::path::Path) -> anyhow::Result<galfenol_settings::Config> {
    Ok(galfenol_settings::load(path)?)
}

/// Load a configuration and, if `model` names one, replace its `[model]` tables with the file's
/// (checked by the configuration's own validator: a wrong key or value names the file and key).
pub(crate) fn load_config_with_model(path: &std::path::Path, model: Option<&std::path::Path>) -> anyhow::Result<galfenol_settings::Config> {
    load_config_with(path, model, false)
}

/// [`load_config_with_model`], and with `no_learning` `[controller.learning]` turned off and the
/// whole re-validated, as the daemon's `--no-learning` does it (the DOB gets its own bandwidth
/// back).
pub(crate) fn load_config_with(
    path: &std::path::Path,
    model: Option<&std::path::Path>,
    no_learning: bool,
) -> anyhow::Result<galfenol_settings::Config> {
    let config = load_config(path)?;
    let no_learning = no_learning && config.controller.learning.is_some();
    if model.is_none() && !no_learning {
        return Ok(config);
    }
    let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
    let mut live = galfenol_settings::live::LiveConfig::new(text, config);
    if let Some(model) = model {
        let bad = |reason: String| crate::exit::BadInput(format!("--model {}: {reason}", model.display()));
        let model_text = std::fs::read_to_string(model).map_err(|e| bad(format!("cannot read: {e}")))?;
        let table: toml_edit::DocumentMut = model_text.parse().map_err(|e| bad(format!("not valid TOML: {e}")))?;
        if let Some((key, _)) = table.iter().find(|(k, _)| *k != "model") {
            return Err(bad(format!(
                "`{key}` does not belong in a model file (only [model.amplifier], [model.hysteresis], [model.mechanics])"
            ))
            .into());
        }
        live = live
            .apply(model, &model_text)
            .map_err(|refused| bad(refused.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")))?;
    }
    if no_learning {
        live = live.set(&["controller.learning.enabled=false".to_owned()]).map_err(|refused| {
            crate::exit::BadInput(format!("--no-learning: {}", refused.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")))
        })?;
    }
    Ok(live.config)
}

/// Create the output directory before any work starts, so a bad path fails fast.
pub(crate) fn prepare_out_dir(dir: &std::path::Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| crate::exit::BadInput(format!("cannot create output directory {}: {e}", dir.display())))?;
    Ok(())
}
