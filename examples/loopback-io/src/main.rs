//! `galfenol-loopback-io`: a complete I/O process for a DAQ, in one call. The device is an analog
//! loopback (see `loopback.rs`); replace it with your card's driver and keep the rest.
//!
//! Run it where the simulator would run: `galfenol-loopback-io --config config/default.toml`,
//! then `galfenol io-check --instance galfenol --hardware` or the daemon.

mod loopback;

use anyhow::Context;
use clap::Parser;
use galfenol_bus::ServiceNames;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Debug, Parser)]
#[command(name = "galfenol-loopback-io", version, about = "Example I/O process: an analog loopback (RC low-pass) behind the I/O contract")]
struct Args {
    /// Configuration file (the daemon's): sample rate, [plant_sim] timing and placement.
    #[arg(long, value_name = "FILE")]
    config: std::path::PathBuf,
    /// Instance prefix of the bus services [default: bus.instance of the file].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// This I/O process's own hard ceiling ±V: every command beyond it is clamped to it and
    /// counted, whatever the daemon sends [default: plant_sim.command_ceiling_v of the file,
    /// which every configuration must set]. A DAQ's process sets its amplifier's input range.
    #[arg(long, value_name = "V", value_parser = positive_v)]
    command_ceiling_v: Option<f64>,
    /// Loopback filter time constant in ms (> 0).
    #[arg(long, value_name = "MS", default_value_t = 1.0, value_parser = positive_ms)]
    time_constant_ms: f64,
    /// Do not touch scheduling, affinity or memory locking.
    #[arg(long)]
    no_rt: bool,
    /// For tests only: violate a rule of the contract on purpose (io-check's negative controls).
    #[arg(long = "break", value_name = "RULE", hide = true)]
    breaks: Vec<galfenol_io::Rule>,
}

/// A finite time constant above 0 ms (clap reports anything else as a usage error, exit 2).
fn positive_ms(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(ms) if ms.is_finite() && ms > 0.0 => Ok(ms),
        _ => Err(format!("\"{text}\" is not a time constant above 0 ms")),
    }
}

/// A finite ceiling above 0 V (clap reports anything else as a usage error, exit 2).
fn positive_v(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("\"{text}\" is not a command ceiling above 0 V")),
    }
}

fn main() -> ExitCode {
    galfenol_edge::init_logging("info");
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => galfenol_edge::report_anyhow("galfenol-loopback-io", &e),
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    let config = galfenol_settings::load(&args.config)?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    let names = ServiceNames::new(&instance).context("--instance")?;
    let stop = galfenol_edge::stop_on_signals()?;
    // Under systemd (Type=notify, WatchdogSec=): READY once it serves, the watchdog fed by the
    // serving loop. Spawned before the real-time set-up (it must keep neither CPU nor policy).
    let supervisor = match std::env::var_os("NOTIFY_SOCKET") {
        Some(_) => Some(galfenol_io::Supervisor::spawn().context("spawning the systemd supervisor thread")?),
        None => None,
    };
    if !args.no_rt {
        // The same placement as the simulator's ([plant_sim]); each step degrades with a message.
        use galfenol_rt::setup;
        for (step, r) in [
            ("mlockall", setup::lock_memory()),
            ("CPU affinity", setup::pin_current_thread(config.plant_sim.cpu)),
            ("SCHED_FIFO", setup::set_fifo(config.plant_sim.priority.max(1))),
        ] {
            match r {
                Ok(detail) => tracing::info!(step, "{detail}"),
                Err(e) => tracing::warn!(step, "degraded: {e}"),
            }
        }
    }
    let mut device = loopback::Loopback::new(args.time_constant_ms * 1e-3, 1e-6);
    // The hard ceiling is this process's own, required: `from_config` cannot be called without one.
    let ceiling_v = args.command_ceiling_v.unwrap_or(config.plant_sim.command_ceiling_v);
    let mut opts = galfenol_io::ServeOptions::from_config(&config, "loopback I/O example (galfenol-loopback-io)", ceiling_v)
        .context("--command-ceiling-v")?;
    opts.breaks = args.breaks.clone();
    opts.health = supervisor.as_ref().map(|s| Arc::clone(&s.health));
    // The one call: the contract's rules and timing are the library's; the device is ours.
    let summary = galfenol_io::serve(
        &mut device,
        &opts,
        &names,
        &stop,
        || println!("galfenol-loopback-io: ready on instance \"{instance}\" (command ceiling ±{ceiling_v} V)"),
        |_| 1,
    );
    if let Some(s) = supervisor {
        s.stop();
    }
    let summary = summary?;
    tracing::info!(?summary, "stopped");
    Ok(())
}
