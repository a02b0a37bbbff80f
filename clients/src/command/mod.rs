//! One module per subcommand; `run` dispatches.

mod clear_fault;
mod doctor;
mod experiment;
mod identify;
mod io_check;
mod ipc;
mod loadtest;
mod model;
mod monitor;
mod params;
mod plot;
pub mod record;
mod run;

use crate::cli::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<std::process::ExitCode> {
    let ok = |r: anyhow::Result<()>| r.map(|()| std::process::ExitCode::SUCCESS);
    match cli.command {
        Command::Doctor(args) => doctor::run(args),
        Command::Experiment(args) => ok(experiment::run(args)),
        Command::Model(args) => ok(model::run(args)),
        Command::Identify(args) => ok(identify::run(args)),
        Command::Run(args) => ok(run::run(args)),
        Command::Monitor(args) => ok(monitor::run(args)),
        Command::Record(args) => ok(record::run(args)),
        Command::Plot(args) => ok(plot::run(args)),
        Command::Loadtest(args) => ok(loadtest::run(args)),
        Command::ClearFault(args) => clear_fault::run(args),
        Command::IoCheck(args) => io_check::run(args),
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

/// Create the output directory before any work starts, so a bad path fails fast.
pub(crate) fn prepare_out_dir(dir: &std::path::Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| crate::exit::BadInput(format!("cannot create output directory {}: {e}", dir.display())))?;
    Ok(())
}
