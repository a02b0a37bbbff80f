//! Turning an error into a message on stderr and an exit code: 2 for bad input (configuration,
//! arguments the parser could not check), 1 for anything that failed while running.

use std::process::ExitCode;

/// Bad input that the user must fix; exit code 2.
#[derive(Debug)]
pub struct BadInput(pub String);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

pub fn report(err: &anyhow::Error) -> ExitCode {
    eprintln!("error: {err}");
    for cause in err.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
    let bad_input =
        err.chain().any(|c| c.is::<BadInput>() || c.is::<galfenol_settings::ConfigError>() || c.is::<galfenol_bus::names::InstanceError>());
    ExitCode::from(if bad_input { 2 } else { 1 })
}
