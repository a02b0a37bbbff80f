//! `galfenol-plant-sim`: the digital twin as its own process. Parses arguments, sets up real time as
//! configured, serves until SIGINT/SIGTERM; the work is in the library.

use anyhow::Context;
use clap::Parser;
use galfenol_bus::ServiceNames;
use galfenol_edge::BadInput;
use galfenol_plant_sim::{ServeOptions, serve, startup};
use galfenol_settings::WaitMode;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Debug, Parser)]
#[command(name = "galfenol-plant-sim", version, about = "The galfenol stage's digital twin behind the I/O contract (docs/io-contract.md)")]
struct Args {
    /// Configuration file (the same file the daemon loads).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Instance prefix of the bus services [default: bus.instance of the file].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Replace every twin's noise seed.
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// No sensor noise.
    #[arg(long)]
    noise_free: bool,
    /// Wait for actuation on the release grid ("clock"), by "event", or "spin" [default: plant_sim.wait of the file].
    #[arg(long, value_name = "MODE")]
    wait: Option<WaitArg>,
    /// Do not touch scheduling, affinity or memory locking (for tests and laptops).
    #[arg(long)]
    no_rt: bool,
    /// Exit after this many runs have ended.
    #[arg(long, value_name = "N")]
    max_runs: Option<u32>,
    /// Corrupt samples on purpose to try the daemon's fault handling: KIND@SEQ[xCOUNT] with KIND one
    /// of nan, inf, out-of-range, time-backwards, duplicate, drop, sequence-ahead (repeatable).
    #[arg(long = "inject", value_name = "KIND@SEQ[xN]")]
    inject: Vec<galfenol_plant_sim::inject::Injection>,
    /// For tests only: violate one rule of the I/O contract on purpose (the negative controls of
    /// `galfenol io-check`): grid, duplicates, gap, non-finite, foreign, safe-state, join,
    /// end-of-run, lockstep, ceiling, predictions (repeatable).
    #[arg(long = "break", value_name = "RULE")]
    breaks: Vec<galfenol_io::Rule>,
}

/// `--wait` values.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum WaitArg {
    Clock,
    Event,
    Spin,
}

impl From<WaitArg> for WaitMode {
    fn from(w: WaitArg) -> Self {
        match w {
            WaitArg::Clock => WaitMode::Clock,
            WaitArg::Event => WaitMode::Event,
            WaitArg::Spin => WaitMode::Spin,
        }
    }
}

fn main() -> ExitCode {
    galfenol_edge::init_logging("info");
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => galfenol_edge::report_anyhow("galfenol-plant-sim", &e),
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let cpus = galfenol_rt::system::available_cpus();
    let config = galfenol_settings::load_with(&args.config, |c| {
        if args.no_rt { Vec::new() } else { galfenol_settings::machine::plant_sim_cpu_problems(c, &cpus) }
    })?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    let names = ServiceNames::new(&instance).context("--instance")?;
    let wait = startup::resolve_wait(&config, args.wait.map(WaitMode::from), args.no_rt).map_err(|e| BadInput(e.0))?;
    let stop = galfenol_edge::stop_on_signals().context("installing the signal handler")?;
    // Under systemd (Type=notify): READY once it serves, the watchdog fed by the serving
    // loop's passes. Spawned before the real-time set-up, so that it keeps neither its CPU nor
    // its policy.
    let supervisor = match std::env::var_os("NOTIFY_SOCKET") {
        Some(_) => Some(galfenol_io::Supervisor::spawn().context("spawning the systemd supervisor thread")?),
        None => None,
    };
    if !args.no_rt {
        startup::setup_realtime(&config);
    }
    let opts = ServeOptions {
        config,
        seed: args.seed,
        noise_free: args.noise_free,
        wait,
        max_runs: args.max_runs,
        inject: args.inject.clone(),
        breaks: args.breaks.clone(),
        health: supervisor.as_ref().map(|s| Arc::clone(&s.health)),
    };
    startup::warn_about(&opts);
    let sim_offset_us = opts.config.plant_sim.adc_offset_ns as f64 / 1e3;
    let ceiling_v = opts.config.plant_sim.command_ceiling_v;
    let summary = serve(&opts, &names, &stop, || {
        println!(
            "galfenol-plant-sim: ready on instance \"{instance}\" (wait: {}, ADC {:+} µs from each release, command ceiling ±{} V)",
            wait.name(),
            sim_offset_us,
            ceiling_v
        );
        let _ = std::io::stdout().flush();
    });
    // Serving has ended: STOPPING=1 (the pings stopped with the loop).
    if let Some(s) = supervisor {
        s.stop();
    }
    let summary = summary?;
    startup::log_summary(&summary);
    Ok(())
}
