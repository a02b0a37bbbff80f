//! `galfenol loadtest`: the documented 2-core layout (daemon loop on its real-time CPU, simulator,
//! load and clients on the other) under load profiles, each for a set duration, then cyclictest at
//! the same period, priority and CPU under the same load; a side-by-side table, the .hlog files and
//! a PNG comparing the distributions.
//!
//! Starts and stops every process it uses; leaves nothing running.

use crate::cli::LoadtestArgs;
use crate::exit::BadInput;
use crate::launch::{Guarded, sibling, start_plant_sim};
use crate::plots::{self, Series};
use anyhow::{Context, bail};
use comfy_table::{Table, presets::UTF8_FULL_CONDENSED};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// One row of the table.
struct Row {
    profile: String,
    who: &'static str,
    lateness: Histogram<u64>,
    overruns: Option<u64>,
    late_samples: Option<u64>,
    max_error_um: Option<f64>,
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

/// Overruns, stale samples and max |error| (µm) of a recording.
fn recording_counts(csv_path: &Path) -> anyhow::Result<(u64, u64, f64)> {
    let mut r = csv::Reader::from_path(csv_path).with_context(|| format!("reading {}", csv_path.display()))?;
    let (mut overruns, mut stale, mut max_error) = (0u64, 0u64, 0.0f64);
    for rec in r.records() {
        let rec = rec?;
        let flags: u32 = rec[7].parse().unwrap_or(0);
        overruns += u64::from(flags & galfenol_bus::telemetry::TraceFlags::OVERRUN != 0);
        stale += u64::from(flags & galfenol_bus::telemetry::TraceFlags::STALE_SAMPLE != 0);
        max_error = max_error.max(rec[10].parse::<f64>().unwrap_or(0.0).abs() * 1e6);
    }
    Ok((overruns, stale, max_error))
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
    if config.scenario("1hz").is_none() {
        return Err(BadInput(format!("{} has no scenario named \"1hz\" (the load test runs it)", args.config.display())).into());
    }
    super::prepare_out_dir(&args.out)?;
    let (rt_cpu, priority) = (config.daemon.cpu, config.daemon.priority);
    let other_cpu = *config.daemon.helper_cpus.first().unwrap_or(&0);
    eprintln!(
        "load test: loop on CPU {rt_cpu} at SCHED_FIFO {priority}; simulator, load and clients on CPU {other_cpu}; {} s per profile",
        args.duration_s
    );
    let irqs = IrqMove::apply(rt_cpu, other_cpu);
    eprintln!(
        "IRQs: {} moved from CPU {rt_cpu} to CPU {other_cpu} for the test (restored afterwards), {} refused by the kernel",
        irqs.changed.len(),
        irqs.refused
    );
    let mut rows = Vec::new();
    for profile in &profiles {
        eprintln!("== {profile}: galfenold + galfenol-plant-sim under load");
        let instance = format!("loadtest-{}-{profile}", std::process::id());
        let config_arg = args.config.display().to_string();
        let common = ["--config".to_owned(), config_arg, "--instance".to_owned(), instance.clone()];
        let lo = load(profile, other_cpu, args.duration_s * 2 + 10)?;
        let mut sim = start_plant_sim(&common)?;
        let mut daemon = Guarded::spawn(
            "galfenold",
            Command::new(sibling("galfenold")?)
                .args(&common)
                .args(["--forever", "--scenario", "1hz"])
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        )?;
        let prefix = args.out.join(format!("{profile}-galfenold"));
        let recorder = Guarded::spawn(
            "galfenol record",
            // Clients run on the other CPU, as the layout says; the recorder is the measuring
            // harness, so it runs ahead of the load there (nice -15) or a scheduler storm starves it.
            Command::new("taskset")
                .arg("-c")
                .arg(other_cpu.to_string())
                .args(["nice", "-n", "-15"])
                .arg(std::env::current_exe()?)
                .args([
                    "record",
                    "--instance",
                    &instance,
                    "--wait-s",
                    "10",
                    "--duration-s",
                    &args.duration_s.to_string(),
                    "--out",
                    prefix.to_str().context("path")?,
                ])
                .stdout(Stdio::null()),
        )?;
        let rec_status = recorder.wait(Duration::from_secs(args.duration_s + 60))?;
        daemon.terminate();
        daemon.wait(Duration::from_secs(10))?;
        sim.terminate();
        sim.wait(Duration::from_secs(10))?;
        if !rec_status.success() {
            bail!("the recorder failed during the {profile} profile ({rec_status})");
        }
        let (overruns, stale, max_error) = recording_counts(&prefix.with_extension("csv"))?;
        rows.push(Row {
            profile: profile.clone(),
            who: "galfenold",
            lateness: crate::telemetry::read_hlog(&prefix.with_extension("hlog"))?
                .remove("wake_lateness")
                .unwrap_or_else(crate::telemetry::empty_histogram),
            overruns: Some(overruns),
            late_samples: Some(stale),
            max_error_um: Some(max_error),
        });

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
        });
        drop(lo);
    }

    let us = |h: &Histogram<u64>, q: f64| format!("{:.1}", h.value_at_quantile(q) as f64 / 1e3);
    let mut table = Table::new();
    table.load_preset(UTF8_FULL_CONDENSED);
    table.set_header(["profile", "", "p50 µs", "p99 µs", "p99.9 µs", "p99.99 µs", "max µs", "overruns", "late samples", "max |error| µm"]);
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
            r.max_error_um.map_or("—".into(), |v| format!("{v:.4}")),
        ]);
    }
    println!(
        "wake lateness at 10 kHz on CPU {rt_cpu}, SCHED_FIFO {priority}, {} s per row (a virtual machine is not a real-time PC)",
        args.duration_s
    );
    println!("{table}");
    let spectra: Vec<Series> = rows
        .iter()
        .filter(|r| !r.lateness.is_empty())
        .map(|r| Series { name: format!("{} {}", r.profile, r.who), points: plots::spectrum(&r.lateness) })
        .collect();
    let files: Vec<PathBuf> = plots::latency(&args.out.join("loadtest"), "wake lateness: galfenold vs cyclictest under load", &spectra)?;
    println!(
        "wrote the .hlog files and {} to {}",
        files.iter().map(|f| f.file_name().unwrap_or_default().to_string_lossy().into_owned()).collect::<Vec<_>>().join(", "),
        args.out.display()
    );
    Ok(())
}
