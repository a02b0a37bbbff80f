//! `galfenol`: the user's command line. Parses arguments and dispatches; the work lives in the
//! libraries and in one module per subcommand under `command/`.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    galfenol_edge::init_logging("warn");
    let cli = galfenol_cli::cli::Cli::parse();
    match galfenol_cli::command::run(cli) {
        Ok(code) => code,
        Err(err) => galfenol_edge::report_anyhow("galfenol", &err),
    }
}
