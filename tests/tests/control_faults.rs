//! Control faults with the real processes: a parameter set the validator accepts but that makes
//! the loop diverge (the DOB's Q at 2.5 kHz, where the twin's 1.8 kHz mode makes it unstable,
//! DESIGN §7) faults with "following error" or "clamped" within its bound, sends 0 V, latches (a
//! following-error or clamp fault waits for `galfenol clear-fault` whatever `on_recovery` says),
//! and the daemon stays up; a corrected set during the fault takes effect at the clear. And the
//! latch itself: a clear sent while the I/O is absent is refused ("I/O lost since …") and never
//! applied later.

use galfenol_tests::{bin, csv_rows, services_of, start_plant_sim, unique_instance};
use std::collections::HashMap;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use galfenol_tests::{daemon_tracing as daemon, lab_variant as config, row_u64 as num};

fn galfenol(args: &[&str]) -> Output {
    Command::new(bin("galfenol")).args(args).output().unwrap()
}

fn said(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The daemon's status line (`monitor --plain --lines 1`).
fn status(instance: &str) -> String {
    said(&galfenol(&["monitor", "--instance", instance, "--plain", "--lines", "1"]))
}

/// Poll `what` until it holds (a hang guard, not a timing assertion).
fn until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !f() {
        assert!(Instant::now() < deadline, "waited 30 s for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// In lockstep (deterministic): the unstable Q from the start ends the run as Faulted on the
/// first tick beyond the following-error limit, or after `max_clamped_ticks` clamped commands in
/// a row, and the faulting tick's command is 0 V.
#[test]
fn a_diverging_law_faults_within_its_bound_in_lockstep() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[("bandwidth_hz = 600.0", "bandwidth_hz = 2500.0"), ("mode = \"realtime\"", "mode = \"lockstep\"")]);
    let instance = unique_instance("diverge-lockstep");
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    let out = d.wait_with_output(Duration::from_secs(120));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // The run aborted on its control fault (exit 1, the reason named), and the daemon ended cleanly.
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        (stdout.contains("[ABORTED: following error beyond the limit]")
            && stderr.contains("following error beyond daemon.max_tracking_error_um"))
            || (stdout.contains("[ABORTED: command held at the limit]") && stderr.contains("commands in a row at the command limit")),
        "{stdout}\n{stderr}"
    );
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert_eq!(r["end"], "Faulted", "{r:?}");
    assert_eq!(num(r, "faults_following_error") + num(r, "faults_clamped"), 1, "{r:?}");
    let fault_tick = num(r, "first_fault_tick") as usize;
    let rows = csv_rows(&dir.path().join("lab-1hz-hobdob.csv"));
    assert_eq!(rows.len(), fault_tick + 1, "the run ended on the faulting tick");
    let f = |row: &HashMap<String, String>, k: &str| row[k].parse::<f64>().unwrap();
    assert_eq!(f(&rows[fault_tick], "u_v"), 0.0, "the safe state went out in place of the command");
    let limit_m = 1e-6;
    let first_beyond = rows.iter().position(|row| (f(row, "x_d_m") - f(row, "y_meas_m")).abs() > limit_m);
    if num(r, "faults_following_error") == 1 {
        assert_eq!(first_beyond, Some(fault_tick), "faulted on the first tick beyond 1 µm");
    } else {
        // Clamped: the 100 commands before the faulting one were all at the ±10 V limit.
        assert!(first_beyond.is_none_or(|k| k >= fault_tick), "a following error would have faulted first");
        assert!(fault_tick >= 99);
        for row in &rows[fault_tick - 99..fault_tick] {
            assert_eq!(f(row, "u_v").abs(), 10.0, "{row:?}");
        }
    }
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

/// In real time: a diverging set mid-run faults, latches and sends 0 V; the daemon stays up; a
/// clear resumes it (and the same law faults again); a corrected set during that fault is taken
/// at the next clear and the run completes.
#[test]
fn a_diverging_set_faults_latches_and_a_corrected_set_resumes_at_the_clear() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[("duration_s = 3.0", "duration_s = 30.0")]);
    let instance = unique_instance("diverge-rt");
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    until("the run to start", || status(&instance).contains("RUNNING"));
    let set = galfenol(&["set", "--instance", &instance, "controller.dob.bandwidth_hz=2500"]);
    assert!(set.status.success(), "{}", said(&set));
    until("the fault", || status(&instance).contains("FAULT"));
    let line = status(&instance);
    assert!(line.contains("following error") || line.contains("held at the limit"), "{line}");
    assert!(line.contains("galfenol clear-fault"), "the latch is shown: {line}");
    // Latched: it does not resume by itself (on_recovery = "resume").
    std::thread::sleep(Duration::from_millis(300));
    assert!(status(&instance).contains("FAULT"), "still held");
    // A clear resumes the same diverging law: it faults again.
    let clear = clear_until_accepted(&instance);
    assert!(clear.contains("cleared at tick"), "{clear}");
    until("the second fault", || faults_so_far(&instance) >= 2);
    // The corrected set, during the fault: accepted for the clear.
    let fix = galfenol(&["set", "--instance", &instance, "controller.dob.bandwidth_hz=600"]);
    assert!(fix.status.success(), "{}", said(&fix));
    assert!(said(&fix).contains("takes effect when the fault is cleared"), "{}", said(&fix));
    clear_until_accepted(&instance);
    d.signal(libc::SIGINT);
    let out = d.wait_with_output(Duration::from_secs(60));
    assert!(out.status.success(), "the daemon stayed up and stopped cleanly: {}", String::from_utf8_lossy(&out.stderr));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    assert!(num(r, "faults_following_error") + num(r, "faults_clamped") >= 2, "{r:?}");
    assert!(num(r, "recoveries") >= 2, "{r:?}");
    // Every tick in fault sent 0 V: the trace's fault ticks.
    let rows = csv_rows(&dir.path().join("lab-1hz-hobdob.csv"));
    let zeros = rows.iter().filter(|row| row["u_v"].parse::<f64>().unwrap() == 0.0).count() as u64;
    assert!(zeros >= num(r, "fault_ticks"), "{zeros} ticks at 0 V, {} in fault", num(r, "fault_ticks"));
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

/// `galfenol clear-fault` until accepted: a host stall of this VM may cost a sample, and a clear
/// is refused (exit 2, "I/O lost since tick …") until the I/O is healthy again, as an operator
/// would see. Any other refusal fails the test. Returns what the accepted clear printed.
fn clear_until_accepted(instance: &str) -> String {
    for _ in 0..50 {
        let c = galfenol(&["clear-fault", "--instance", instance]);
        if c.status.success() {
            return said(&c);
        }
        assert_eq!(c.status.code(), Some(2), "{}", said(&c));
        assert!(said(&c).contains("I/O lost since tick") && said(&c).contains("not remembered"), "{}", said(&c));
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("50 clears refused in a row");
}

/// The faults the daemon's status counts so far in the run (its `--plain` line's `faults=N`).
fn faults_so_far(instance: &str) -> u64 {
    let line = status(instance);
    line.split_whitespace().find_map(|w| w.strip_prefix("faults=").and_then(|v| v.parse().ok())).unwrap_or(0)
}

/// A clear while the I/O process is away is refused with the reason and never applied later:
/// under `on_recovery = "hold"` the daemon stays in fault after the I/O returns.
#[test]
fn a_clear_while_the_io_is_lost_is_refused_and_not_remembered() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), &[("on_recovery = \"resume\"", "on_recovery = \"hold\""), ("duration_s = 3.0", "duration_s = 30.0")]);
    let instance = unique_instance("latch");
    let sim = start_plant_sim(&cfg, &instance, &[]);
    let d = daemon(&cfg, &instance, dir.path(), &["--scenario", "1hz"]);
    until("the run to start", || status(&instance).contains("RUNNING"));
    sim.signal(libc::SIGKILL);
    drop(sim);
    until("the fault", || status(&instance).contains("FAULT"));
    let clear = galfenol(&["clear-fault", "--instance", &instance]);
    assert_eq!(clear.status.code(), Some(2), "{}", said(&clear));
    assert!(said(&clear).contains("I/O lost since tick"), "{}", said(&clear));
    let sim = start_plant_sim(&cfg, &instance, &[]);
    // Healthy again (the simulator answers), and still in fault: the refused clear was not kept.
    until("the I/O to be healthy", || {
        let c = galfenol(&["clear-fault", "--instance", &instance, "--wait-s", "5"]);
        // Refused while not yet healthy; the first accepted one ends the test's waiting.
        c.status.success()
    });
    d.signal(libc::SIGINT);
    let out = d.wait_with_output(Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let r = &csv_rows(&dir.path().join("runs.csv"))[0];
    // A clear is accepted only in fault: the daemon was still holding after the I/O came back,
    // so the refused clear had not been kept (the supervisor's unit tests prove it tick by tick).
    assert!(num(r, "recoveries") >= 1 && num(r, "faults_io_lost") >= 1, "{r:?}");
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}
