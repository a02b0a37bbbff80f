//! `galfenold`: the real-time daemon. Parses arguments and wires the library together: config,
//! real-time set-up, telemetry thread, bus ports, then the scenarios one after the other.

use anyhow::{Context, bail};
use clap::Parser;
use galfenol_bus::ServiceNames;
use galfenol_control::{ControlLaw, ControlLawParams, ControllerKind};
use galfenol_daemon::control_loop::{self, LoopParams, LoopShared};
use galfenol_daemon::io::DaemonIo;
use galfenol_daemon::io_watch::{self, IoWatch};
use galfenol_daemon::record::{Record, RunEnd};
use galfenol_daemon::sample_check::SampleLimits;
use galfenol_daemon::setup::setup_realtime;
use galfenol_daemon::telemetry::{self, RtShared, RunReport, TelemetrySetup};
use galfenol_settings::{KeyPath, Problem, RecoveryPolicy, TimingMode, WaitMode};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Parser)]
#[command(name = "galfenold", version, about = "The galfenol real-time control daemon (HOB+DOB over iceoryx2)")]
struct Args {
    /// Configuration file (the same format as the experiments).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Instance prefix of the bus services [default: bus.instance of the file].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// "realtime" or "lockstep" [default: daemon.mode of the file].
    #[arg(long, value_name = "MODE")]
    mode: Option<String>,
    /// Run only these scenarios, in this order (repeatable) [default: all, in file order].
    #[arg(long = "scenario", value_name = "NAME", num_args = 1..)]
    scenarios: Vec<String>,
    /// Controller: nocomp, pid, hob or hobdob [default: controller.kind of the file].
    #[arg(long, value_name = "NAME")]
    controller: Option<String>,
    /// Write each run's trace (experiment CSV format) and runs.csv into this directory.
    #[arg(long, value_name = "DIR")]
    trace_dir: Option<PathBuf>,
    /// Skip the real-time set-up (normal scheduler, no memory locking): runs degraded, says so.
    #[arg(long)]
    no_rt: bool,
    /// Run the scenarios again and again until SIGTERM (service mode).
    #[arg(long)]
    forever: bool,
    /// Test only: hold every actuation this many µs before publishing it (an injected delay).
    #[arg(long, value_name = "US", default_value_t = 0, hide = true)]
    test_actuation_delay_us: u64,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // Colour codes only on a terminal: journals and log files get plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .init();
    match run(Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("galfenold: error: {e:#}");
            ExitCode::from(if e.chain().any(|c| c.is::<galfenol_settings::ConfigError>() || c.is::<BadArgs>()) { 2 } else { 1 })
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadArgs(String);

fn machine_check(no_rt: bool) -> impl Fn(&galfenol_settings::Config) -> Vec<Problem> {
    let cpus = galfenol_rt::system::available_cpus();
    move |c| {
        let mut problems = Vec::new();
        if no_rt {
            return problems;
        }
        let key = KeyPath::root().key("daemon");
        if !cpus.contains(&c.daemon.cpu) {
            problems.push(Problem {
                key: key.key("cpu"),
                message: format!("CPU {} does not exist on this machine (available: {cpus:?})", c.daemon.cpu),
            });
        }
        for (i, cpu) in c.daemon.helper_cpus.iter().enumerate() {
            if !cpus.contains(cpu) {
                problems.push(Problem {
                    key: key.key("helper_cpus").index(i),
                    message: format!("CPU {cpu} does not exist on this machine (available: {cpus:?})"),
                });
            }
        }
        problems
    }
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    let config = galfenol_settings::load_with(&args.config, machine_check(args.no_rt))?;
    let instance = args.instance.clone().unwrap_or_else(|| config.instance.clone());
    let names = ServiceNames::new(&instance).map_err(|e| BadArgs(format!("--instance: {e}")))?;
    let mode = match args.mode.as_deref() {
        None => config.daemon.mode,
        Some("realtime") => TimingMode::Realtime,
        Some("lockstep") => TimingMode::Lockstep,
        Some(other) => bail!(BadArgs(format!("--mode: unknown mode \"{other}\"; expected \"realtime\" or \"lockstep\""))),
    };
    let kind = match &args.controller {
        None => config.controller.kind,
        Some(name) => ControllerKind::from_name(name)
            .ok_or_else(|| BadArgs(format!("--controller: unknown controller \"{name}\"; expected nocomp, pid, hob or hobdob")))?,
    };
    let runs: Vec<u32> = if args.scenarios.is_empty() {
        (0..config.scenarios.len() as u32).collect()
    } else {
        args.scenarios
            .iter()
            .map(|n| {
                config.scenarios.iter().position(|s| &s.name == n).map(|i| i as u32).ok_or_else(|| {
                    BadArgs(format!(
                        "--scenario: no scenario named \"{n}\" (the file has: {})",
                        config.scenarios.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
                    ))
                })
            })
            .collect::<Result<_, _>>()?
    };
    if let Some(dir) = &args.trace_dir {
        std::fs::create_dir_all(dir).map_err(|e| BadArgs(format!("--trace-dir: cannot create {}: {e}", dir.display())))?;
    }

    // Signals first: every thread spawned later inherits the handlers' process-wide state.
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("installing the signal handler")?;
    }

    // Every control law is built (and allocated) before the loop starts.
    let mut laws: Vec<(u32, ControlLaw)> = Vec::new();
    for &run_id in &runs {
        let scenario = &config.scenarios[run_id as usize];
        let law =
            ControlLaw::new(ControlLawParams { kind, ..config.controller }, scenario.reference).context("building the control law")?;
        laws.push((run_id, law));
    }

    // Helper thread before the loop thread is pinned and raised: it keeps the normal policy.
    let (mut producer, consumer) = rtrb::RingBuffer::<Record>::new(1 << 16);
    let rt_shared = Arc::new(RtShared::default());
    let done = Arc::new(AtomicBool::new(false));
    let telemetry_setup = TelemetrySetup {
        family: config.family.clone(),
        controller: kind.name().to_owned(),
        scenarios: config.scenarios.iter().map(|s| (s.name.clone(), s.error_window_s)).collect(),
        trace_dir: args.trace_dir.clone(),
        realtime: mode == TimingMode::Realtime,
        publish_on: Some(names.clone()),
        snapshot_period_ns: 100_000_000,
        rt: Arc::clone(&rt_shared),
        hold_faults: config.daemon.on_recovery == RecoveryPolicy::Hold,
    };
    let helper_cpus = config.daemon.helper_cpus.clone();
    let no_rt = args.no_rt;
    let (report_tx, report_rx) = std::sync::mpsc::channel::<RunReport>();
    let telemetry_done = Arc::clone(&done);
    let telemetry = std::thread::Builder::new()
        .name("telemetry".into())
        .spawn(move || {
            if !no_rt && let Err(e) = galfenol_rt::setup::pin_current_thread_to_set(&helper_cpus) {
                tracing::warn!(step = "helper CPU affinity", "{e}");
            }
            // Started by systemd with CPUSchedulingPolicy=fifo, this thread would inherit FIFO.
            let _ = galfenol_rt::setup::set_normal();
            // Ahead of batch load on the helper CPUs, behind nothing real-time.
            if !no_rt && let Err(e) = galfenol_rt::setup::set_nice(-5) {
                tracing::warn!(step = "telemetry nice", "{e}");
            }
            telemetry::run(telemetry_setup, consumer, telemetry_done, |r| {
                let _ = report_tx.send(r);
            })
        })
        .context("spawning the telemetry thread")?;

    // What the machine offers (the same checks as `galfenol doctor`), before touching anything.
    let checks = galfenol_rt::doctor::run_checks(config.daemon.cpu, config.daemon.priority);
    for line in galfenol_rt::doctor::report_lines(&checks) {
        tracing::info!(target: "galfenold::doctor", "{line}");
    }
    tracing::info!(target: "galfenold::doctor", "verdict: {:?}", galfenol_rt::doctor::Verdict::of(&checks));
    if galfenol_rt::system::euid() == 0 {
        tracing::warn!(
            "running as root: it works, but the daemon needs only CAP_SYS_NICE and CAP_IPC_LOCK; run it as the service user (scripts/install creates `galfenol`; config/systemd/galfenold.service grants just those two)"
        );
    }
    let supervisor =
        galfenol_daemon::supervisor::Supervisor::spawn(if args.no_rt { Vec::new() } else { config.daemon.helper_cpus.clone() })
            .context("spawning the supervisor thread")?;
    let watch = Arc::new(IoWatch::default());
    let watcher = if config.daemon.watch_io_pid {
        Some(
            io_watch::spawn(Arc::clone(&watch), Arc::clone(&done), if args.no_rt { Vec::new() } else { config.daemon.helper_cpus.clone() })
                .context("spawning the I/O watcher thread")?,
        )
    } else {
        None
    };
    let rt = setup_realtime(&config.daemon, args.no_rt);
    if rt.degraded() && config.daemon.require_rt {
        done.store(true, Ordering::Release);
        let _ = telemetry.join();
        if let Some(w) = watcher {
            let _ = w.join();
        }
        bail!("real-time set-up failed and daemon.require_rt = true, refusing to run:\n  {}", rt.problems.join("\n  "));
    }
    {
        use galfenol_bus::telemetry::StatusFlags;
        let flags = (if rt.degraded() { StatusFlags::DEGRADED } else { 0 })
            | (if rt.preempt_rt { StatusFlags::PREEMPT_RT } else { 0 })
            | (if rt.fifo_priority.is_some() { StatusFlags::SCHED_FIFO } else { 0 })
            | (if rt.memory_locked { StatusFlags::MEMORY_LOCKED } else { 0 })
            | (if mode == TimingMode::Lockstep { StatusFlags::LOCKSTEP } else { 0 });
        rt_shared.flags.store(flags, Ordering::Relaxed);
        rt_shared.priority.store(rt.fifo_priority.unwrap_or(0) as u32, Ordering::Relaxed);
        rt_shared.cpu.store(rt.cpu.map_or(-1, |c| c as i32), Ordering::Relaxed);
    }
    let status = rt.summary();
    if rt.degraded() {
        tracing::warn!("running degraded: {status}");
    } else {
        tracing::info!("real time: {status}");
    }

    let node = galfenol_bus::ports::node("galfenold")?;
    let wait = if mode == TimingMode::Lockstep { config.daemon.sample_wait } else { WaitMode::Spin };
    let io = DaemonIo::new(&node, &names, wait)?.with_actuation_delay_ns(args.test_actuation_delay_us * 1_000);
    if args.test_actuation_delay_us > 0 {
        tracing::warn!(delay_us = args.test_actuation_delay_us, "test knob: every actuation is delayed on purpose");
    }
    tracing::info!(instance = %instance, ?mode, controller = kind.name(), runs = runs.len(), "bus up");
    println!(
        "galfenold: {} mode, {} at {} Hz, {} run(s), instance \"{instance}\"; {status}",
        if mode == TimingMode::Realtime { "realtime" } else { "lockstep" },
        kind.name(),
        (1.0 / config.sample_period_s()).round(),
        runs.len()
    );
    let _ = std::io::stdout().flush();
    supervisor.ready();

    let period_ns = (config.sample_period_s() * 1e9).round() as u64;
    let mut failed = false;
    let mut runs_csv = match &args.trace_dir {
        Some(dir) => Some(RunsCsv::create(&dir.join("runs.csv"), &config.family, kind, period_ns)?),
        None => None,
    };
    let total = laws.len();
    let mut pass = 0usize;
    'passes: loop {
        for (i, (run_id, law)) in laws.iter_mut().enumerate() {
            law.reset();
            let scenario = &config.scenarios[*run_id as usize];
            let params = LoopParams {
                run_id: *run_id,
                ticks: scenario.ticks,
                period_ns,
                mode,
                overrun_policy: config.daemon.overrun_policy,
                start_delay_ns: config.daemon.start_delay_ns,
                max_consecutive_misses: config.daemon.max_consecutive_misses,
                max_consecutive_bad_samples: config.daemon.max_consecutive_bad_samples,
                limits: SampleLimits { max_abs_displacement_m: config.daemon.max_abs_displacement_m },
                watch_io_pid: config.daemon.watch_io_pid,
                on_recovery: config.daemon.on_recovery,
                recovery_ticks: config.daemon.recovery_ticks,
                resume_ramp_ticks: config.daemon.resume_ramp_ns.div_ceil(period_ns),
                sample_timeout_ns: config.daemon.sample_timeout_ns,
                yield_to_io: config.daemon.yield_to_io,
            };
            let shared = LoopShared {
                stop: &stop,
                heartbeat: &supervisor.health.heartbeat,
                watch: &watch,
                clear_requests: &rt_shared.clear_requests,
            };
            let (end, _) = control_loop::run(law, &io, &params, &mut producer, &shared)?;
            // The loop is done with this run; the report comes from the telemetry thread.
            let report = report_rx.recv().context("the telemetry thread stopped")?;
            print_report(
                pass * total + i + 1,
                if args.forever { 0 } else { total },
                &config.family,
                kind,
                scenario.error_window_s,
                &report,
                mode,
                rt.degraded(),
            );
            // One row per run as it ends (a service running --forever keeps appending).
            if let Some(w) = &mut runs_csv
                && let Err(e) = w.append(&report)
            {
                tracing::error!("{e:#}");
            }
            let why = match end {
                RunEnd::Completed => None,
                RunEnd::Interrupted => break 'passes,
                RunEnd::IoTimeout => Some(format!(
                    "no sample from the I/O process within {} ms — is galfenol-plant-sim (or the hardware I/O process) running on instance \"{instance}\"?",
                    config.daemon.sample_timeout_ns / 1_000_000
                )),
                RunEnd::Faulted => {
                    Some(format!("{} rejected samples in a row (lockstep has no recovery)", config.daemon.max_consecutive_bad_samples))
                }
            };
            if let Some(why) = why {
                eprintln!("galfenold: run {} aborted: {why}; safe state (0 V) sent", scenario.name);
                failed = true;
                break 'passes;
            }
        }
        pass += 1;
        if !args.forever || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    done.store(true, Ordering::Release);
    let _ = telemetry.join();
    if let Some(w) = watcher {
        let _ = w.join();
    }
    if stop.load(Ordering::Relaxed) {
        tracing::info!("stopped by signal; safe state (0 V) sent");
    }
    // The safe state went out with the last run's END_OF_RUN: only now tell systemd we stop.
    supervisor.stop();
    Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}

#[allow(clippy::too_many_arguments)]
fn print_report(
    n: usize,
    of: usize,
    family: &str,
    kind: ControllerKind,
    window: [f64; 2],
    r: &RunReport,
    mode: TimingMode,
    degraded: bool,
) {
    let c = &r.counters;
    let end = match r.end {
        RunEnd::Completed => String::new(),
        RunEnd::Interrupted => " [INTERRUPTED]".into(),
        RunEnd::IoTimeout => " [ABORTED: the I/O process did not answer]".into(),
        RunEnd::Faulted => " [ABORTED: bad samples in a row]".into(),
    };
    let of = if of == 0 { "∞".to_owned() } else { of.to_string() };
    println!(
        "[{n}/{of}] {family}/{} {}{}{end}\n    max |error| {:.5} µm (true {:.5} µm) over [{}, {}] s",
        r.scenario,
        kind.name(),
        if degraded { " [DEGRADED real time]" } else { "" },
        r.max_error_um,
        r.max_error_true_um,
        window[0],
        window[1]
    );
    if mode == TimingMode::Realtime {
        println!("    wake lateness {}\n    end-to-end     {}", r.wake_lateness, r.end_to_end);
    }
    println!("    compute        {}", r.compute);
    println!(
        "    ticks {}: {} on time, {} late, {} overruns, {} releases skipped; {} stale samples, {} discarded; {} clamped; {} records dropped",
        c.ticks, c.on_time, c.late, c.overruns, c.skipped, c.stale_samples, c.discarded_samples, c.clamped, c.records_dropped
    );
    if c.rejected_total() > 0 || c.duplicate_samples > 0 || c.faults > 0 {
        println!(
            "    samples rejected: {} non-finite, {} out of range, {} time not advancing, {} sequence ahead; {} duplicates",
            c.rejected[0], c.rejected[1], c.rejected[2], c.rejected[3], c.duplicate_samples
        );
    }
    if c.faults > 0 {
        println!(
            "    FAULTS {} ({} I/O lost, {} bad samples): first at tick {}, {} ticks in safe state (0 V), {} recoveries",
            c.faults, c.faults_io_lost, c.faults_bad_samples, c.first_fault_tick, c.fault_ticks, c.recoveries
        );
    }
    let _ = std::io::stdout().flush();
}

/// `runs.csv`: one row per finished run, flushed as each run ends.
struct RunsCsv {
    w: csv::Writer<std::fs::File>,
    path: PathBuf,
    family: String,
    kind: ControllerKind,
    period_ns: u64,
}

impl RunsCsv {
    fn create(path: &std::path::Path, family: &str, kind: ControllerKind, period_ns: u64) -> anyhow::Result<Self> {
        let mut w = csv::Writer::from_path(path).with_context(|| format!("writing {}", path.display()))?;
        write_header(&mut w).with_context(|| format!("writing {}", path.display()))?;
        Ok(Self { w, path: path.to_owned(), family: family.to_owned(), kind, period_ns })
    }

    fn append(&mut self, r: &RunReport) -> anyhow::Result<()> {
        let (family, kind, period_ns) = (&self.family, self.kind, self.period_ns);
        let w = &mut self.w;
        let c = &r.counters;
        w.write_record([
            family.to_owned(),
            r.scenario.clone(),
            kind.name().to_owned(),
            format!("{:?}", r.end),
            c.ticks.to_string(),
            c.on_time.to_string(),
            c.late.to_string(),
            c.overruns.to_string(),
            c.skipped.to_string(),
            c.stale_samples.to_string(),
            c.discarded_samples.to_string(),
            c.duplicate_samples.to_string(),
            c.rejected[0].to_string(),
            c.rejected[1].to_string(),
            c.rejected[2].to_string(),
            c.rejected[3].to_string(),
            c.faults.to_string(),
            c.faults_io_lost.to_string(),
            c.faults_bad_samples.to_string(),
            c.fault_ticks.to_string(),
            c.recoveries.to_string(),
            if c.first_fault_tick == u64::MAX { String::new() } else { c.first_fault_tick.to_string() },
            c.clamped.to_string(),
            c.records_dropped.to_string(),
            c.notifications.to_string(),
            r.records.to_string(),
            c.first_release_ns.to_string(),
            c.last_release_ns.to_string(),
            period_ns.to_string(),
            c.elapsed_ns.to_string(),
            r.wake_lateness.p50.to_string(),
            r.wake_lateness.p99.to_string(),
            r.wake_lateness.p999.to_string(),
            r.wake_lateness.max.to_string(),
            r.end_to_end.p50.to_string(),
            r.end_to_end.p99.to_string(),
            r.end_to_end.p999.to_string(),
            r.end_to_end.max.to_string(),
            r.compute.p50.to_string(),
            r.compute.p99.to_string(),
            r.max_error_um.to_string(),
            r.max_error_true_um.to_string(),
        ])?;
        w.flush().with_context(|| format!("writing {}", self.path.display()))?;
        Ok(())
    }
}

fn write_header(w: &mut csv::Writer<std::fs::File>) -> anyhow::Result<()> {
    w.write_record([
        "family",
        "scenario",
        "controller",
        "end",
        "ticks",
        "on_time",
        "late",
        "overruns",
        "skipped",
        "stale_samples",
        "discarded_samples",
        "duplicate_samples",
        "rejected_non_finite",
        "rejected_out_of_range",
        "rejected_time",
        "rejected_sequence",
        "faults",
        "faults_io_lost",
        "faults_bad_samples",
        "fault_ticks",
        "recoveries",
        "first_fault_tick",
        "clamped",
        "records_dropped",
        "notifications",
        "records",
        "first_release_ns",
        "last_release_ns",
        "period_ns",
        "elapsed_ns",
        "lateness_p50_ns",
        "lateness_p99_ns",
        "lateness_p999_ns",
        "lateness_max_ns",
        "end_to_end_p50_ns",
        "end_to_end_p99_ns",
        "end_to_end_p999_ns",
        "end_to_end_max_ns",
        "compute_p50_ns",
        "compute_p99_ns",
        "max_error_um",
        "max_error_true_um",
    ])?;
    w.flush()?;
    Ok(())
}
