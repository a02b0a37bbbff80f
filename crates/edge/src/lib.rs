//! The edges of every binary (`galfenold`, `galfenol-plant-sim`, `galfenol`, the example I/O
//! process): one logging set-up, and one mapping from an error to a message on stderr and an exit
//! status: 2 for bad input the user must fix (configuration, arguments, instance names), 1 for
//! anything that failed while running.
//!
//! Called from `main` only; a library never exits or initializes logging.

use std::process::ExitCode;

/// Bad input that the user must fix (an argument the parser could not check): exit status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// Log to stderr at `RUST_LOG`, else at `default` (`"info"` for the processes, `"warn"` for the
/// command line); colour codes only on a terminal, so journals and log files get plain text.
pub fn init_logging(default: &str) {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into()))
        .init();
}

/// The exit status for an error: 2 for bad input, 1 otherwise.
pub fn exit_code(bad_input: bool) -> ExitCode {
    ExitCode::from(if bad_input { 2 } else { 1 })
}

/// Whether an error is bad input: somewhere in its chain, a [`BadInput`], a configuration error or
/// an invalid instance name.
pub fn is_bad_input(err: &anyhow::Error) -> bool {
    err.chain().any(|c| c.is::<BadInput>() || c.is::<galfenol_settings::ConfigError>() || c.is::<galfenol_bus::names::InstanceError>())
}

/// Print `program: error: …` with each cause on its own line; return the exit status.
pub fn report(program: &str, err: &(dyn std::error::Error + 'static), bad_input: bool) -> ExitCode {
    eprintln!("{program}: error: {err}");
    let mut cause = err.source();
    while let Some(c) = cause {
        eprintln!("  caused by: {c}");
        cause = c.source();
    }
    exit_code(bad_input)
}

/// [`report`] for an `anyhow` error, classified by [`is_bad_input`].
pub fn report_anyhow(program: &str, err: &anyhow::Error) -> ExitCode {
    report(program, err.as_ref(), is_bad_input(err))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn bad_input_is_found_anywhere_in_the_chain() {
        let e = anyhow::Error::from(BadInput("--mode: unknown".into())).context("starting");
        assert!(is_bad_input(&e));
        let e: anyhow::Error = galfenol_bus::ServiceNames::new("a/b").map(|_| ()).context("--instance").unwrap_err();
        assert!(is_bad_input(&e));
        let e = anyhow::anyhow!("the I/O process died");
        assert!(!is_bad_input(&e));
        assert_eq!(exit_code(true), ExitCode::from(2));
    }
}

/// The stop flag every process of the stack polls: set by SIGINT or SIGTERM, which then no
/// longer terminate the process (it stops itself, cleanly, at its next poll).
pub fn stop_on_signals() -> std::io::Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop))?;
    }
    Ok(stop)
}

#[cfg(test)]
mod stop_tests {
    #[test]
    fn sigterm_sets_the_stop_flag_and_does_not_terminate() {
        let stop = super::stop_on_signals().unwrap();
        assert!(!stop.load(std::sync::atomic::Ordering::SeqCst));
        signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
        assert!(stop.load(std::sync::atomic::Ordering::SeqCst), "SIGTERM sets the flag");
    }
}
