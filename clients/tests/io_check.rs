//! `galfenol io-check` against the real I/O processes: the simulator passes the contract's rows,
//! each of its deliberate violations (`--break RULE`, the negative controls) fails that rule's
//! row, the loopback example passes as hardware (LOCKSTEP refused), and no I/O process at all
//! is a failed row with exit status 1.
//!
//! Rows 1 (io_pid) and 3 (answer latency, p99 < T) are not asserted here: the latter measures
//! this machine's scheduling (the processes run with --no-rt), and is checked by hand.

use galfenol_tests::{Proc, bin, repo_file, start_plant_sim_logging_to, unique_instance};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

/// One session at a time: the simulator without real time busy-yields while it waits, and
/// several sessions at once on a 2-CPU machine stall every process for milliseconds.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Rows whose verdict does not depend on this machine's latencies.
const CONTRACT_ROWS: [u8; 10] = [2, 4, 5, 6, 7, 8, 9, 10, 11, 12];

fn io_check(instance: &str, extra: &[&str]) -> Output {
    let config = repo_file("config/default.toml");
    Proc::spawn(
        "galfenol io-check",
        Command::new(env!("CARGO_BIN_EXE_galfenol"))
            .args(["io-check", "--instance", instance, "--config", config.to_str().unwrap()])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(120))
}

/// The verdict of row `n` ("pass" or "FAIL") in the printed table.
fn verdict(out: &Output, n: u8) -> String {
    let text = String::from_utf8_lossy(&out.stdout);
    let prefix = format!("│ {n}. ");
    let line = text.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no row {n} in:\n{text}"));
    line.split('┆').nth(1).map(|v| v.trim().to_owned()).unwrap_or_default()
}

fn simulator(instance: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["--no-rt"];
    args.extend_from_slice(extra);
    start_plant_sim_logging_to(&repo_file("config/default.toml"), instance, &args, Stdio::null())
}

#[test]
fn the_simulator_holds_every_contract_row() {
    let _serial = one_at_a_time();
    let instance = unique_instance("iocheck-sim");
    let _sim = simulator(&instance, &[]);
    let out = io_check(&instance, &[]);
    let text = String::from_utf8_lossy(&out.stdout);
    for n in CONTRACT_ROWS {
        assert_eq!(verdict(&out, n), "pass", "row {n}:\n{text}");
    }
    assert!(text.contains("rules hold"), "{text}");
}

#[test]
fn each_break_of_the_simulator_fails_its_row() {
    let _serial = one_at_a_time();
    for (rule, row) in
        [("grid", 2), ("duplicates", 5), ("gap", 6), ("non-finite", 7), ("foreign", 8), ("safe-state", 9), ("join", 10), ("end-of-run", 11)]
    {
        let instance = unique_instance("iocheck-break");
        let _sim = simulator(&instance, &["--break", rule]);
        let out = io_check(&instance, &[]);
        assert_eq!(out.status.code(), Some(1), "--break {rule}");
        assert_eq!(verdict(&out, row), "FAIL", "--break {rule}:\n{}", String::from_utf8_lossy(&out.stdout));
    }
}

#[test]
fn the_loopback_example_passes_as_hardware_and_refuses_lockstep() {
    let _serial = one_at_a_time();
    let instance = unique_instance("iocheck-loopback");
    let mut io = Proc::spawn(
        "galfenol-loopback-io",
        Command::new(bin("galfenol-loopback-io"))
            .args(["--config", repo_file("config/default.toml").to_str().unwrap(), "--instance", &instance, "--no-rt"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    );
    let stdout = io.child().stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        let mut lines = std::io::BufReader::new(stdout).lines();
        let _ = tx.send(lines.next().and_then(Result::ok).unwrap_or_default());
        for _ in lines {}
    });
    let line = rx.recv_timeout(Duration::from_secs(20)).expect("loopback ready line");
    assert!(line.contains("ready"), "unexpected first line: {line}");
    let out = io_check(&instance, &["--hardware"]);
    for n in CONTRACT_ROWS {
        assert_eq!(verdict(&out, n), "pass", "row {n}:\n{}", String::from_utf8_lossy(&out.stdout));
    }
    // Checked as a simulator, the refused LOCKSTEP ARM is a failure.
    let out = io_check(&instance, &[]);
    assert_eq!(verdict(&out, 12), "FAIL", "{}", String::from_utf8_lossy(&out.stdout));
}

#[test]
fn no_io_process_is_a_failed_row_not_a_crash() {
    let _serial = one_at_a_time();
    let out = io_check(&unique_instance("iocheck-nobody"), &[]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(verdict(&out, 1), "FAIL");
    assert!(String::from_utf8_lossy(&out.stdout).contains("io-check: 0 of 12 rules hold"));
}

#[test]
fn bad_input_exits_2() {
    let out = io_check("bad/name", &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--instance"));
    let out = io_check("x", &["--priority", "120"]);
    assert_eq!(out.status.code(), Some(2));
}
