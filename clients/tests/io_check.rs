//! `galfenol io-check` against the real I/O processes: the simulator passes every row in every
//! wait mode, each of its deliberate violations (`--break RULE`, the negative controls) fails
//! exactly that rule's row and no other (the gap and safe-state breaks also row 14, which judges
//! the hold and the safe state after predictions), the loopback example passes as hardware
//! (LOCKSTEP refused), and no I/O process at all is a failed row with exit status 1. Row 13
//! (commands beyond the ceiling) is judged on a stage whose DAC range exceeds the ceiling, where
//! a missing clamp shows. Row 14 (predicted commands) passes for both, which play predictions
//! through `galfenol-io`'s contract; a device that does not is judged in
//! `galfenol_io::check::evaluate`'s tests.
//!
//! The processes run as deployed: the I/O process at FIFO 70 on CPU 1 (its configured place),
//! io-check at FIFO 80 on CPU 1 (the daemon's), one session at a time on the machine. Row 3, the
//! timing row, is printed and not asserted (see `TIMING_ROW`).

use galfenol_tests::{
    Proc, bin, config_variant_text, realtime_lock, repo_file, start_plant_sim_logging_to, start_until_ready, unique_instance,
};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const ROWS: u8 = 14;

/// Row 13: commands beyond the ceiling.
const CEILING_ROW: u8 = 13;

/// Row 14: predicted commands played, then held, then the safe state.
const PREDICTIONS_ROW: u8 = 14;

/// io-check as the daemon would sit: FIFO 80 pinned to CPU 1.
fn io_check(instance: &str, extra: &[&str]) -> Output {
    io_check_with(&repo_file("config/default.toml"), instance, extra)
}

/// [`io_check`] with another configuration.
fn io_check_with(config: &Path, instance: &str, extra: &[&str]) -> Output {
    Proc::spawn(
        "galfenol io-check",
        Command::new("taskset")
            .args(["-c", "1"])
            .arg(env!("CARGO_BIN_EXE_galfenol"))
            .args(["io-check", "--instance", instance, "--config", config.to_str().unwrap(), "--priority", "80"])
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

/// Row 3 (answer latency: samples published before their release) is a timing verdict: it
/// measures how this machine schedules the two processes (a VM that stalls for milliseconds
/// fails it now and then), so it is printed but never asserted here; the benchmarks measure it.
const TIMING_ROW: u8 = 3;

/// The rows that failed, the timing row left out.
fn failed(out: &Output) -> Vec<u8> {
    (1..=ROWS).filter(|&n| n != TIMING_ROW && verdict(out, n) != "pass").collect()
}

/// io-check against a fresh I/O process from `start` until the failed rows are `want`, at most
/// twice: a host stall of this VM (milliseconds, now and then) can spoil one row of a session, so
/// a session that fails other rows is repeated once, and the second must match. Returns the
/// last session's output.
fn session_failing(want: &[u8], start: impl Fn(&str) -> Proc, extra: &[&str]) -> Output {
    session_failing_with(&repo_file("config/default.toml"), want, start, extra)
}

/// [`session_failing`] with io-check reading `config`.
fn session_failing_with(config: &Path, want: &[u8], start: impl Fn(&str) -> Proc, extra: &[&str]) -> Output {
    let mut last = None;
    for attempt in 1..=2 {
        let instance = unique_instance("iocheck");
        let _io = start(&instance);
        let out = io_check_with(config, &instance, extra);
        if failed(&out) == want {
            return out;
        }
        eprintln!("attempt {attempt}: rows {:?} failed, {want:?} expected:\n{}", failed(&out), String::from_utf8_lossy(&out.stdout));
        last = Some(out);
    }
    let out = last.expect("two attempts");
    panic!("rows {:?} failed, {want:?} expected:\n{}", failed(&out), String::from_utf8_lossy(&out.stdout));
}

fn simulator(instance: &str, extra: &[&str]) -> Proc {
    start_plant_sim_logging_to(&repo_file("config/default.toml"), instance, extra, Stdio::null())
}

fn loopback(instance: &str, extra: &[&str]) -> Proc {
    start_until_ready(
        "galfenol-loopback-io",
        Command::new(bin("galfenol-loopback-io"))
            .args(["--config", repo_file("config/default.toml").to_str().unwrap(), "--instance", instance])
            .args(extra)
            .stderr(Stdio::null()),
    )
}

#[test]
fn the_simulator_passes_io_check_in_every_wait_mode() {
    let _serial = realtime_lock();
    // A SCHED_FIFO spinner on the loop's CPU is refused by the configuration: spin runs at the
    // normal scheduler (--no-rt), as a spinning simulator must.
    for wait in [&["--wait", "clock"][..], &["--wait", "event"], &["--wait", "spin", "--no-rt"]] {
        let out = session_failing(&[], |instance| simulator(instance, wait), &[]);
        let text = String::from_utf8_lossy(&out.stdout);
        // Exit 0 exactly when the timing row held too.
        assert_eq!(out.status.code() == Some(0), verdict(&out, TIMING_ROW) == "pass", "{wait:?}:\n{text}");
        eprintln!("{wait:?}: row 3 {}", verdict(&out, TIMING_ROW));
        assert!(
            text.contains("hardware watchdog: not applicable: a model") && !text.contains("WARNING"),
            "the twin declares itself a model:\n{text}"
        );
    }
}

#[test]
fn each_break_of_the_simulator_fails_exactly_its_row() {
    let _serial = realtime_lock();
    // A gap dropped to 0 V drops the hold after predictions too, and a missing timeout the safe
    // state after them: row 14 judges both.
    for (rule, rows) in [
        ("grid", &[2][..]),
        ("duplicates", &[5]),
        ("gap", &[6, PREDICTIONS_ROW]),
        ("non-finite", &[7]),
        ("foreign", &[8]),
        ("safe-state", &[9, PREDICTIONS_ROW]),
        ("join", &[10]),
        ("end-of-run", &[11]),
        ("predictions", &[PREDICTIONS_ROW]),
    ] {
        let out = session_failing(rows, |instance| simulator(instance, &["--break", rule]), &[]);
        assert_eq!(out.status.code(), Some(1), "--break {rule}");
        if rule == "predictions" {
            // Predictions played past the timeout are named.
            let text = squashed(&out);
            assert!(text.contains("showapredictionatorpastthetimeout(first:sample"), "{}", String::from_utf8_lossy(&out.stdout));
        }
    }
    // Hardware that accepts a LOCKSTEP run: the loopback example broken on purpose.
    session_failing(&[12], |instance| loopback(instance, &["--break", "lockstep"]), &["--hardware"]);
}

#[test]
fn a_simulator_that_applies_commands_beyond_its_ceiling_fails_row_13() {
    let _serial = realtime_lock();
    // The lab's file with the twin's DAC range at ±20 V, beyond the ±10 V ceiling: what a
    // missing clamp would put on the stage is then what the read-back shows.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("dac20.toml");
    std::fs::write(&config, config_variant_text("config/default.toml", &[("[twin.stage]\n", "[twin.stage]\ndac_limit_v = 20.0\n")]))
        .unwrap();
    let sim = |extra: &'static [&'static str]| {
        let config = config.clone();
        move |instance: &str| start_plant_sim_logging_to(&config, instance, extra, Stdio::null())
    };
    let out = session_failing_with(&config, &[], sim(&[]), &[]);
    assert!(squashed(&out).contains("nosamplereadbackbeyond±10V"), "{}", String::from_utf8_lossy(&out.stdout));
    let out = session_failing_with(&config, &[CEILING_ROW], sim(&["--break", "ceiling"]), &[]);
    assert_eq!(out.status.code(), Some(1));
    assert!(squashed(&out).contains("readbackbeyond±10V(first:run0sample"), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(squashed(&out).contains("appliedunclamped"), "{}", String::from_utf8_lossy(&out.stdout));
    // io-check told a ceiling below 1 V, or not finite: bad input, nothing sent.
    for bad in ["0.5", "nan"] {
        let out = io_check_with(&config, &unique_instance("iocheck-bad"), &["--command-ceiling-v", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("--command-ceiling-v"), "{bad}");
    }
}

/// The printed output without whitespace and table rules: a phrase of the evidence is found
/// whatever the table wrapped (the phrases searched occur in one row only).
fn squashed(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).chars().filter(|c| !c.is_whitespace() && !"│┆".contains(*c)).collect()
}

#[test]
fn the_loopback_example_passes_as_hardware_and_refuses_lockstep() {
    let _serial = realtime_lock();
    let out = session_failing(&[], |instance| loopback(instance, &[]), &["--hardware"]);
    assert_eq!(out.status.code() == Some(0), verdict(&out, TIMING_ROW) == "pass");
    // Its model of a DAC has no watchdog, and says so: a plain warning, not a failed row.
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("WARNING: the device declares no hardware watchdog"), "{text}");
    // Checked as a simulator, the refused LOCKSTEP ARM is the one failure.
    session_failing(&[12], |instance| loopback(instance, &[]), &[]);
}

#[test]
fn no_io_process_is_a_failed_row_not_a_crash() {
    let _serial = realtime_lock();
    let out = io_check(&unique_instance("iocheck-nobody"), &[]);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(verdict(&out, 1), "FAIL");
    assert!(String::from_utf8_lossy(&out.stdout).contains("io-check: 0 of 14 rules hold"));
}

#[test]
fn bad_input_exits_2() {
    let out = io_check("bad/name", &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--instance"));
    let out = io_check("x", &["--priority", "120"]);
    assert_eq!(out.status.code(), Some(2));
}
