//! Faults with the real processes: the I/O process killed mid-run (fault, safe state, resume with a
//! ramp, or hold until `galfenol clear-fault`), the daemon killed mid-run (the simulator applies
//! its safe state, a new daemon starts cleanly), bad samples injected by the simulator (rejected,
//! counted, published, fault after a run of them), a recorder killed mid-run (its files stay
//! readable). Each test uses its own instance; they run one at a time (real-time processes).

use galfenol_tests::{Proc, bin, config_variant_text, csv_rows, services_of, start_plant_sim, unique_instance};
use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Real-time processes: one test at a time on this machine (see `realtime_lock`).
fn serial() -> galfenol_tests::RealtimeLock {
    galfenol_tests::realtime_lock()
}

use galfenol_tests::{daemon_tracing as daemon, lab_variant as config, row_u64 as num};

/// (y_true, u) of every tick of a daemon trace.
fn trace(path: &Path) -> Vec<(f64, f64)> {
    csv_rows(path).iter().map(|r| (r["y_true_m"].parse().unwrap(), r["u_v"].parse().unwrap())).collect()
}

/// The longest run of ticks without a sample (NaN true position): [start, end).
fn longest_gap(rows: &[(f64, f64)]) -> (usize, usize) {
    let (mut best, mut start) = ((0, 0), None);
    for (i, (y, _)) in rows.iter().enumerate() {
        match (y.is_nan(), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                if i - s > best.1 - best.0 {
                    best = (s, i);
                }
                start = None;
            }
            _ => {}
        }
    }
    best
}

/// Kill the simulator mid-run, restart it, and check the daemon's trace: safe state from at most
/// `notice_ticks` after the last sample until the simulator is back, then 100 good samples at 0 V,
/// then a command bounded by the 50 ms (500-tick) ramp from 0 V to 10 V.
fn kill_and_restart_io(tag: &str, replacements: &[(&str, &str)], notice_ticks: usize) -> HashMap<String, String> {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), replacements);
    let instance = unique_instance(tag);
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    std::thread::sleep(Duration::from_millis(1200));
    sim.signal(libc::SIGKILL);
    drop(sim);
    std::thread::sleep(Duration::from_millis(300));
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let out = d.wait_with_output(Duration::from_secs(60));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("FAULTS") && stdout.contains("I/O lost"), "{stdout}");
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));

    let runs = csv_rows(&dir.path().join("runs.csv"));
    let r = runs[0].clone();
    assert_eq!(r["end"], "Completed", "the loop kept running through the fault");
    assert_eq!(num(&r, "ticks"), 30_000);
    assert!(num(&r, "faults_io_lost") >= 1 && num(&r, "recoveries") >= 1, "{r:?}");

    let rows = trace(&dir.path().join("lab-1hz-hobdob.csv"));
    let (gap_start, gap_end) = longest_gap(&rows);
    assert!(gap_end - gap_start > 1000, "the simulator was away ≥ 300 ms: gap {gap_start}..{gap_end}");
    let last_sample = gap_start - 1;
    for (k, (_, u)) in rows.iter().enumerate().take(gap_end).skip(last_sample + notice_ticks) {
        assert_eq!(*u, 0.0, "tick {k}: safe state from {notice_ticks} ticks after the last sample ({last_sample})");
    }
    // Back: 100 good samples in the safe state, then the ramp: |u| ≤ 10 V · (ticks resumed)/500.
    for (k, (_, u)) in rows.iter().enumerate().skip(gap_end).take(99) {
        assert_eq!(*u, 0.0, "tick {k}: still in the safe state while the I/O proves healthy");
    }
    let resumed = rows[gap_end..].iter().position(|(_, u)| *u != 0.0).unwrap() + gap_end;
    for (j, (_, u)) in rows[resumed..resumed + 500].iter().enumerate() {
        assert!(u.abs() <= 10.0 * (j + 1) as f64 / 500.0 + 1e-12, "tick {}: {u} V jumps above the ramp", resumed + j);
    }
    r
}

#[test]
fn io_process_killed_fault_safe_state_then_bumpless_resume() {
    // Default detection: the I/O process's exit (pidfd) or 20 missing samples, whichever is first.
    let r = kill_and_restart_io("kill-io", &[], 20);
    let _ = r;
}

#[test]
fn io_process_killed_noticed_within_two_ticks_when_configured() {
    // With max_consecutive_misses = 2 the fault comes exactly 2 ticks after the last sample.
    kill_and_restart_io("kill-io-2", &[("max_consecutive_misses = 20", "max_consecutive_misses = 2")], 2);
}

#[test]
fn hold_policy_stays_in_fault_until_cleared_and_the_monitor_shows_it() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[("on_recovery = \"resume\"", "on_recovery = \"hold\""), ("duration_s = 3.0", "duration_s = 8.0")]);
    let instance = unique_instance("hold");
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    std::thread::sleep(Duration::from_millis(1000));
    sim.signal(libc::SIGKILL);
    drop(sim);
    std::thread::sleep(Duration::from_millis(200));
    let sim = start_plant_sim(&cfg, &instance, &[]);
    // The I/O is back and healthy, but the daemon holds the fault: the monitor says so.
    std::thread::sleep(Duration::from_millis(300));
    let monitor = Command::new(bin("galfenol")).args(["monitor", "--instance", &instance, "--plain", "--lines", "1"]).output().unwrap();
    let line = String::from_utf8_lossy(&monitor.stdout);
    assert!(monitor.status.success(), "{line}{}", String::from_utf8_lossy(&monitor.stderr));
    assert!(line.contains("FAULT: I/O process lost") && line.contains("galfenol clear-fault"), "{line}");
    // A set in this fault: the loop (which alone knows it is in fault) hands the law back declined,
    // and the set never became live.
    let set = Command::new(bin("galfenol")).args(["set", "--instance", &instance, "controller.dob.bandwidth_hz=450"]).output().unwrap();
    let err = String::from_utf8_lossy(&set.stderr);
    assert_eq!(set.status.code(), Some(2), "{}{err}", String::from_utf8_lossy(&set.stdout));
    assert!(err.contains("in fault (I/O process lost)") && err.contains("nothing changed"), "{err}");
    let params = Command::new(bin("galfenol")).args(["params", "--instance", &instance]).output().unwrap();
    let shown = String::from_utf8_lossy(&params.stdout);
    assert!(shown.starts_with("# parameter generation 0\n") && !shown.contains("bandwidth_hz = 450"), "{shown}");
    // A clear is a latch: accepted only while the I/O is healthy, refused (exit 2, with the
    // reason) and never remembered otherwise. A machine stall may keep the returning I/O from
    // its healthy ticks for a while: send it again until accepted, as an operator would.
    let mut refusals = 0;
    let said = loop {
        let clear = Command::new(bin("galfenol")).args(["clear-fault", "--instance", &instance]).output().unwrap();
        let said = String::from_utf8_lossy(&clear.stdout).into_owned();
        if clear.status.success() {
            break said;
        }
        let err = String::from_utf8_lossy(&clear.stderr);
        assert_eq!(clear.status.code(), Some(2), "{said}{err}");
        assert!(err.contains("I/O lost since tick") && err.contains("not remembered"), "{err}");
        refusals += 1;
        assert!(refusals < 20, "the clear was refused 20 times: {err}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(said.contains("cleared at tick") && said.contains("the run resumes"), "{said}");
    let out = d.wait_with_output(Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    // ≥: a hypervisor stall of the loop's CPU may add a fault of its own on this VM.
    assert!(num(r, "faults_io_lost") >= 1 && num(r, "recoveries") >= 1, "{r:?}");
    // Held from the kill (1.0 s) past the simulator's return (1.2 s) to the clear (≥ 2.5 s, after
    // the monitor's one-second line): far more than the 100 ticks a "resume" would have taken.
    assert!(num(r, "fault_ticks") > 10_000, "{r:?}");
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

#[test]
fn clear_fault_without_a_daemon_is_a_clear_error() {
    let out = Command::new(bin("galfenol")).args(["clear-fault", "--instance", &unique_instance("nobody")]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no daemon is running on instance"));
}

#[test]
fn daemon_killed_the_simulator_goes_safe_and_a_new_daemon_starts_cleanly() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[]);
    let instance = unique_instance("kill-daemon");
    let log = dir.path().join("sim.log");
    let sim = Proc::spawn(
        "galfenol-plant-sim",
        Command::new(bin("galfenol-plant-sim"))
            .args(["--config", cfg.to_str().unwrap(), "--instance", &instance])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    std::thread::sleep(Duration::from_millis(500));
    let first = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    std::thread::sleep(Duration::from_millis(1000));
    first.signal(libc::SIGKILL);
    drop(first);
    // actuation_timeout_ms = 10: the simulator applies its safe state on its own.
    std::thread::sleep(Duration::from_millis(300));
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("no actuation within the timeout: safe state (0 V) applied"), "{said}");
    // A new daemon for the same instance: the dead one's ports are cleaned up, it runs normally.
    let second = daemon(&cfg, &instance, dir.path(), &["--scenario", "100hz"]).wait_with_output(Duration::from_secs(60));
    assert!(second.status.success(), "{}", String::from_utf8_lossy(&second.stderr));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert_eq!(r["end"], "Completed");
    // No fault, unless the log explains it with evidence from the I/O side (this VM's hypervisor
    // stalls the simulator now and then: its samples then arrive late, or steal time shows).
    let log = String::from_utf8_lossy(&second.stderr);
    galfenol_tests::assert_faults_explained(&log, num(r, "faults"));
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    assert!(services_of(&instance).is_empty(), "the killed daemon's resources were cleaned: {:?}", services_of(&instance));
}

#[test]
fn injected_bad_samples_are_rejected_and_counted_exactly_in_lockstep() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[]);
    let instance = unique_instance("inject-ls");
    let sim = start_plant_sim(
        &cfg,
        &instance,
        &[
            "--no-rt",
            "--inject",
            "nan@100x3",
            "--inject",
            "inf@200",
            "--inject",
            "out-of-range@300x2",
            "--inject",
            "time-backwards@400",
            "--inject",
            "sequence-ahead@500",
            "--inject",
            "duplicate@600",
        ],
    );
    let out = daemon(&cfg, &instance, dir.path(), &["--scenario", "100hz", "--mode", "lockstep", "--no-rt"])
        .wait_with_output(Duration::from_secs(60));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("samples rejected: 4 non-finite, 2 out of range, 1 time not advancing, 1 sequence ahead"), "{stdout}");
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert_eq!(r["end"], "Completed");
    assert_eq!(
        [
            num(r, "rejected_non_finite"),
            num(r, "rejected_out_of_range"),
            num(r, "rejected_time"),
            num(r, "rejected_sequence"),
            num(r, "faults"),
        ],
        [4, 2, 1, 1, 0],
        "{r:?}"
    );
    // The second copy of sample 600 is received with 601 (or while waiting for it): discarded.
    assert!(num(r, "discarded_samples") >= 1, "{r:?}");
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    // The controller never saw a bad value: every command is finite and inside ±10 V.
    for (_, u) in trace(&dir.path().join("lab-100hz-hobdob.csv")) {
        assert!(u.is_finite() && u.abs() <= 10.0);
    }
}

#[test]
fn a_run_of_bad_samples_faults_realtime_and_the_recorder_sees_it() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[]);
    let instance = unique_instance("inject-rt");
    let sim = start_plant_sim(&cfg, &instance, &["--inject", "nan@15000x40", "--inject", "out-of-range@25000"]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    let prefix = dir.path().join("rec");
    let recorder = Command::new(bin("galfenol"))
        .args(["record", "--instance", &instance, "--out", prefix.to_str().unwrap(), "--wait-s", "10", "--duration-s", "3.5"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = d.wait_with_output(Duration::from_secs(60));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    let rec = recorder.wait_with_output().unwrap();
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert!(num(r, "faults_bad_samples") >= 1 && num(r, "recoveries") >= 1, "{r:?}");
    // The loop sees at least the 10 in a row (`max_consecutive_bad_samples`) that fault it. Of the
    // 40 sent, those meant for ticks it skipped on a stalled host are discarded as late, unread
    // (25 of 40 seen once here, with 2405 releases skipped), so how many more depends on the host.
    let rejected = num(r, "rejected_non_finite");
    assert!(rejected >= 10, "{r:?}");
    // The one out-of-range sample is rejected and counted, unless its release was skipped (then it
    // was discarded unread with the other late ones).
    let out_of_range = num(r, "rejected_out_of_range");
    assert!(out_of_range == 1 || (out_of_range == 0 && num(r, "skipped") > 0), "{r:?}");
    // Published: the recording names each rejected sample and the fault.
    let rows = csv_rows(&prefix.with_extension("csv"));
    let recorded = rows.iter().filter(|x| x["rejected"] == "non-finite displacement").count() as u64;
    assert!((10..=rejected).contains(&recorded), "{recorded} rejected samples recorded, {rejected} counted");
    assert!(rows.iter().any(|x| x["fault"] == "bad samples in a row"));
    assert!(rows.iter().all(|x| x["u_v"].parse::<f64>().unwrap().is_finite()));
}

#[test]
fn a_fault_and_its_recovery_reset_learning_and_the_trace_says_so() {
    // Lab 100 Hz with learning (config/learning.toml), real time: 40 NaN samples at 0.8 s fault
    // the loop; after the recovery the learned correction starts again from zero.
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("config.toml");
    std::fs::write(&cfg, config_variant_text("config/learning.toml", &[])).unwrap();
    let instance = unique_instance("learn-fault");
    let sim = start_plant_sim(&cfg, &instance, &["--inject", "nan@8000x40"]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "100hz"]);
    let prefix = dir.path().join("rec");
    let recorder = Command::new(bin("galfenol"))
        .args(["record", "--instance", &instance, "--out", prefix.to_str().unwrap(), "--wait-s", "10", "--duration-s", "2.5"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = d.wait_with_output(Duration::from_secs(60));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let rec = recorder.wait_with_output().unwrap();
    assert!(rec.status.success(), "{}", String::from_utf8_lossy(&rec.stderr));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    let recoveries = num(r, "recoveries");
    assert!(num(r, "faults_bad_samples") >= 1 && recoveries >= 1, "{r:?}");
    // One reset for the run's start, one per recovery; learning went on afterwards.
    assert_eq!(num(r, "learning_resets"), recoveries + 1, "{r:?}");
    // Learning resumed after the recovery: a correction was applied since, unless host stalls
    // spoiled nearly every period since (skipped releases; `learning_skipped_periods` counts
    // them over the run, so this is a bound, never a timing assertion).
    let (iteration, periods, spoiled) = (num(r, "learning_iteration"), num(r, "learning_periods"), num(r, "learning_skipped_periods"));
    assert!(periods >= 100, "periods since the recovery: {r:?}");
    assert!(iteration >= 1 || spoiled + 1 >= periods, "learning resumed after the recovery: {r:?}");
    assert!(!r["learning"].is_empty() && r["learning"] != "waiting", "{r:?}");
    assert!(stdout.contains("learning ("), "the run report has its learning line: {stdout}");
    assert!(stderr.contains("learning control reset"), "logged: {stderr}");
    // The recording: the reset is flagged on a tick after the fault, and corrections were applied
    // before and after it.
    use galfenol_bus::telemetry::TraceFlags;
    let rows = csv_rows(&prefix.with_extension("csv"));
    let flagged = |bit: u32| -> Vec<u64> {
        rows.iter().filter(|x| x["flags"].parse::<u32>().unwrap() & bit != 0).map(|x| x["k"].parse().unwrap()).collect()
    };
    let fault_ticks = flagged(TraceFlags::FAULT);
    let resets: Vec<u64> = flagged(TraceFlags::LEARNING_RESET).into_iter().filter(|&k| k > 0).collect();
    assert!(!fault_ticks.is_empty() && !resets.is_empty(), "faults {fault_ticks:?}, resets {resets:?}");
    assert!(resets.iter().all(|&k| k > fault_ticks[0]), "reset after the fault: {resets:?} vs {}", fault_ticks[0]);
    let applied = flagged(TraceFlags::LEARNING_APPLIED);
    let since = applied.iter().filter(|&&k| k > resets[resets.len() - 1]).count() as u64;
    // Every correction since the last reset is flagged (all of them if the recording lost
    // nothing).
    assert!(since <= iteration, "{since} flagged, iteration {iteration}");
    if rows.len() as u64 == num(r, "ticks") {
        assert_eq!(since, iteration, "{applied:?}");
    }
}

#[test]
fn recorder_killed_mid_run_leaves_readable_files() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[]);
    let instance = unique_instance("kill-rec");
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    let prefix = dir.path().join("rec");
    let recorder = Proc::spawn(
        "galfenol record",
        Command::new(bin("galfenol"))
            .args(["record", "--instance", &instance, "--out", prefix.to_str().unwrap(), "--wait-s", "10"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    // Past at least one flush (every second), then SIGKILL: no chance to finish the files.
    std::thread::sleep(Duration::from_millis(2500));
    recorder.signal(libc::SIGKILL);
    drop(recorder);
    let out = d.wait_with_output(Duration::from_secs(60));
    assert!(out.status.success());
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let run = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert_eq!(num(run, "records_dropped"), 0, "the killed recorder did not disturb the loop");

    // Every complete line of the CSV parses; only the very last one may be cut off.
    let text = std::fs::read_to_string(prefix.with_extension("csv")).unwrap();
    let mut reader = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
    let width = reader.headers().unwrap().len();
    let records: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    let complete: Vec<_> = records.iter().filter(|r| r.len() == width).collect();
    assert!(records.len() - complete.len() <= 1, "only a last, cut-off line may be incomplete");
    assert!(complete.len() >= 5_000, "≥ 0.5 s of ticks flushed before the kill: {}", complete.len());
    let ks: Vec<u64> = complete.iter().map(|r| r[1].parse().unwrap()).collect();
    assert!(ks.windows(2).all(|w| w[1] == w[0] + 1), "the flushed part is gapless");
    // The .hlog decodes up to its last complete interval.
    let hlog = std::fs::read(prefix.with_extension("hlog")).unwrap();
    let intervals = hdrhistogram::serialization::interval_log::IntervalLogIterator::new(&hlog)
        .take_while(Result::is_ok)
        .filter(|e| matches!(e, Ok(hdrhistogram::serialization::interval_log::LogEntry::Interval(_))))
        .count();
    assert!(intervals >= 4, "{intervals} intervals decoded");
}
