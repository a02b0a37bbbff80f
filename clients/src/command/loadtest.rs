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
//! Starts and stops every process it uses; leaves nothing running.

use crate::cli::LoadtestArgs;
use crate::exit::BadInput;
use crate::launch::{Guarded, sibling, start_plant_sim};
use crate::plots::{self, Series};
use anyhow::{Context, bail};
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use galfenol_trace::{TraceRow, WINDOW_EPS_S, in_window};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// The scenario every profile runs.
const SCENARIO: &str = "1hz";

/// One row of the table and of `loadtest.csv`.
struct Row {
    profile: String,
    who: &'static str,
    /// Wake lateness, ns.
    lateness: Histogram<u64>,
    overruns: Option<u64>,
    late_samples: Option<u64>,
    /// max |x_d − y_meas| over the error window, µm.
    max_error_um: Option<f64>,
    /// max |x_d − y_true| over the error window, µm (None: the trace has no true position).
    max_error_true_um: Option<f64>,
    /// The daemon's trace the errors come from.
    trace: Option<PathBuf>,
}

impl Row {
    /// The row of `loadtest.csv`: one list of (column, value) pairs, so header and values cannot
    /// drift apart.
    fn summary_fields(&self) -> [(&'static str, String); 12] {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        let count = |v: Option<u64>| v.map_or(String::new(), |v| v.to_string());
        let q = |p: f64| self.lateness.value_at_quantile(p).to_string();
        [
            ("profile", self.profile.clone()),
            ("tool", self.who.to_owned()),
            ("wake_lateness_p50_ns", q(0.5)),
            ("wake_lateness_p99_ns", q(0.99)),
            ("wake_lateness_p999_ns", q(0.999)),
            ("wake_lateness_p9999_ns", q(0.9999)),
            ("wake_lateness_max_ns", self.lateness.max().to_string()),
            ("overruns", count(self.overruns)),
            ("late_samples", count(self.late_samples)),
            ("max_error_um", opt(self.max_error_um)),
            ("max_error_true_um", opt(self.max_error_true_um)),
            ("trace_file", self.trace.as_ref().map_or(String::new(), |p| p.display().to_string())),
        ]
    }
}

/// Write `loadtest.csv`, one line per row of the table.
fn write_summary(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    let Some(first) = rows.first() else { return Ok(()) };
    w.write_record(first.summary_fields().map(|(column, _)| column)).with_context(|| format!("writing {}", path.display()))?;
    for r in rows {
        w.write_record(r.summary_fields().map(|(_, value)| value)).with_context(|| format!("writing {}", path.display()))?;
    }
    w.flush().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// One tick of the daemon's trace inside the error window.
#[derive(Debug, Clone, Copy, PartialEq)]
struct WindowTick {
    /// Tick index in the run.
    k: u64,
    reference_m: f64,
    measured_m: f64,
    /// x_d − y_meas, m.
    error_m: f64,
    /// x_d − y_true, m; NaN on ticks without a true position (stale samples, hardware).
    error_true_m: f64,
}

/// The tracking error of one run over its scenario's error window.
#[derive(Debug, Clone, PartialEq)]
struct WindowError {
    /// max |x_d − y_meas| over the window, µm ([`galfenol_experiment::metrics`]).
    max_error_um: f64,
    /// max |x_d − y_true| over the window, µm; None if no tick in it has a true position.
    max_error_true_um: Option<f64>,
    /// The ticks in the window, in trace order.
    ticks: Vec<WindowTick>,
    /// Ticks of the window absent from the trace (records the daemon's queue dropped).
    ticks_missing: u64,
}

/// The error window of a run of `ticks` ticks at `period_s` from its trace `rows` (read from
/// `path`, named in every error). A trace that stops before the window's last tick is refused.
fn window_error(rows: &[TraceRow], path: &Path, period_s: f64, ticks: u64, window_s: [f64; 2]) -> anyhow::Result<WindowError> {
    let k_of = |t_s: f64| (t_s / period_s).round().max(0.0) as u64;
    // The window's first and last tick of the run (a window ending at the run's end has its last
    // tick one period before it).
    let first_k = ((window_s[0] - WINDOW_EPS_S) / period_s).ceil().max(0.0) as u64;
    let last_k = (((window_s[1] + WINDOW_EPS_S) / period_s).floor().max(0.0) as u64).min(ticks.saturating_sub(1));
    let Some(end_k) = rows.iter().map(|r| k_of(r.t_s)).max() else {
        bail!("{}: the trace has no ticks (the run was cut short before its first tick)", path.display());
    };
    if end_k < last_k || first_k > last_k {
        bail!(
            "{}: the trace ends at tick {end_k} (t = {:.4} s), before the end of the error window [{}, {}] s (tick {last_k}); the run was cut short",
            path.display(),
            end_k as f64 * period_s,
            window_s[0],
            window_s[1]
        );
    }
    let ticks_in: Vec<WindowTick> = rows
        .iter()
        .filter(|r| in_window(r.t_s, window_s))
        .map(|r| WindowTick {
            k: k_of(r.t_s),
            reference_m: r.signals.reference_m,
            measured_m: r.signals.measured_m,
            error_m: r.signals.error_m(),
            error_true_m: r.signals.true_error_m(),
        })
        .collect();
    let m = galfenol_experiment::metrics(rows, None, window_s);
    let has_true = ticks_in.iter().any(|t| t.error_true_m.is_finite());
    Ok(WindowError {
        max_error_um: m.max_error_um,
        max_error_true_um: has_true.then_some(m.max_error_true_um),
        ticks_missing: (last_k - first_k + 1).saturating_sub(ticks_in.len() as u64),
        ticks: ticks_in,
    })
}

/// [`window_error`] of the trace file the daemon wrote at `path`.
fn read_window_error(path: &Path, period_s: f64, ticks: u64, window_s: [f64; 2]) -> anyhow::Result<WindowError> {
    if !path.exists() {
        bail!(
            "{}: galfenold wrote no trace there (it was run with --trace-dir {})",
            path.display(),
            path.parent().unwrap_or(path).display()
        );
    }
    let rows = galfenol_experiment::output::read_trace(path).with_context(|| format!("reading the daemon's trace {}", path.display()))?;
    window_error(&rows, path, period_s, ticks, window_s)
}

/// One tick of a recording (`galfenol record` CSV).
#[derive(Debug, Clone, Copy, PartialEq)]
struct RecordedTick {
    k: u64,
    /// sent − release, ns (0 if unknown).
    end_to_end_ns: u64,
    reference_m: f64,
    measured_m: f64,
}

/// What the load test takes from a recording.
#[derive(Debug, Clone, PartialEq, Default)]
struct Recording {
    /// Over every tick recorded.
    overruns: u64,
    /// Ticks with a stale sample, over every tick recorded.
    late_samples: u64,
    /// The ticks of the last run recorded (a run repeats its tick indices, so a new one starts
    /// where k goes back or the run id changes).
    last_run: Vec<RecordedTick>,
}

/// Read a `galfenol record` CSV; columns are found by name and every error names the file.
fn read_recording(csv_path: &Path) -> anyhow::Result<Recording> {
    use galfenol_bus::telemetry::TraceFlags;
    let mut r = csv::Reader::from_path(csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let header = r.headers().with_context(|| format!("reading {}", csv_path.display()))?.clone();
    let column = |name: &str| {
        header.iter().position(|h| h == name).with_context(|| format!("{}: no column {name} (header: {header:?})", csv_path.display()))
    };
    let [run_c, k_c, e2e_c, flags_c, x_d_c, y_c] =
        [column("run_id")?, column("k")?, column("end_to_end_ns")?, column("flags")?, column("x_d_m")?, column("y_meas_m")?];
    let mut out = Recording::default();
    let mut last: Option<(u32, u64)> = None;
    for (i, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("reading {}", csv_path.display()))?;
        let line = i + 2;
        fn field<T: std::str::FromStr>(rec: &csv::StringRecord, c: usize, name: &str, path: &Path, line: usize) -> anyhow::Result<T> {
            rec.get(c).and_then(|v| v.parse().ok()).with_context(|| format!("{} line {line}: {name} is not a number", path.display()))
        }
        let run_id: u32 = field(&rec, run_c, "run_id", csv_path, line)?;
        let tick = RecordedTick {
            k: field(&rec, k_c, "k", csv_path, line)?,
            end_to_end_ns: field(&rec, e2e_c, "end_to_end_ns", csv_path, line)?,
            reference_m: field(&rec, x_d_c, "x_d_m", csv_path, line)?,
            measured_m: field(&rec, y_c, "y_meas_m", csv_path, line)?,
        };
        let flags: u32 = field(&rec, flags_c, "flags", csv_path, line)?;
        out.overruns += u64::from(flags & TraceFlags::OVERRUN != 0);
        out.late_samples += u64::from(flags & TraceFlags::STALE_SAMPLE != 0);
        if last.is_some_and(|(run, k)| run != run_id || tick.k <= k) {
            out.last_run.clear();
        }
        last = Some((run_id, tick.k));
        out.last_run.push(tick);
    }
    Ok(out)
}

/// Which error the error-against-latency figure shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ErrorKind {
    /// x_d − y_true.
    True,
    /// x_d − y_meas.
    Measured,
}

impl ErrorKind {
    fn axis_label(self) -> &'static str {
        match self {
            Self::True => "per-tick |x_d − y_true| [µm]",
            Self::Measured => "per-tick |x_d − y_meas| [µm]",
        }
    }
}

/// The window's ticks paired with their latency.
#[derive(Debug, Clone, PartialEq, Default)]
struct Pairing {
    /// (end-to-end latency µs, |error| µm), one per paired tick, in trace order.
    points: Vec<(f64, f64)>,
    /// Window ticks with no recorded latency for the same tick of the same run.
    unpaired: usize,
    /// Window ticks without the error asked for (no true position on that tick).
    no_error: usize,
}

/// Pair each tick of the window with the recorded tick of the same index, if that is the same
/// tick of the same run: the recording's x_d and y_meas equal the trace's to the bit (both are the
/// daemon's own values), which tells the run apart from an earlier run of the same scenario.
fn pair(window: &[WindowTick], recorded: &[RecordedTick], kind: ErrorKind) -> Pairing {
    let by_k: HashMap<u64, &RecordedTick> = recorded.iter().map(|r| (r.k, r)).collect();
    let mut out = Pairing::default();
    for t in window {
        let error_m = match kind {
            ErrorKind::True => t.error_true_m,
            ErrorKind::Measured => t.error_m,
        };
        if !error_m.is_finite() {
            out.no_error += 1;
            continue;
        }
        match by_k.get(&t.k) {
            Some(r)
                if r.end_to_end_ns > 0
                    && r.reference_m.to_bits() == t.reference_m.to_bits()
                    && r.measured_m.to_bits() == t.measured_m.to_bits() =>
            {
                out.points.push((r.end_to_end_ns as f64 / 1e3, error_m.abs() * 1e6));
            }
            _ => out.unpaired += 1,
        }
    }
    out
}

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

fn write_hlog(path: &Path, tag: &str, h: &Histogram<u64>, seconds: u64) -> anyhow::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?);
    let mut ser = V2DeflateSerializer::new();
    let mut log = IntervalLogWriterBuilder::new().with_start_time(std::time::SystemTime::now()).begin_log_with(&mut file, &mut ser)?;
    log.write_histogram(h, Duration::ZERO, Duration::from_secs(seconds), Tag::new(tag))
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
    drop(log);
    std::io::Write::flush(&mut file)?;
    Ok(())
}

/// IRQ affinities changed for the load test, restored on drop.
struct IrqMove {
    /// (smp_affinity_list path, original value).
    changed: Vec<(PathBuf, String)>,
    refused: usize,
}

impl IrqMove {
    /// Move every IRQ that may run on `rt_cpu` to `other_cpu`, where the kernel allows it.
    fn apply(rt_cpu: usize, other_cpu: usize) -> Self {
        let mut m = IrqMove { changed: Vec::new(), refused: 0 };
        let Ok(dir) = std::fs::read_dir("/proc/irq") else { return m };
        for e in dir.filter_map(Result::ok) {
            let path = e.path().join("smp_affinity_list");
            let Ok(original) = std::fs::read_to_string(&path) else { continue };
            if !galfenol_rt::doctor::parse_cpu_list(&original).contains(&rt_cpu) {
                continue;
            }
            match std::fs::write(&path, other_cpu.to_string()) {
                Ok(()) => m.changed.push((path, original.trim().to_owned())),
                Err(_) => m.refused += 1,
            }
        }
        m
    }
}

impl Drop for IrqMove {
    fn drop(&mut self) {
        for (path, original) in &self.changed {
            let _ = std::fs::write(path, original);
        }
    }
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
    let irqs = IrqMove::apply(rt_cpu, other_cpu);
    eprintln!(
        "IRQs: {} moved from CPU {rt_cpu} to CPU {other_cpu} for the test (restored afterwards), {} refused by the kernel",
        irqs.changed.len(),
        irqs.refused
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

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_trace::TickSignals;

    const T: f64 = 1e-4;

    /// A trace row as the daemon writes it: t = k·T, x_d, y_meas, y_true.
    fn row(k: u64, x_d_m: f64, y_meas_m: f64, y_true_m: f64) -> TraceRow {
        TraceRow {
            t_s: k as f64 * T,
            signals: TickSignals { reference_m: x_d_m, measured_m: y_meas_m, true_m: y_true_m, ..Default::default() },
            clamped: false,
        }
    }

    /// A 3 s run at 10 kHz (the lab 1hz scenario: 30 000 ticks) with error 1 nm measured and
    /// 0.5 nm true everywhere, and the given (k, measured error m, true error m) put in.
    fn run_1hz(special: &[(u64, f64, f64)]) -> Vec<TraceRow> {
        (0..30_000)
            .map(|k| {
                let x_d = 1.5e-6 * (k as f64 * T * std::f64::consts::TAU).sin();
                let (e, e_true) = special.iter().find(|s| s.0 == k).map_or((1e-9, 0.5e-9), |s| (s.1, s.2));
                row(k, x_d, x_d - e, x_d - e_true)
            })
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * b.abs().max(1e-12)
    }

    #[test]
    fn window_error_takes_the_scenario_window_and_nothing_outside_it() {
        // Big errors just outside [1, 3] s (ticks 9999 and before) must not count; the window's
        // edge tick 10 000 (t = 1 s up to rounding) and its last tick 29 999 must.
        let rows = run_1hz(&[(9_999, 9e-6, 9e-6), (0, 7e-6, 7e-6), (10_000, 2e-9, -3e-9), (29_999, -4e-9, 1e-9), (20_000, 1e-9, f64::NAN)]);
        let w = window_error(&rows, Path::new("t.csv"), T, 30_000, [1.0, 3.0]).unwrap();
        assert_eq!(w.ticks.len(), 20_000);
        assert_eq!((w.ticks[0].k, w.ticks.last().unwrap().k), (10_000, 29_999));
        assert_eq!(w.ticks_missing, 0);
        assert!(close(w.max_error_um, 0.004), "{}", w.max_error_um);
        assert!(close(w.max_error_true_um.unwrap(), 0.003), "{:?}", w.max_error_true_um);
        // The per-tick errors are the ones the metric maximised over.
        let max_tick_um = w.ticks.iter().map(|t| t.error_m.abs()).fold(0.0, f64::max) * 1e6;
        assert_eq!(max_tick_um.to_bits(), w.max_error_um.to_bits());
        assert!(w.ticks.iter().find(|t| t.k == 20_000).unwrap().error_true_m.is_nan(), "a tick without y_true stays NaN");
    }

    #[test]
    fn window_error_without_true_position_has_none_and_counts_dropped_ticks() {
        let mut rows: Vec<TraceRow> = run_1hz(&[])
            .into_iter()
            .map(|mut r| {
                r.signals.true_m = f64::NAN;
                r
            })
            .collect();
        rows.retain(|r| ![15_000, 15_001].contains(&((r.t_s / T).round() as u64)));
        let w = window_error(&rows, Path::new("t.csv"), T, 30_000, [1.0, 3.0]).unwrap();
        assert_eq!(w.max_error_true_um, None);
        assert!(close(w.max_error_um, 0.001));
        assert_eq!((w.ticks.len(), w.ticks_missing), (19_998, 2));
    }

    #[test]
    fn a_short_or_empty_trace_is_an_error_naming_the_file() {
        let path = Path::new("out/idle-trace/lab-1hz-hobdob.csv");
        let mut rows = run_1hz(&[]);
        rows.truncate(25_000); // stopped at 2.5 s
        let e = window_error(&rows, path, T, 30_000, [1.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("out/idle-trace/lab-1hz-hobdob.csv") && e.contains("cut short") && e.contains("tick 24999"), "{e}");
        // One tick short of the end is still short.
        let mut rows = run_1hz(&[]);
        rows.pop();
        assert!(window_error(&rows, path, T, 30_000, [1.0, 3.0]).is_err());
        let e = window_error(&[], path, T, 30_000, [1.0, 3.0]).unwrap_err().to_string();
        assert!(e.contains("lab-1hz-hobdob.csv") && e.contains("no ticks"), "{e}");
    }

    #[test]
    fn read_window_error_reads_the_daemons_file_and_names_a_missing_or_broken_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lab-1hz-hobdob.csv");
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("no trace"), "{e}");
        galfenol_experiment::output::write_trace(&path, &run_1hz(&[(12_345, -6e-9, 2.5e-9)])).unwrap();
        let w = read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap();
        assert!(close(w.max_error_um, 0.006) && close(w.max_error_true_um.unwrap(), 0.0025), "{w:?}");
        std::fs::write(&path, "t_s,x_d_m\n0,1\n").unwrap();
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()), "{e}");
        std::fs::write(&path, galfenol_experiment::output::TRACE_HEADER.join(",") + "\n").unwrap();
        let e = format!("{:#}", read_window_error(&path, T, 30_000, [1.0, 3.0]).unwrap_err());
        assert!(e.contains(&path.display().to_string()) && e.contains("no ticks"), "{e}");
    }

    /// A recording line: run, k, end-to-end ns, flags, x_d, y_meas (generation 0).
    fn rec_line(run: u32, k: u64, e2e_ns: u64, flags: u32, x_d: f64, y: f64) -> String {
        format!("{run},{k},{},{},1000,{e2e_ns},0,{flags},{x_d},{y},{},{y},0,0,0,0,0,,,0", k as f64 * T, e2e_ns / 2, x_d - y)
    }

    #[test]
    fn read_recording_counts_everything_and_keeps_the_last_run() {
        use galfenol_bus::telemetry::TraceFlags;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("idle-galfenold.csv");
        let mut text = super::super::record::record_header().join(",") + "\n";
        // A first run (k 0..4, one overrun and one stale sample), then the same scenario again.
        for k in 0..5 {
            let flags = match k {
                1 => TraceFlags::OVERRUN,
                3 => TraceFlags::STALE_SAMPLE | TraceFlags::LATE,
                _ => 0,
            };
            text += &(rec_line(0, k, 20_000, flags, 1e-6, 0.9e-6) + "\n");
        }
        for k in [0, 1, 3] {
            text += &(rec_line(0, k, 30_000 + k, TraceFlags::STALE_SAMPLE, 2e-6, 1.9e-6) + "\n");
        }
        std::fs::write(&path, &text).unwrap();
        let r = read_recording(&path).unwrap();
        assert_eq!((r.overruns, r.late_samples), (1, 4));
        assert_eq!(r.last_run.iter().map(|t| (t.k, t.end_to_end_ns)).collect::<Vec<_>>(), [(0, 30_000), (1, 30_001), (3, 30_003)]);
        assert_eq!((r.last_run[0].reference_m, r.last_run[0].measured_m), (2e-6, 1.9e-6));
        // A line that does not parse is named by file and line.
        std::fs::write(&path, text + "0,x,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,,,0\n").unwrap();
        let e = format!("{:#}", read_recording(&path).unwrap_err());
        assert!(e.contains("idle-galfenold.csv line 10") && e.contains(" k "), "{e}");
    }

    fn tick(k: u64, x_d: f64, y: f64, y_true: f64) -> WindowTick {
        WindowTick { k, reference_m: x_d, measured_m: y, error_m: x_d - y, error_true_m: x_d - y_true }
    }

    fn rec(k: u64, e2e_ns: u64, x_d: f64, y: f64) -> RecordedTick {
        RecordedTick { k, end_to_end_ns: e2e_ns, reference_m: x_d, measured_m: y }
    }

    #[test]
    fn pairing_joins_the_same_tick_of_the_same_run_only() {
        let window = [
            tick(3, 1e-6, 0.999e-6, 1.0005e-6),
            tick(4, 1e-6, 1.002e-6, f64::NAN),
            tick(5, 1e-6, 1.0e-6, 1.0e-6),
            tick(6, 2e-6, 1.996e-6, 1.999e-6),
            tick(7, 2e-6, 2.0e-6, 2.0e-6),
        ];
        let recorded = [
            rec(3, 15_300, 1e-6, 0.999e-6),
            rec(4, 52_000, 1e-6, 1.002e-6),
            // k 5 not recorded (a batch lost); k 6 from another run (its y_meas differs); k 7
            // with no latency (lockstep).
            rec(6, 90_000, 2e-6, 1.997e-6),
            rec(7, 0, 2e-6, 2.0e-6),
        ];
        let m = pair(&window, &recorded, ErrorKind::Measured);
        assert_eq!((m.unpaired, m.no_error), (3, 0));
        assert_eq!(m.points.len(), 2);
        assert_eq!(m.points[0].0, 15.3);
        assert!(close(m.points[0].1, 0.001) && m.points[1].0 == 52.0 && close(m.points[1].1, 0.002), "{:?}", m.points);
        let t = pair(&window, &recorded, ErrorKind::True);
        // k 4 has no true position: counted apart, not plotted.
        assert_eq!((t.unpaired, t.no_error), (3, 1));
        assert_eq!(t.points.len(), 1);
        assert!(t.points[0].0 == 15.3 && close(t.points[0].1, 0.0005), "{:?}", t.points);
    }

    #[test]
    fn summary_columns_carry_units_and_match_the_values() {
        let mut h = crate::telemetry::empty_histogram();
        for v in [10_000u64, 20_000, 30_000] {
            h.record(v).unwrap();
        }
        let rows = [
            Row {
                profile: "cpu".into(),
                who: "galfenold",
                lateness: h.clone(),
                overruns: Some(3),
                late_samples: Some(1),
                max_error_um: Some(0.0086),
                max_error_true_um: Some(0.0031),
                trace: Some(PathBuf::from("out/cpu-trace/lab-1hz-hobdob.csv")),
            },
            Row {
                profile: "cpu".into(),
                who: "cyclictest",
                lateness: h,
                overruns: None,
                late_samples: None,
                max_error_um: None,
                max_error_true_um: None,
                trace: None,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loadtest.csv");
        write_summary(&path, &rows).unwrap();
        let mut r = csv::Reader::from_path(&path).unwrap();
        let header: Vec<String> = r.headers().unwrap().iter().map(str::to_owned).collect();
        let lines: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        let get = |line: usize, name: &str| lines[line][header.iter().position(|h| h == name).unwrap()].to_owned();
        assert_eq!(lines.len(), 2);
        assert_eq!(get(0, "max_error_um"), "0.0086");
        assert_eq!(get(0, "max_error_true_um"), "0.0031");
        assert_eq!(get(0, "overruns"), "3");
        assert_eq!(get(0, "trace_file"), "out/cpu-trace/lab-1hz-hobdob.csv");
        assert_eq!(get(1, "max_error_um"), "");
        assert!(get(0, "wake_lateness_max_ns").parse::<u64>().unwrap().abs_diff(30_000) < 30, "{}", get(0, "wake_lateness_max_ns"));
        for name in &header[2..] {
            assert!(["_ns", "_um", "overruns", "late_samples", "_file"].iter().any(|u| name.ends_with(u)), "{name} carries no unit");
        }
    }
}
