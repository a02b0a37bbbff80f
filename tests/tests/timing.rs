//! What jitter costs, with the real processes in real time: an actuation delay injected in the
//! daemon (`--test-actuation-delay-us`, a test-only knob) raises the tracking error as the
//! wall-clock twin predicts in-process for commands that much later.
//!
//! The verdict uses the median of |x_d − y_true| over the error window (noise-free twin), which
//! a few ticks spoiled by a machine stall cannot move, of each arm's least-spoiled run; never a
//! time.

use galfenol_tests::{Proc, bin, config_variant, csv_rows, repo_file, start_plant_sim, unique_instance, wall_clock_run};
use galfenol_trace::TraceRow;
use galfenol_trace::read_trace;
use std::process::{Command, Stdio};
use std::time::Duration;

fn median_error_um(rows: &[TraceRow], window_s: [f64; 2]) -> f64 {
    let mut e: Vec<f64> = rows
        .iter()
        .filter(|r| r.t_s >= window_s[0] - 1e-9 && r.t_s <= window_s[1] + 1e-9)
        .map(|r| (r.signals.reference_m - r.signals.true_m).abs() * 1e6)
        .collect();
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

/// One real-time run: (median true error µm, end-to-end p50 µs, overruns; reported only).
type Run = (f64, f64, u64);

/// One real-time run of `scenario` with every actuation delayed by `delay_us`.
fn run(scenario: &str, delay_us: u64) -> Run {
    let cfg = repo_file("config/default.toml");
    let instance = unique_instance("timing");
    let dir = tempfile::tempdir().unwrap();
    let sim = start_plant_sim(&cfg, &instance, &["--noise-free"]);
    let daemon = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", cfg.to_str().unwrap(), "--instance", &instance, "--scenario", scenario])
            .args(["--trace-dir", dir.path().to_str().unwrap(), "--test-actuation-delay-us", &delay_us.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    assert!(daemon.wait(Duration::from_secs(120)).success());
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    let runs = csv_rows(&dir.path().join("runs.csv"));
    let config = config_variant("config/default.toml", &[]);
    let s = config.scenario(scenario).unwrap();
    let trace = read_trace(&dir.path().join(format!("lab-{scenario}-hobdob.csv"))).unwrap();
    let e2e_us = runs[0]["end_to_end_p50_ns"].parse::<f64>().unwrap() / 1e3;
    (median_error_um(&trace, s.error_window_s), e2e_us, runs[0]["overruns"].parse().unwrap())
}

#[test]
fn an_injected_actuation_delay_costs_what_the_twin_predicts() {
    let _serial = galfenol_tests::realtime_lock();
    let mut config = config_variant("config/default.toml", &[]);
    for s in &mut config.scenarios {
        s.twin.sensor_noise_rms_m = 0.0;
    }
    let scenario = "100hz";
    let s = config.scenario(scenario).unwrap();
    let delay_us = 30;
    // Alternate, RUNS each: the machine's noise drifts. A host stall can only add error (late
    // commands, commands the stage had to hold: the simulator's gaps, in its exit line), never
    // remove it, and the twin is noise-free, so each arm is judged by its least-spoiled run, the
    // one with the lowest median error. In a stalled hour here most runs had 300 to 2 000 gaps of 2 500 and errors up
    // to 16× the quiet ones; the least-spoiled run of each arm still matched the twin.
    const RUNS: usize = 5;
    let mut base = Vec::new();
    let mut delayed = Vec::new();
    for _ in 0..RUNS {
        base.push(run(scenario, 0));
        delayed.push(run(scenario, delay_us));
    }
    let best = |v: &[Run]| *v.iter().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap();
    let (got_base, got_delayed) = (best(&base).0, best(&delayed).0);
    // The end-to-end latency the prediction starts from: the median of the arm's medians.
    let mut e2e: Vec<f64> = base.iter().map(|r| r.1).collect();
    e2e.sort_by(f64::total_cmp);
    let e2e_us = e2e[RUNS / 2];
    // The prediction: the same twin in-process, commands published e2e (and e2e + delay) after
    // each release.
    let predict =
        |after_us: f64| median_error_um(&wall_clock_run(&config, s, config.controller, (after_us * 1e3) as u64), s.error_window_s);
    let (want_base, want_delayed) = (predict(e2e_us), predict(e2e_us + delay_us as f64));
    eprintln!(
        "lab {scenario}, median |error| (true): real time {got_base:.5} → {got_delayed:.5} µm with {delay_us} µs injected (end-to-end p50 {e2e_us:.1} µs); twin predicts {want_base:.5} → {want_delayed:.5} µm; runs (error µm, e2e p50 µs, overruns) {base:?} / {delayed:?}"
    );
    // The direct evidence that the delay was there: the delayed runs' end-to-end median sits the
    // delay above the base runs' (medians of medians: a stall moves a run's tail, not these).
    let mut e2e_delayed: Vec<f64> = delayed.iter().map(|r| r.1).collect();
    e2e_delayed.sort_by(f64::total_cmp);
    let added_us = e2e_delayed[RUNS / 2] - e2e_us;
    assert!(
        added_us > 0.5 * delay_us as f64 && added_us < 2.0 * delay_us as f64,
        "the injected {delay_us} µs added {added_us:.1} µs to the end-to-end median"
    );
    let (got, want) = (got_delayed - got_base, want_delayed - want_base);
    assert!(want > 0.0);
    assert!(got > 0.5 * want && got < 2.0 * want, "the delay cost {got:.5} µm where the twin predicts {want:.5} µm");
}

/// One real-time run of lab 100 Hz whose loop misses `stall_ticks` releases after tick
/// `at_tick` (`--test-stall-at-tick`, a test-only knob of the daemon, DESIGN §13), with the
/// look-ahead on (the shipped configuration) or off: its runs.csv row and the simulator's count of
/// samples whose instant found a predicted command output (`predicted_at_sample`, its exit line).
fn stalled_run(lookahead: bool, at_tick: u64, stall_ticks: u64) -> (std::collections::HashMap<String, String>, u64) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = if lookahead {
        repo_file("config/default.toml")
    } else {
        galfenol_tests::lab_variant(dir.path(), &[("[controller.pid]", "[controller.lookahead]\nenabled = false\n\n[controller.pid]")])
    };
    let instance = unique_instance("stall");
    let sim = galfenol_tests::start_plant_sim_logging_to(&cfg, &instance, &[], Stdio::piped());
    let (at, ticks) = (at_tick.to_string(), stall_ticks.to_string());
    let daemon = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", cfg.to_str().unwrap(), "--instance", &instance, "--scenario", "100hz"])
            .args(["--trace-dir", dir.path().to_str().unwrap(), "--test-stall-at-tick", &at, "--test-stall-ticks", &ticks])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let out = daemon.wait_with_output(Duration::from_secs(120));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("the loop misses releases on purpose"), "the knob says it is on: {log}");
    assert_eq!(log.contains("look-ahead on"), lookahead, "the daemon says whether it predicts: {log}");
    sim.signal(libc::SIGTERM);
    let sim_log = String::from_utf8_lossy(&sim.wait_with_output(Duration::from_secs(10)).stderr).into_owned();
    let predicted_applied = sim_log
        .split_whitespace()
        .find_map(|w| w.strip_prefix("predicted_at_sample="))
        .unwrap_or_else(|| panic!("the simulator's exit line counts predicted commands: {sim_log}"))
        .parse()
        .unwrap();
    (csv_rows(&dir.path().join("runs.csv")).remove(0), predicted_applied)
}

/// A 3 ms stall of the controller at lab 100 Hz's steepest point, in real time, with the
/// look-ahead and without (DESIGN §13): without it the I/O side held the last command over the
/// missed releases (its samples say so, the run counts them); with it the actuation before the
/// stall carried predictions, the stage got them (the simulator counts them), and the true error
/// stays within the in-process figure's reach while holding costs several times more. Each arm
/// is judged by its least-spoiled run of three (a host stall can only add error), and the counts
/// are lower bounds (a host stall adds its own missed releases).
#[test]
fn a_stall_in_real_time_is_ridden_through_with_the_predictions_and_held_without() {
    let _serial = galfenol_tests::realtime_lock();
    let config = galfenol_settings::load(&repo_file("config/default.toml")).unwrap();
    let scenario = config.scenario("100hz").unwrap();
    const L: u64 = 30;
    let at_tick = galfenol_experiment::stall::steepest_tick(
        scenario,
        config.sample_period_s(),
        L + galfenol_experiment::plan::STALL_RECOVERY_ROOM_TICKS,
    );
    let n = |row: &std::collections::HashMap<String, String>, k: &str| row[k].parse::<u64>().unwrap();
    let error = |row: &std::collections::HashMap<String, String>| row["max_error_true_um"].parse::<f64>().unwrap();
    let (mut held, mut predicted) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let (row, applied) = stalled_run(false, at_tick, L);
        assert!(n(&row, "skipped") >= L && n(&row, "io_held_ticks") >= L, "{row:?}");
        assert_eq!((n(&row, "io_predicted_ticks"), applied), (0, 0), "no look-ahead, no prediction: {row:?}");
        held.push(error(&row));
        let (row, applied) = stalled_run(true, at_tick, L);
        assert!(n(&row, "skipped") >= L, "{row:?}");
        assert!(n(&row, "io_predicted_ticks") >= L && applied >= L, "every missed release got a prediction: {row:?}, {applied} applied");
        predicted.push(error(&row));
    }
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let (hold_um, lookahead_um) = (best(&held), best(&predicted));
    eprintln!("lab 100hz, 3 ms stall at tick {at_tick}, true max error µm: hold {held:?}, look-ahead {predicted:?}");
    // In-process (crates/experiment/tests/stall.rs): hold 0.278, look-ahead 0.0078 (target 0.012).
    assert!(lookahead_um <= 0.02, "with the look-ahead the stall cost {lookahead_um:.4} µm (in-process 0.0078)");
    assert!(hold_um > 3.0 * lookahead_um, "holding cost {hold_um:.4} µm, the look-ahead {lookahead_um:.4} µm");
}
