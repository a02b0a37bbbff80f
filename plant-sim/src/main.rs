//! `galfenol-plant-sim`: the digital twin as its own process. Parses arguments, sets up real time as
//! configured, serves until SIGINT/SIGTERM; the work is in the library.

use anyhow::Context;
use clap::Parser;
use galfenol_bus::ServiceNames;
use galfenol_plant_sim::{ServeOptions, serve};
use galfenol_rt::setup;
use galfenol_settings::WaitMode;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Debug, Parser)]
#[command(name = "galfenol-plant-sim", version, about = "The galfenol stage's digital twin behind the I/O contract (see README)")]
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
    /// end-of-run, lockstep (repeatable).
    #[arg(long = "break", value_name = "RULE")]
    breaks: Vec<galfenol_io::Break>,
}

/// `--wait` values.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum WaitArg {
    Clock,
    Event,
    Spin,
}

/// A command-line value the configuration forbids (exit 2, like clap's own usage errors).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Usage(String);

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // Colour codes only on a terminal: journals and log files get plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("galfenol-plant-sim: error: {e:#}");
            let bad_input = e
                .chain()
                .any(|c| c.is::<galfenol_settings::ConfigError>() || c.is::<Usage>() || c.is::<galfenol_bus::names::InstanceError>());
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let cpus = galfenol_rt::system::available_cpus();
    let config = galfenol_settings::load_with(&args.config, |c| {
        let mut problems = Vec::new();
        if !args.no_rt && !cpus.contains(&c.plant_sim.cpu) {
            problems.push(galfenol_settings::Problem {
                key: galfenol_settings::location::KeyPath::root().key("plant_sim").key("cpu"),
                message: format!("CPU {} does not exist on this machine (available: {cpus:?})", c.plant_sim.cpu),
            });
        }
        problems
    })?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    let names = ServiceNames::new(&instance).context("--instance")?;
    let wait = match args.wait {
        None => config.plant_sim.wait,
        Some(WaitArg::Event) => WaitMode::Event,
        Some(WaitArg::Spin) => WaitMode::Spin,
        Some(WaitArg::Clock) => WaitMode::Clock,
    };
    // The file's own wait is validated with the rest of it; an override must pass the same rules
    // (with --no-rt the simulator stays at the normal scheduler, where any wait is fine).
    let sim = &config.plant_sim;
    let priority = if args.no_rt { 0 } else { sim.priority };
    if let Some(problem) = galfenol_settings::placement_problems(wait, sim.cpu, priority, config.daemon.cpu, config.daemon.priority).first()
    {
        return Err(Usage(format!("--wait {} (plant_sim.priority = {}): {problem}", wait.name(), sim.priority)).into());
    }
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("installing the signal handler")?;
    }
    if galfenol_rt::system::euid() == 0 {
        tracing::warn!(
            "running as root: it works, but the simulator needs only CAP_SYS_NICE and CAP_IPC_LOCK; run it as the service user (see config/systemd/galfenol-plant-sim.service)"
        );
    }
    if !args.no_rt {
        let log = |step: &str, r: Result<String, setup::RtError>| match r {
            Ok(detail) => tracing::info!(step, "{detail}"),
            Err(e) => tracing::warn!(step, "degraded: {e}"),
        };
        log("mlockall", setup::lock_memory());
        log("timer slack", setup::set_timer_slack_ns(1));
        log("CPU affinity", setup::pin_current_thread(config.plant_sim.cpu));
        log(
            "scheduling",
            if config.plant_sim.priority == 0 {
                // Normal scheduler, but ahead of every helper thread sharing the CPU.
                setup::set_nice(-20).map(|n| format!("normal scheduler (plant_sim.priority = 0), {n}"))
            } else {
                setup::set_fifo(config.plant_sim.priority)
            },
        );
    }
    let opts = ServeOptions {
        config,
        seed: args.seed,
        noise_free: args.noise_free,
        wait,
        max_runs: args.max_runs,
        inject: args.inject.clone(),
        breaks: args.breaks.clone(),
    };
    if !opts.inject.is_empty() {
        tracing::warn!(injections = ?opts.inject, "fault injection is on: these samples will be corrupted on purpose");
    }
    if !opts.breaks.is_empty() {
        tracing::warn!(rules = ?opts.breaks, "contract violations are on (--break): this simulator is for io-check's negative controls only");
    }
    let sim_offset_us = opts.config.plant_sim.adc_offset_ns as f64 / 1e3;
    let summary = serve(&opts, &names, &stop, || {
        println!(
            "galfenol-plant-sim: ready on instance \"{instance}\" (wait: {}, ADC {:+} µs from each release)",
            wait.name(),
            sim_offset_us
        );
        let _ = std::io::stdout().flush();
    })?;
    tracing::info!(
        runs = summary.runs,
        samples = summary.samples,
        late_samples = summary.late_samples,
        overflowed_samples = summary.overflowed_samples,
        refused_lockstep = summary.refused_lockstep,
        duplicates = summary.duplicates,
        gaps = summary.gaps,
        foreign = summary.foreign,
        safe_state_timeouts = summary.safe_state_timeouts,
        joins = summary.joins,
        "stopped"
    );
    Ok(())
}
