//! `galfenol run`: the main job. Starts the plant simulator and the daemon (real time by default),
//! runs the scenarios one after the other with the daemon printing each result, and stops both
//! cleanly, on completion or on Ctrl-C.

use crate::cli::RunArgs;
use crate::launch::{Guarded, sibling, start_plant_sim};
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::Duration;

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    // Validate before anything starts: a broken file starts nothing.
    let config = super::load_config(&args.config.path)?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    // The check before anything moves (the daemon repeats it): nothing starts for a refused scenario.
    let kind = super::check_reference::controller_kind(&config, args.controller.as_deref())?;
    super::check_reference::before_running(&config, kind, &args.scenarios)?;
    // Ctrl-C reaches the whole process group: both children stop themselves; we only wait.
    let interrupted = galfenol_edge::stop_on_signals()?;
    let config_arg = args.config.path.display().to_string();
    let mut sim_args = vec!["--config".to_owned(), config_arg.clone(), "--instance".to_owned(), instance.clone()];
    let mut daemon_args = sim_args.clone();
    if args.no_rt {
        sim_args.push("--no-rt".into());
        daemon_args.push("--no-rt".into());
    }
    if let Some(mode) = &args.mode {
        daemon_args.extend(["--mode".into(), mode.clone()]);
    }
    if let Some(c) = &args.controller {
        daemon_args.extend(["--controller".into(), c.clone()]);
    }
    if args.no_learning {
        daemon_args.push("--no-learning".into());
    }
    if !args.scenarios.is_empty() {
        daemon_args.push("--scenario".into());
        daemon_args.extend(args.scenarios.iter().cloned());
    }
    if let Some(dir) = &args.trace_dir {
        daemon_args.extend(["--trace-dir".into(), dir.display().to_string()]);
    }
    eprintln!("starting galfenol-plant-sim and galfenold on instance \"{instance}\" ({})", args.config.path.display());
    let mut sim = start_plant_sim(&sim_args)?;
    let daemon = Guarded::spawn("galfenold", Command::new(sibling("galfenold")?).args(&daemon_args))?;
    let daemon_status = daemon.wait(Duration::from_secs(24 * 3600))?;
    sim.terminate();
    let sim_status = sim.wait(Duration::from_secs(5))?;
    if interrupted.load(Ordering::Relaxed) {
        eprintln!("stopped by Ctrl-C: both processes exited (daemon {daemon_status}, simulator {sim_status})");
        return Ok(());
    }
    if !daemon_status.success() {
        anyhow::bail!("galfenold failed ({daemon_status}); its messages are above");
    }
    if !sim_status.success() {
        anyhow::bail!("galfenol-plant-sim failed ({sim_status}); its messages are above");
    }
    Ok(())
}
