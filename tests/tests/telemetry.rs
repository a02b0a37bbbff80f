//! Telemetry from the real daemon: clients attach and detach (and one is SIGSTOPped) without
//! disturbing the loop; the recorder is gapless over more than 100 000 ticks and its .hlog reads
//! back through the hdrhistogram crate; a monitor with no daemon says so.

use base64::Engine;
use galfenol_tests::{Proc, bin, config_variant_text, csv_rows, services_of, start_daemon, start_plant_sim, unique_instance};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Real-time processes: one test at a time on this machine (see `realtime_lock`).
fn serial() -> galfenol_tests::RealtimeLock {
    galfenol_tests::realtime_lock()
}

fn monitor(instance: &str, lines: u32) -> Proc {
    Proc::spawn(
        "galfenol monitor",
        Command::new(bin("galfenol"))
            .args(["monitor", "--plain", "--instance", instance, "--lines", &lines.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
}

fn record(instance: &str, out: &std::path::Path, extra: &[&str]) -> Proc {
    Proc::spawn(
        "galfenol record",
        Command::new(bin("galfenol"))
            .args(["record", "--instance", instance, "--out", out.to_str().unwrap(), "--wait-s", "20"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
}

#[test]
fn clients_attach_detach_and_stop_without_disturbing_the_loop() {
    let _serial = serial();
    let instance = unique_instance("clients");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("six.toml");
    std::fs::write(
        &config,
        config_variant_text(
            "config/default.toml",
            &[("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", "duration_s = 6.0\nerror_window_s = [1.0, 6.0]")],
        ),
    )
    .unwrap();
    let sim = start_plant_sim(&config, &instance, &[]);
    let daemon = start_daemon(&config, &instance, &["--scenario", "1hz", "--trace-dir", dir.path().to_str().unwrap()]);
    // A recorder stopped (SIGSTOP) for longer than its buffer holds (2.56 s), then continued.
    let stopped = record(&instance, &dir.path().join("stopped"), &[]);
    std::thread::sleep(Duration::from_millis(400));
    stopped.signal(libc::SIGSTOP);
    let stopped_at = std::time::Instant::now();
    // Monitors come and go while it is stopped.
    let first = monitor(&instance, 1).wait_with_output(Duration::from_secs(20));
    let quick = record(&instance, &dir.path().join("quick"), &["--duration-s", "0.5"]).wait_with_output(Duration::from_secs(20));
    let second = monitor(&instance, 1).wait_with_output(Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(3500).saturating_sub(stopped_at.elapsed()));
    stopped.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(500));
    stopped.signal(libc::SIGINT);
    let stopped_out = stopped.wait_with_output(Duration::from_secs(30));
    assert!(daemon.wait(Duration::from_secs(60)).success());
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));

    for m in [&first, &second] {
        let text = String::from_utf8_lossy(&m.stdout);
        assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
        assert!(text.contains("lab/1hz hobdob RUNNING") && text.contains("lateness p50"), "{text}");
    }
    assert!(String::from_utf8_lossy(&quick.stdout).contains("gapless"), "{}", String::from_utf8_lossy(&quick.stdout));
    // The stopped recorder fell behind: it must say so, not stay silent.
    let text = String::from_utf8_lossy(&stopped_out.stdout);
    assert!(stopped_out.status.success(), "{}", String::from_utf8_lossy(&stopped_out.stderr));
    assert!(text.contains("GAPS:"), "a recorder stopped for 3.5 s must report its gaps: {text}");

    // The loop did not notice any of it: every tick accounted for, nothing dropped.
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    let n = |k: &str| r[k].parse::<u64>().unwrap();
    assert_eq!(r["end"], "Completed");
    assert_eq!(n("ticks"), 60_000);
    assert_eq!(n("records_dropped"), 0);
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

#[test]
fn recorder_is_gapless_over_100k_ticks_and_its_hlog_reads_back() {
    let _serial = serial();
    let instance = unique_instance("record");
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("long.toml");
    std::fs::write(
        &cfg,
        config_variant_text(
            "config/default.toml",
            &[("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", "duration_s = 12.0\nerror_window_s = [1.0, 12.0]")],
        ),
    )
    .unwrap();
    let prefix = dir.path().join("rec");
    let recorder = record(&instance, &prefix, &[]);
    let sim = start_plant_sim(&cfg, &instance, &["--no-rt"]);
    let daemon = start_daemon(&cfg, &instance, &["--scenario", "1hz", "--mode", "lockstep", "--no-rt"]);
    assert!(daemon.wait(Duration::from_secs(120)).success());
    std::thread::sleep(Duration::from_millis(500));
    recorder.signal(libc::SIGINT);
    let out = recorder.wait_with_output(Duration::from_secs(20));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("gapless"), "{text}");

    // The CSV: consecutive ticks, at least 100 000 of them, ending with the run's last tick.
    let rows = csv_rows(&prefix.with_extension("csv"));
    assert!(rows.len() >= 100_000, "{} rows", rows.len());
    let ks: Vec<u64> = rows.iter().map(|r| r["k"].parse().unwrap()).collect();
    assert!(ks.windows(2).all(|w| w[1] == w[0] + 1), "ticks are consecutive");
    assert_eq!(*ks.last().unwrap(), 119_999);

    // The .hlog: every interval decodes with the hdrhistogram crate; the four tags are there; the
    // compute histogram counts the ticks the CSV has (within the first interval, which may have
    // started before the recorder attached).
    let log = std::fs::read(prefix.with_extension("hlog")).unwrap();
    let mut counts = std::collections::BTreeMap::<String, u64>::new();
    let mut max_interval = 0u64;
    let mut intervals = 0;
    for entry in IntervalLogIterator::new(&log) {
        if let LogEntry::Interval(h) = entry.expect("every .hlog line parses") {
            let tag = h.tag().expect("tagged").as_str().to_owned();
            let bytes = base64::engine::general_purpose::STANDARD.decode(h.encoded_histogram()).expect("base64");
            let hist: hdrhistogram::Histogram<u64> = Deserializer::new().deserialize(&mut &bytes[..]).expect("histogram decodes");
            *counts.entry(tag.clone()).or_default() += hist.len();
            if tag == "compute" {
                max_interval = max_interval.max(hist.len());
                intervals += 1;
            }
        }
    }
    assert!(intervals > 5);
    assert!(counts.contains_key("compute") && counts.contains_key("io_round_trip"), "{counts:?}");
    let compute = counts["compute"];
    let csv_ticks = rows.len() as u64;
    assert!(compute >= csv_ticks && compute <= csv_ticks + max_interval, "compute histogram counts {compute} ticks, the CSV {csv_ticks}");
}

#[test]
fn monitor_without_daemon_says_so() {
    let out = monitor(&unique_instance("none"), 1).wait_with_output(Duration::from_secs(20));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no daemon is running for instance"), "{err}");
}
