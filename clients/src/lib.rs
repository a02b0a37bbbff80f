//! The `galfenol` command line as a library: the grammar (`cli`), one module per subcommand
//! (`command`) and what they share. The `galfenol` binary and the `galfenol-remote` binary
//! (`galfenol bridge`, `galfenol foxglove`, kept out of the main job's build) both parse with
//! [`cli::Cli`]. Nothing here starts a thread or a process until a subcommand runs.

pub mod chaos;
pub mod cli;
pub mod command;
pub mod exit;
pub mod launch;
pub mod plots;
pub mod telemetry;
