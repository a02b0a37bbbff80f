//! `galfenol loadtest`: the documented 2-core layout (daemon loop on its real-time CPU, simulator,
//! load and clients on the other) under load profiles, each for a set duration, then cyclictest at
//! the same period, priority and CPU under the same load; a side-by-side table, the .hlog files and
//! a PNG comparing the distributions.
//!
//! What the jitter costs: per profile, the tracking error over the 1hz scenario's error window,
//! measured (x_d − y_meas) and true (x_d − y_true, the simulator's noise-free position), from the
//! trace the daemon writes with `--trace-dir`; and a PNG of each tick's |error| against its
//! end-to-end latency (sent − release, from the recording), one colour per profile.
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
use anyhow::{Context, bail};
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

/// The scenario every profile runs.
const SCENARIO: &str = "1hz";

/// A profile's run of the daemon, as the error figures need it.
struct ProfileRun {
    profile: String,
    window: WindowError,
    recording: Recording,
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
    let (rt_cpu, priority) = (config.daemon.cpu, config.daemon.priority);
    let other_cpu = *config.daemon.helper_cpus.first().unwrap_or(&0);
    let period_s = config.sample_period_s();
    // Whole runs of the scenario covering --duration-s (at least one): the daemon stops by itself
    // and its last trace is complete, window included (a run stopped by a signal is cut short).
    let runs = ((args.duration_s as f64 / scenario.duration_s).ceil() as usize).max(1);
    let daemon_s = runs as f64 * scenario.duration_s;
    let trace_name = galfenol_experiment::output::trace_file_name(&config.family, SCENARIO, config.controller.kind.name());
    eprintln!(
        "load test: loop on CPU {rt_cpu} at SCHED_FIFO {priority}; simulator, load and clients on CPU {other_cpu}; per profile {runs} run(s) of {SCENARIO} ({daemon_s} s), then cyclictest for {} s",
        args.duration_s
    );
    let irqs = galfenol_rt::irq::IrqMove::apply(rt_cpu, other_cpu);
    eprintln!(
        "IRQs: {} moved from CPU {rt_cpu} to CPU {other_cpu} for the test (restored afterwards), {} refused by the kernel",
        irqs.changed(),
        irqs.refused()
    );
    let mut rows = Vec::new();
    let mut runs_done: Vec<ProfileRun> = Vec::new();
    let mut error_failures: Vec<String> = Vec::new();
    for profile in &profiles {
        eprintln!("== {profile}: galfenold + galfenol-plant-sim under load");
        let instance = format!("loadtest-{}-{profile}", std::process::id());
        let config_arg = args.config.display().to_string();
        let common = ["--config".to_owned(), config_arg, "--instance".to_owned(), instance.clone()];
        let lo = load(profile, other_cpu, daemon_s.ceil() as u64 + args.duration_s + 30)?;
        let trace_dir = args.out.join(format!("{profile}-trace"));
        let trace_path = trace_dir.join(&trace_name);
        // A trace left by an earlier load test must not pass for this one's.
        let _ = std::fs::remove_file(&trace_path);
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
        let prefix = args.out.join(format!("{profile}-galfenold"));
        let mut recorder = Guarded::spawn(
            "galfenol record",
            // Clients run on the other CPU, as the layout says; the recorder is the measuring
            // harness, so it runs ahead of the load there (nice -15) or a scheduler storm starves it.
            Command::new("taskset")
                .arg("-c")
                .arg(other_cpu.to_string())
                .args(["nice", "-n", "-15"])
                .arg(std::env::current_exe()?)
                .args(["record", "--instance", &instance, "--wait-s", "10", "--out", prefix.to_str().context("path")?])
                .stdout(Stdio::null()),
        )?;
        // The daemon stops by itself after its runs; the recorder then gets the last batches and
        // is stopped (SIGTERM: it flushes and exits 0).
        let daemon_status = daemon.wait(Duration::from_secs_f64(daemon_s + 60.0))?;
        std::thread::sleep(Duration::from_millis(500));
        recorder.terminate();
        let rec_status = recorder.wait(Duration::from_secs(20))?;
        sim.terminate();
        sim.wait(Duration::from_secs(10))?;
        if !rec_status.success() {
            bail!("the recorder failed during the {profile} profile ({rec_status}; galfenold: {daemon_status})");
        }
        if !daemon_status.success() {
            eprintln!("warning: galfenold exited with {daemon_status} in the {profile} profile");
        }
        let recording = read_recording(&prefix.with_extension("csv"))?;
        let window = match read_window_error(&trace_path, period_s, scenario.ticks, scenario.error_window_s) {
            Ok(w) => Some(w),
            Err(e) => {
                eprintln!("error: {profile}: no tracking error: {e:#}");
                error_failures.push(format!("{profile}: {e:#}"));
                None
            }
        };
        if let Some(w) = window.as_ref().filter(|w| w.ticks_missing > 0) {
            eprintln!("warning: {profile}: {} tick(s) of the error window are missing from {}", w.ticks_missing, trace_path.display());
        }
        rows.push(Row {
            profile: profile.clone(),
            who: "galfenold",
            lateness: crate::telemetry::read_hlog(&prefix.with_extension("hlog"))?
                .remove("wake_lateness")
                .unwrap_or_else(crate::telemetry::empty_histogram),
            overruns: Some(recording.overruns),
            late_samples: Some(recording.late_samples),
            max_error_um: window.as_ref().map(|w| w.max_error_um),
            max_error_true_um: window.as_ref().and_then(|w| w.max_error_true_um),
            trace: Some(trace_path),
        });
        if let Some(window) = window {
            runs_done.push(ProfileRun { profile: profile.clone(), window, recording });
        }

        eprintln!("== {profile}: cyclictest under the same load");
        let ct = cyclictest(priority, rt_cpu, args.duration_s * 10_000)?;
        write_hlog(&args.out.join(format!("{profile}-cyclictest.hlog")), "wake_lateness", &ct, args.duration_s)?;
        rows.push(Row {
            profile: profile.clone(),
            who: "cyclictest",
            lateness: ct,
            overruns: None,
            late_samples: None,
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
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "p99.99 µs",
        "max µs",
        "overruns",
        "late samples",
        "max error µm (measured)",
        "(true)",
    ]);
    for r in &rows {
        table.add_row([
            r.profile.clone(),
            r.who.to_owned(),
            us(&r.lateness, 0.5),
            us(&r.lateness, 0.99),
            us(&r.lateness, 0.999),
            us(&r.lateness, 0.9999),
            format!("{:.1}", r.lateness.max() as f64 / 1e3),
            r.overruns.map_or("—".into(), |v| v.to_string()),
            r.late_samples.map_or("—".into(), |v| v.to_string()),
            um(r.max_error_um),
            um(r.max_error_true_um),
        ]);
    }
    println!(
        "wake lateness at 10 kHz on CPU {rt_cpu}, SCHED_FIFO {priority}: galfenold {runs} run(s) of {SCENARIO} ({daemon_s} s), cyclictest {} s per row (a virtual machine is not a real-time PC)",
        args.duration_s
    );
    println!("{table}");
    println!(
        "max error µm: max |x_d − y_meas| (measured) and max |x_d − y_true| (true, the simulator's noise-free position) over the {SCENARIO} error window [{}, {}] s of the last of {runs} run(s), from the daemon's trace <profile>-trace/{trace_name}",
        scenario.error_window_s[0], scenario.error_window_s[1]
    );

    let mut written: Vec<PathBuf> = Vec::new();
    let spectra: Vec<Series> = rows
        .iter()
        .filter(|r| !r.lateness.is_empty())
        .map(|r| Series { name: format!("{} {}", r.profile, r.who), points: plots::spectrum(&r.lateness) })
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
                r.profile,
                p.points.len(),
                r.window.ticks.len(),
                p.unpaired,
                p.no_error,
                if kind == ErrorKind::True { "a true" } else { "a measured" }
            );
        }
        scatter.push(Series { name: r.profile.clone(), points: p.points });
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
        "wrote the .hlog files, the recordings, the daemon's traces (<profile>-trace/) and {} to {}",
        written.iter().map(|f| f.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect::<Vec<_>>().join(", "),
        args.out.display()
    );
    if !error_failures.is_empty() {
        bail!("no tracking error for {} profile(s): {}", error_failures.len(), error_failures.join("; "));
    }
    Ok(())
}
