//! `galfenol bridge` and `galfenol foxglove`: run by the `galfenol-remote` binary beside this one,
//! the way cargo and git run their external subcommands. zenoh, the Foxglove server and their
//! TLS stack build in minutes; keeping them out of `galfenol` keeps them out of the main job's
//! build (`scripts/run`). The arguments were already checked by the same grammar (`cli`); this
//! module only finds the binary and replaces this process with it (same pid, same signals, same
//! exit status). It must never run the commands itself.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;

/// The binary that runs the remote viewers.
pub const REMOTE_BINARY: &str = "galfenol-remote";

/// Where `galfenol-remote` must be: beside the running `galfenol`.
fn remote_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().map_err(|e| anyhow::anyhow!("cannot find the running galfenol binary: {e}"))?;
    let dir = exe.parent().ok_or_else(|| anyhow::anyhow!("{} has no directory", exe.display()))?;
    Ok(dir.join(REMOTE_BINARY))
}

/// Replace this process with `galfenol-remote`, passing the command line as it was typed.
/// Returns only on failure.
pub fn run() -> anyhow::Result<std::process::ExitCode> {
    let path = remote_binary()?;
    let command = std::env::args().nth(1).unwrap_or_default();
    if !path.is_file() {
        return Err(crate::exit::BadInput(format!(
            "`galfenol {command}` is run by {REMOTE_BINARY}, which is not built: {} does not exist. Build it with \
             `cargo build --release -p galfenol-remote` (scripts/test builds it; scripts/run does not)",
            path.display()
        ))
        .into());
    }
    let mut args = std::env::args_os();
    let argv0 = args.next().unwrap_or_else(|| "galfenol".into());
    let err = std::process::Command::new(&path).arg0(argv0).args(args).exec();
    Err(anyhow::anyhow!("cannot run {}: {err}", path.display()))
}
