//! One module per subcommand; `run` dispatches.

mod experiment;
mod ipc;
mod model;
pub mod monitor;
mod plot;
pub mod record;
mod run;

use crate::cli::{Cli, Command};

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Experiment(args) => experiment::run(args),
        Command::Model(args) => model::run(args),
        Command::Run(args) => run::run(args),
        Command::Monitor(args) => monitor::run(args),
        Command::Record(args) => record::run(args),
        Command::Plot(args) => plot::run(args),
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
