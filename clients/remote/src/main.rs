//! `galfenol-remote`: the remote viewers of the `galfenol` command line, `galfenol bridge` and
//! `galfenol foxglove`, which `galfenol` runs as an external subcommand (it replaces itself with
//! this binary). Parses with the same grammar as `galfenol`; runs only those two commands.

mod bridge;
mod foxglove;

use clap::Parser;
use galfenol_cli::cli::{Cli, Command};
use std::process::ExitCode;

fn main() -> ExitCode {
    galfenol_edge::init_logging("warn");
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Bridge(args) => bridge::run(args).map(|()| ExitCode::SUCCESS),
        Command::Foxglove(args) => foxglove::run(args).map(|()| ExitCode::SUCCESS),
        _ => Err(galfenol_cli::exit::BadInput(
            "galfenol-remote runs only `galfenol bridge` and `galfenol foxglove`; run the other commands with galfenol".into(),
        )
        .into()),
    };
    match result {
        Ok(code) => code,
        Err(err) => galfenol_edge::report_anyhow("galfenol", &err),
    }
}
