//! `galfenol loadtest`: the documented 2-core layout (daemon loop on its real-time CPU, simulator,
//! load and clients on the other) under load profiles, each for a set duration, then cyclictest at
//! the same period, priority and CPU under the same load; a side-by-side table, the .hlog files and
//! a PNG comparing the distributions.
//!
//! What the jitter costs: per profile, the tracking error over the 1hz scenario's error window,
//! measured (x_d − y_meas) and true (x_d − y_true, the simulator's noise-free position), from the
//! trace the daemon writes with `--trace-dir`; and a PNG of each tick's |error| against its
//! end-to-end latency (sent − release, from the recording), one colour per profile. With
//! `--lookahead both` (the default) the daemon runs twice per profile, `[controller.lookahead]`
//! enabled and not ([`variant`]), and the ticks the I/O side played a prediction or held the last
//! command over come from each run's `runs.csv`.
//!
//! This module orchestrates: it starts and stops every process it uses and leaves nothing
//! running. The figures come from [`analysis`] (pure), the files from [`report`].

use crate::cli::LoadtestArgs;
use crate::exit::BadInput;
use crate::launch::{Guarded, sibling, start_plant_sim};
use crate::plots::{self, Series};
use analysis::*;
use report::*;

mod analysis;
mod report;
mod variant;
use anyhow::{Context, bail};
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

/// The scenario every profile runs.
const SCENARIO: &str = "1hz";

/// A run of the daemon in a profile, as the error figures need it.
struct ProfileRun {
    /// `<profile>` and the look-ahead (`cpu look-ahead on`).
    name: String,
    window: WindowError,
    recording: Recording,
}

/// One of the daemon's runs in each profile: the look-ahead enabled or not, and the configuration
/// that says so (the lab's, written to the output directory by [`variant`]).
struct Variant {
    enabled: bool,
    config: PathBuf,
}

impl Variant {
    /// The part of its files' names: `lookahead-on`, `lookahead-off`.
    fn tag(&self) -> &'static str {
        if self.enabled { "lookahead-on" } else { "lookahead-off" }
    }

    /// In the table: `on`, `off`.
    fn word(&self) -> &'static str {
        if self.enabled { "on" } else { "off" }
    }
}

/// What every daemon run of the load test shares.
struct Setup<'a> {
    args: &'a LoadtestArgs,
    other_cpu: usize,
    /// Whole runs of the scenario per daemon run, and their length, s.
    runs: usize,
    daemon_s: f64,
    period_s: f64,
    scenario: &'a galfenol_settings::Scenario,
    trace_name: String,
}

/// What a daemon run gave: its table row, and the figures' material (None: no tracking error,
/// said on stderr and in the failure).
struct DaemonRun {
    row: Row,
    run: Option<ProfileRun>,
    error_failure: Option<String>,
}

/// The configuration of each look-ahead choice: the lab's with `enabled` set, written to `out`,
/// loaded back and checked to say what it should.
fn variants(args: &LoadtestArgs) -> anyhow::Result<Vec<Variant>> {
    let text = std::fs::read_to_string(&args.config).with_context(|| format!("reading {}", args.config.display()))?;
    let dir = args.config.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    let dir = std::fs::canonicalize(dir).with_context(|| format!("locating the directory of {}", args.config.display()))?;
    let mut out = Vec::new();
    for &enabled in args.lookahead.enabled() {
        let text = variant::lookahead_config_text(&text, &dir, enabled)
            .map_err(|e| BadInput(format!("{}: cannot set [controller.lookahead] enabled = {enabled}: {e}", args.config.display())))?;
        let mut v = Variant { enabled, config: PathBuf::new() };
        v.config = args.out.join(format!("config-{}.toml", v.tag()));
        std::fs::write(&v.config, text).with_context(|| format!("writing {}", v.config.display()))?;
        let config = super::load_config(&v.config).map_err(|e| {
            BadInput(format!("{} with [controller.lookahead] enabled = {enabled} is refused: {e:#}", args.config.display()))
        })?;
        if config.controller.lookahead.is_some() != enabled {
            bail!("{}: [controller.lookahead] enabled = {enabled} did not take", v.config.display());
        }
        out.push(v);
    }
    Ok(out)
}

/// Run the daemon and the simulator with `variant`'s configuration in `profile` (its load already
/// running), with `galfenol record` attached; the row and what the figures need.
fn run_daemon(setup: &Setup, profile: &str, variant: &Variant) -> anyhow::Result<DaemonRun> {
    let (args, runs) = (setup.args, setup.runs);
    eprintln!("== {profile}: galfenold + galfenol-plant-sim under load, look-ahead {}", variant.word());
    let instance = format!("loadtest-{}-{profile}-{}", std::process::id(), variant.word());
    let common = ["--config".to_owned(), variant.config.display().to_string(), "--instance".to_owned(), instance.clone()];
    let trace_dir = args.out.join(format!("{profile}-{}-trace", variant.tag()));
    let trace_path = trace_dir.join(&setup.trace_name);
    let runs_csv = trace_dir.join("runs.csv");
    // A trace or runs.csv left by an earlier load test must not pass for this one's.
    let _ = std::fs::remove_file(&trace_path);
    let _ = std::fs::remove_file(&runs_csv);
    let mut sim = start_plant_sim(&common)?;
    let daemon = Guarded::spawn(
        "galfenold",
        Command::new(sibling("galfenold")?)
            .args(&common)
            .args(std::iter::repeat_n(["--scenario", SCENARIO], runs).flatten())
            .arg("--trace-dir")
            .arg(&trace_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )?;
    let prefix = args.out.join(format!("{profile}-galfenold-{}", variant.tag()));
    let mut recorder = Guarded::spawn(
        "galfenol record",
        // Clients run on the other CPU, as the layout says; the recorder is the measuring
        // harness, so it runs ahead of the load there (nice -15) or a scheduler storm starves it.
        Command::new("taskset")
            .arg("-c")
            .arg(setup.other_cpu.to_string())
            .args(["nice", "-n", "-15"])
            .arg(std::env::current_exe()?)
            .args(["record", "--instance", &instance, "--wait-s", "10", "--out", prefix.to_str().context("path")?])
            .stdout(Stdio::null()),
    )?;
    // The daemon stops by itself after its runs; the recorder then gets the last batches and
    // is stopped (SIGTERM: it flushes and exits 0).
    let daemon_status = daemon.wait(Duration::from_secs_f64(setup.daemon_s + 60.0))?;
    std::thread::sleep(Duration::from_millis(500));
    recorder.terminate();
    let rec_status = recorder.wait(Duration::from_secs(20))?;
    sim.terminate();
    sim.wait(Duration::from_secs(10))?;
    let name = format!("{profile} look-ahead {}", variant.word());
    if !rec_status.success() {
        bail!("the recorder failed during {name} ({rec_status}; galfenold: {daemon_status})");
    }
    if !daemon_status.success() {
        eprintln!("warning: galfenold exited with {daemon_status} in {name}");
    }
    let recording = read_recording(&prefix.with_extension("csv"))?;
    let io = read_io_ticks(&runs_csv)?;
    if io.runs != runs {
        eprintln!("warning: {name}: {} has {} run(s) where {runs} were started", runs_csv.display(), io.runs);
    }
    let (window, error_failure) = match read_window_error(&trace_path, setup.period_s, setup.scenario.ticks, setup.scenario.error_window_s)
    {
        Ok(w) => (Some(w), None),
        Err(e) => {
            eprintln!("error: {name}: no tracking error: {e:#}");
            (None, Some(format!("{name}: {e:#}")))
        }
    };
    if let Some(w) = window.as_ref().filter(|w| w.ticks_missing > 0) {
        eprintln!("warning: {name}: {} tick(s) of the error window are missing from {}", w.ticks_missing, trace_path.display());
    }
    let row = Row {
        profile: profile.to_owned(),
        who: "galfenold",
        lookahead: Some(variant.enabled),
        lateness: crate::telemetry::read_hlog(&prefix.with_extension("hlog"))?
            .remove("wake_lateness")
            .unwrap_or_else(crate::telemetry::empty_histogram),
        overruns: Some(recording.overruns),
        late_samples: Some(recording.late_samples),
        io_predicted_ticks: Some(io.predicted),
        io_held_ticks: Some(io.held),
        max_error_um: window.as_ref().map(|w| w.max_error_um),
        max_error_true_um: window.as_ref().and_then(|w| w.max_error_true_um),
        trace: Some(trace_path),
    };
    Ok(DaemonRun { row, run: window.map(|window| ProfileRun { name, window, recording }), error_failure })
}

/// The load of a profile on `cpu` for `seconds` (None: idle).
fn load(profile: &str, cpu: usize, seconds: u64) -> anyhow::Result<Option<Guarded>> {
    let cpu = cpu.to_string();
    let timeout = format!("{seconds}s");
    let mut cmd = match profile {
        "idle" => return Ok(None),
        "cpu" => {
            let mut c = Command::new("stress-ng");
            c.args(["--cpu", "2", "--taskset", &cpu, "--timeout", &timeout, "--quiet"]);
            c
        }
        "memio" => {
            let mut c = Command::new("stress-ng");
            c.args([
                "--vm",
                "1",
                "--vm-bytes",
                "256M",
                "--io",
                "1",
                "--hdd",
                "1",
                "--hdd-bytes",
                "64M",
                "--temp-path",
                "/tmp",
                "--taskset",
                &cpu,
                "--timeout",
                &timeout,
                "--quiet",
            ]);
            c
        }
        "sched" => {
            let mut c = Command::new("taskset");
            c.args(["-c", &cpu, "hackbench", "-g", "4", "-l", "100000000", "-s", "512"]);
            c
        }
        other => bail!(BadInput(format!("--profiles: unknown profile \"{other}\"; expected idle, cpu, memio, sched"))),
    };
    let tool = if profile == "sched" { "hackbench" } else { "stress-ng" };
    let g = Guarded::spawn_group("load", cmd.stdout(Stdio::null()).stderr(Stdio::null())).with_context(|| {
        format!("starting the {profile} load ({tool}: Debian packages stress-ng and rt-tests; scripts/test installs them)")
    })?;
    std::thread::sleep(Duration::from_millis(500));
    Ok(Some(g))
}

/// cyclictest at 100 µs on `cpu` at `priority` for `loops` cycles, as an HdrHistogram in ns.
fn cyclictest(priority: u8, cpu: usize, loops: u64) -> anyhow::Result<Histogram<u64>> {
    Ok(galfenol_rt::cyclictest::run(priority, cpu, 100, loops)?)
}

pub fn run(args: LoadtestArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    if args.duration_s == 0 {
        return Err(BadInput("--duration-s must be at least 1".into()).into());
    }
    let profiles: Vec<String> = args.profiles.iter().map(|p| p.trim().to_owned()).collect();
    for p in &profiles {
        if !["idle", "cpu", "memio", "sched"].contains(&p.as_str()) {
            return Err(BadInput(format!("--profiles: unknown profile \"{p}\"; expected idle, cpu, memio, sched")).into());
        }
    }
    let Some(scenario) = config.scenario(SCENARIO) else {
        return Err(BadInput(format!("{} has no scenario named \"{SCENARIO}\" (the load test runs it)", args.config.display())).into());
    };
    super::prepare_out_dir(&args.out)?;
    let variants = variants(&args)?;
    let (rt_cpu, priority) = (config.daemon.cpu, config.daemon.priority);
    let other_cpu = *config.daemon.helper_cpus.first().unwrap_or(&0);
    let period_s = config.sample_period_s();
    // Whole runs of the scenario covering --duration-s (at least one): the daemon stops by itself
    // and its last trace is complete, window included (a run stopped by a signal is cut short).
    let runs = ((args.duration_s as f64 / scenario.duration_s).ceil() as usize).max(1);
    let daemon_s = runs as f64 * scenario.duration_s;
    let trace_name = galfenol_experiment::output::trace_file_name(&config.family, SCENARIO, config.controller.kind.name());
    let looks = variants.iter().map(Variant::word).collect::<Vec<_>>().join(", then ");
    eprintln!(
        "load test: loop on CPU {rt_cpu} at SCHED_FIFO {priority}; simulator, load and clients on CPU {other_cpu}; per profile and look-ahead ({looks}) {runs} run(s) of {SCENARIO} ({daemon_s} s), then cyclictest for {} s",
        args.duration_s
    );
    let irqs = galfenol_rt::irq::IrqMove::apply(rt_cpu, other_cpu);
    eprintln!(
        "IRQs: {} moved from CPU {rt_cpu} to CPU {other_cpu} for the test (restored afterwards), {} refused by the kernel",
        irqs.changed(),
        irqs.refused()
    );
    let setup = Setup { args: &args, other_cpu, runs, daemon_s, period_s, scenario, trace_name: trace_name.clone() };
    let mut rows = Vec::new();
    let mut runs_done: Vec<ProfileRun> = Vec::new();
    let mut error_failures: Vec<String> = Vec::new();
    for profile in &profiles {
        let lo = load(profile, other_cpu, (daemon_s.ceil() as u64) * variants.len() as u64 + args.duration_s + 30)?;
        for variant in &variants {
            let done = run_daemon(&setup, profile, variant)?;
            rows.push(done.row);
            runs_done.extend(done.run);
            error_failures.extend(done.error_failure);
        }

        eprintln!("== {profile}: cyclictest under the same load");
        let ct = cyclictest(priority, rt_cpu, args.duration_s * 10_000)?;
        write_hlog(&args.out.join(format!("{profile}-cyclictest.hlog")), "wake_lateness", &ct, args.duration_s)?;
        rows.push(Row {
            profile: profile.clone(),
            who: "cyclictest",
            lookahead: None,
            lateness: ct,
            overruns: None,
            late_samples: None,
            io_predicted_ticks: None,
            io_held_ticks: None,
            max_error_um: None,
            max_error_true_um: None,
            trace: None,
        });
        drop(lo);
    }

    let us = |h: &Histogram<u64>, q: f64| format!("{:.1}", h.value_at_quantile(q) as f64 / 1e3);
    let um = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.4}"));
    let mut table = Table::new();
    table.load_preset(UTF8_FULL_CONDENSED);
    table.set_header([
        "profile",
        "",
        "look-ahead",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "p99.99 µs",
        "max µs",
        "overruns",
        "late samples",
        "predicted ticks",
        "held ticks",
        "max error µm (measured)",
        "(true)",
    ]);
    let count = |v: Option<u64>| v.map_or("—".into(), |v| v.to_string());
    for r in &rows {
        table.add_row([
            r.profile.clone(),
            r.who.to_owned(),
            r.lookahead.map_or("—", |on| if on { "on" } else { "off" }).to_owned(),
            us(&r.lateness, 0.5),
            us(&r.lateness, 0.99),
            us(&r.lateness, 0.999),
            us(&r.lateness, 0.9999),
            format!("{:.1}", r.lateness.max() as f64 / 1e3),
            count(r.overruns),
            count(r.late_samples),
            count(r.io_predicted_ticks),
            count(r.io_held_ticks),
            um(r.max_error_um),
            um(r.max_error_true_um),
        ]);
    }
    println!(
        "wake lateness at 10 kHz on CPU {rt_cpu}, SCHED_FIFO {priority}: galfenold {runs} run(s) of {SCENARIO} ({daemon_s} s) per look-ahead, cyclictest {} s per row (a virtual machine is not a real-time PC)",
        args.duration_s
    );
    println!("{table}");
    println!(
        "max error µm: max |x_d − y_meas| (measured) and max |x_d − y_true| (true, the simulator's noise-free position) over the {SCENARIO} error window [{}, {}] s of the last of {runs} run(s), from the daemon's trace <profile>-lookahead-<on|off>-trace/{trace_name}; predicted / held ticks: over all {runs} run(s), the ticks the I/O side played a predicted command or held the last one over because the loop was late (its runs.csv)",
        scenario.error_window_s[0], scenario.error_window_s[1]
    );
    if let Some(t) = lookahead_table(&rows) {
        println!("what the look-ahead bought under each load (max |x_d − y_true| over the error window, µm):");
        println!("{t}");
    }

    let mut written: Vec<PathBuf> = Vec::new();
    let spectra: Vec<Series> = rows
        .iter()
        .filter(|r| !r.lateness.is_empty())
        .map(|r| Series {
            name: match r.lookahead {
                Some(on) => format!("{} {} look-ahead {}", r.profile, r.who, if on { "on" } else { "off" }),
                None => format!("{} {}", r.profile, r.who),
            },
            points: plots::spectrum(&r.lateness),
        })
        .collect();
    written.extend(plots::latency(&args.out.join("loadtest"), "wake lateness: galfenold vs cyclictest under load", &spectra)?);

    // True error if every profile has it (one quantity on the axis), else measured.
    let kind = if runs_done.iter().all(|r| r.window.max_error_true_um.is_some()) { ErrorKind::True } else { ErrorKind::Measured };
    let mut scatter = Vec::new();
    for r in &runs_done {
        let p = pair(&r.window.ticks, &r.recording.last_run, kind);
        if p.unpaired > 0 || p.no_error > 0 {
            eprintln!(
                "note: {}: {} of {} window tick(s) plotted ({} without a recorded latency, {} without {} error)",
                r.name,
                p.points.len(),
                r.window.ticks.len(),
                p.unpaired,
                p.no_error,
                if kind == ErrorKind::True { "a true" } else { "a measured" }
            );
        }
        scatter.push(Series { name: r.name.clone(), points: p.points });
    }
    if scatter.iter().any(|s| !s.points.is_empty()) {
        let title = format!("{SCENARIO}: tracking error against end-to-end latency, error window, per tick");
        written.push(plots::error_vs_latency(&args.out.join("loadtest-error-vs-latency.png"), &title, kind.axis_label(), &scatter)?);
    } else {
        eprintln!("note: no tick to plot error against latency (see the errors above)");
    }
    let summary = args.out.join("loadtest.csv");
    write_summary(&summary, &rows)?;
    written.push(summary);
    println!(
        "wrote the configurations (config-lookahead-<on|off>.toml), the .hlog files, the recordings, the daemon's traces and runs.csv (<profile>-lookahead-<on|off>-trace/) and {} to {}",
        written.iter().map(|f| f.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect::<Vec<_>>().join(", "),
        args.out.display()
    );
    if !error_failures.is_empty() {
        bail!("no tracking error for {} daemon run(s): {}", error_failures.len(), error_failures.join("; "));
    }
    Ok(())
}
