//! `galfenol`: the user's command line. Parses arguments and dispatches; the work lives in the
//! libraries and in one module per subcommand under `command/`.

mod chaos;
mod cli;
mod command;
mod exit;
mod launch;
mod plots;
mod telemetry;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    galfenol_edge::init_logging("warn");
    let cli = cli::Cli::parse();
    match command::run(cli) {
        Ok(code) => code,
        Err(err) => galfenol_edge::report_anyhow("galfenol", &err),
    }
}
