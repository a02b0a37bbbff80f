//! The `galfenol` binary as a user meets it: help, wrong arguments, broken configs, and the files
//! an experiment writes.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use galfenol_tests::files;

fn galfenol(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_galfenol")).args(args).current_dir(repo()).output().expect("run galfenol")
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn every_subcommand_has_help() {
    for sub in [
        &["--help"][..],
        &["experiment", "--help"],
        &["model", "--help"],
        &["identify", "--help"],
        &["run", "--help"],
        &["monitor", "--help"],
        &["record", "--help"],
        &["plot", "--help"],
        &["io-check", "--help"],
        &["frf", "--help"],
    ] {
        let o = galfenol(sub);
        assert!(o.status.success(), "{sub:?}");
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains("Usage: galfenol"), "{sub:?}: {text}");
    }
    let o = galfenol(&["experiment", "--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    for flag in ["--config", "--out", "--scenario", "--controller", "--seed", "--noise-free"] {
        assert!(text.contains(flag), "experiment --help lacks {flag}");
    }
}

#[test]
fn frf_checks_its_arguments_before_looking_for_a_daemon() {
    for (args, says) in [
        (&["frf"][..], "--amplitude-v"),
        (&["frf", "--amplitude-v", "0"], "--amplitude-v: must be a positive peak in V, got 0"),
        (&["frf", "--amplitude-v", "1", "--band", "5-500"], "--band: \"5-500\" is not LO..HI in Hz"),
        (&["frf", "--amplitude-v", "1", "--period-s", "0"], "--period-s: must be a positive number of seconds"),
        (&["frf", "--amplitude-v", "1", "--settle-s", "-1"], "--settle-s: must be a number of seconds >= 0"),
        (&["frf", "--amplitude-v", "1", "--spectrum", "pink"], "--spectrum: \"pink\" is neither flat nor power:SLOPE"),
    ] {
        let o = galfenol(&[args, &["--instance", "t-cli-frf-none"]].concat());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn wrong_arguments_exit_2() {
    let o = galfenol(&["experiment", "--config", "config/paper.toml", "--bogus"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--bogus"));
    let o = galfenol(&["experiment"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--config"));
}

#[test]
fn unknown_controller_and_scenario_are_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = galfenol(&["experiment", "--config", "config/paper.toml", "--controller", "hob,lqr", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unknown controller \"lqr\""), "{}", stderr(&o));
    let o = galfenol(&["experiment", "--config", "config/paper.toml", "--scenario", "2hz", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no scenario named \"2hz\""), "{}", stderr(&o));
    assert!(!out.exists(), "nothing may be written for bad input");
}

#[test]
fn missing_config_file_is_named() {
    let o = galfenol(&["experiment", "--config", "config/nope.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("config/nope.toml"), "{}", stderr(&o));
}

#[test]
fn broken_config_names_file_line_and_key_and_starts_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("config/default.toml")).unwrap().replacen("duration_s = 3.0", "duration_s = -3.0", 1);
    let line = text.lines().position(|l| l.contains("duration_s = -3.0")).unwrap() + 1;
    let cfg = dir.path().join("broken.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = dir.path().join("out");
    let o = galfenol(&["experiment", "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(err.contains(&format!("broken.toml:{line}:")), "{err}");
    assert!(err.contains("key `scenario[0].duration_s`"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!out.exists(), "a broken config must not create the output directory");
}

#[test]
fn same_seed_gives_byte_identical_files() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let o = galfenol(&[
            "experiment",
            "--config",
            "config/default.toml",
            "--scenario",
            "100hz",
            "nonperiodic+disturbance",
            "--controller",
            "pid,hobdob",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        files(&out)
    };
    let a = run("a", "42");
    let b = run("b", "42");
    let c = run("c", "43");
    assert_eq!(a.len(), 5, "4 traces and summary.csv");
    assert_eq!(a, b, "same seed, same bytes");
    assert_ne!(a, c, "another seed, other noise");
    let summary = String::from_utf8(a.iter().find(|(n, _)| n == "summary.csv").unwrap().1.clone()).unwrap();
    assert_eq!(
        summary.lines().next().unwrap(),
        "family,scenario,controller,max_error_um,max_error_true_um,command_noise_v_rms,peak_command_v,clamped_samples"
    );
    assert_eq!(summary.lines().count(), 5);
    let trace = String::from_utf8(a.iter().find(|(n, _)| n == "lab-100hz-hobdob.csv").unwrap().1.clone()).unwrap();
    assert_eq!(trace.lines().next().unwrap(), "t_s,x_d_m,y_meas_m,y_true_m,u_v,d_hat_n,h_hat_a,i_hat_a,i_meas_a");
    assert_eq!(trace.lines().count(), 2501);
}

#[test]
fn experiment_prints_the_table_with_table_2_beside_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let o = galfenol(&[
        "experiment",
        "--config",
        "config/paper.toml",
        "--scenario",
        "100hz",
        "--controller",
        "hob,hobdob",
        "--noise-free",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let row = text.lines().find(|l| l.contains("100hz") && l.contains("hobdob")).expect("hobdob row");
    // Column by column: the design column prints the same figure, so a bare "contains" would
    // pass with a wrong measured value.
    let cells: Vec<&str> = row.split(['│', '┆']).map(str::trim).filter(|c| !c.is_empty()).collect();
    assert_eq!(cells[..7], ["paper", "100hz", "hobdob", "0.04750", "0.04750", "0.05600", "0.04750"], "{row}");
}

#[test]
fn model_writes_traces_and_prints_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = galfenol(&["model", "--config", "config/paper.toml", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("0.0955") && text.contains("0.0973"), "{text}");
    for f in ["model-1hz.csv", "model-100hz.csv"] {
        let csv = std::fs::read_to_string(dir.path().join(f)).unwrap();
        assert!(csv.starts_with("t_s,u_v,x_twin_m,x_model_m,x_model_static_m"));
    }
    let o = galfenol(&["model", "--config", "config/paper.toml", "--amplitude-v", "-1"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn plot_turns_an_experiment_into_figures() {
    let dir = tempfile::tempdir().unwrap();
    let exp = dir.path().join("exp");
    let o = galfenol(&[
        "experiment",
        "--config",
        "config/default.toml",
        "--scenario",
        "100hz",
        "--controller",
        "nocomp,hobdob",
        "--noise-free",
        "--out",
        exp.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let figs = dir.path().join("figs");
    let o = galfenol(&["plot", "--input", exp.to_str().unwrap(), "--out", figs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["lab-100hz-hobdob.png", "lab-100hz-hobdob.svg", "hysteresis-lab-100hz.png", "hysteresis-lab-100hz.svg"] {
        let len = std::fs::metadata(figs.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 10_000, "{f}: {len} bytes");
    }
    let o = galfenol(&["plot", "--input", "/nonexistent/run", "--out", figs.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/run"));
}

#[test]
fn doctor_reports_every_check_and_a_verdict() {
    let o = galfenol(&["doctor", "--config", "config/default.toml"]);
    let text = String::from_utf8_lossy(&o.stdout);
    let code = o.status.code().unwrap();
    assert!([0, 1, 3].contains(&code), "exit {code}: {text}");
    for name in [
        "PREEMPT_RT kernel",
        "RT throttling",
        "RT group scheduling",
        "isolcpus",
        "nohz_full",
        "IRQ affinity",
        "CPU frequency governor",
        "cpu_dma_latency",
        "memlock limit",
        "rtprio limit",
        "capabilities",
        "SCHED_FIFO works",
    ] {
        assert!(text.contains(name), "doctor does not report {name}: {text}");
    }
    let uname = std::process::Command::new("uname").arg("-v").output().unwrap();
    if !String::from_utf8_lossy(&uname.stdout).contains("PREEMPT_RT") {
        assert_ne!(code, 0, "a kernel without PREEMPT_RT is not READY");
        assert!(text.contains("verdict: DEGRADED") || text.contains("verdict: NOT READY"), "{text}");
    }
    let o = galfenol(&["doctor", "--config", "config/missing.toml"]);
    assert_eq!(o.status.code(), Some(2));
}

/// `galfenol identify` on the lab twin: the files a user gets, a model that applies, and the
/// refusals that come before anything moves (nothing is written then).
#[test]
fn identify_writes_a_model_that_applies_and_refuses_bad_excitations_first() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("id");
    let o = galfenol(&["identify", "--config", "config/default.toml", "--out", out.to_str().unwrap(), "--threads", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for expected in ["k_l_n_per_a", "twin truth (held b0, α)", "held-out validation", "odd-line distortion", "model.toml"] {
        assert!(stdout.contains(expected), "stdout lacks {expected}: {stdout}");
    }
    for f in [
        "model.toml",
        "identify-record.csv",
        "identify-frf.csv",
        "identify-bode.png",
        "identify-bode.svg",
        "identify-loops.png",
        "identify-loops.svg",
        "identify-residuals.png",
        "identify-residuals.svg",
    ] {
        assert!(out.join(f).metadata().map(|m| m.len() > 100).unwrap_or(false), "{f} missing or empty");
    }
    let model = std::fs::read_to_string(out.join("model.toml")).unwrap();
    assert!(model.contains("[model.hysteresis]") && model.contains("# Identified by `galfenol identify`"), "{model}");
    // Apply it: the experiment runs with the identified model and HOB's true error falls.
    let exp = dir.path().join("exp");
    let o = galfenol(&[
        "experiment",
        "--config",
        "config/default.toml",
        "--model",
        out.join("model.toml").to_str().unwrap(),
        "--scenario",
        "nonperiodic",
        "--controller",
        "hob",
        "--out",
        exp.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = std::fs::read_to_string(exp.join("summary.csv")).unwrap();
    let mut rows = csv::Reader::from_reader(summary.as_bytes());
    let header = rows.headers().unwrap().clone();
    let col = header.iter().position(|h| h == "max_error_true_um").expect("max_error_true_um column");
    let row = rows.records().next().unwrap().unwrap();
    let true_um: f64 = row[col].parse().unwrap();
    assert!(true_um < 0.008, "HOB nonperiodic with the identified model: {true_um} µm");

    // Refusals: exit 2, the reason, and no output directory.
    let csv_nan = dir.path().join("nan.csv");
    std::fs::write(&csv_nan, "command_v\n1.0\nNaN\n").unwrap();
    let csv_col = dir.path().join("col.csv");
    std::fs::write(&csv_col, "volts\n1.0\n").unwrap();
    let refused = dir.path().join("refused");
    for (args, reason) in [
        (vec!["--amplitude-v", "12"], "exceeds the DAC range ±10 V"),
        (vec!["--loops-v", "10.5"], "exceeds the command limit ±10 V"),
        (vec!["--band", "5..6000"], "Nyquist"),
        (vec!["--periods", "2"], "no noise estimate"),
        (vec!["--command-csv", csv_nan.to_str().unwrap()], "line 3: command_v = NaN is not finite"),
        (vec!["--command-csv", csv_col.to_str().unwrap()], "no `command_v` column"),
        (vec!["--band", "5-500"], "LO..HI"),
        (vec!["--twin", "nope"], "has no [twin.nope]"),
    ] {
        let mut all = vec!["identify", "--config", "config/default.toml", "--out", refused.to_str().unwrap()];
        all.extend(args.iter().copied());
        let o = galfenol(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(reason), "{args:?}: {}", stderr(&o));
        assert!(!refused.exists(), "{args:?} wrote before refusing");
    }
    let bad_model = dir.path().join("bad-model.toml");
    std::fs::write(&bad_model, "[daemon]\ncpu = 1\n").unwrap();
    let o = galfenol(&[
        "experiment",
        "--config",
        "config/default.toml",
        "--model",
        bad_model.to_str().unwrap(),
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("`daemon` does not belong in a model file"), "{}", stderr(&o));
}

/// `run --stall-at-s … --stall-ticks …`: bad values are refused before anything starts, naming
/// the flag and what is wrong (no simulator, no daemon: exit 2 at once).
#[test]
fn run_refuses_a_bad_stall_before_starting_anything() {
    for (args, says) in [
        (
            &["--scenario", "1hz", "--stall-at-s", "soon", "--stall-ticks", "30"][..],
            "--stall-at-s: a time in s >= 0 or \"steepest\", got \"soon\"",
        ),
        (&["--scenario", "1hz", "--stall-at-s", "-1", "--stall-ticks", "30"], "got \"-1\""),
        (&["--scenario", "1hz", "--stall-at-s", "0", "--stall-ticks", "30"], "before it can miss a release"),
        (&["--scenario", "1hz", "--stall-at-s", "1", "--stall-ticks", "0"], "--stall-ticks must be at least 1"),
        (&["--scenario", "1hz", "--stall-at-s", "2.999", "--stall-ticks", "30"], "does not end before the last tick of scenario \"1hz\""),
        (
            &["--scenario", "100hz", "--stall-at-s", "0.1", "--stall-ticks", "2000"],
            "does not end before the last tick of scenario \"100hz\"",
        ),
        (&["--scenario", "1hz", "--scenario", "100hz", "--stall-at-s", "steepest", "--stall-ticks", "30"], "steepest ticks differ"),
        (&["--scenario", "1hz", "--mode", "lockstep", "--stall-at-s", "1", "--stall-ticks", "30"], "real time only"),
        (&["--scenario", "1hz", "--stall-ticks", "30"], "--stall-at-s"),
        (&["--scenario", "1hz", "--stall-at-s", "1"], "--stall-ticks"),
    ] {
        let o =
            galfenol(&[&["run", "--config", "config/default.toml", "--no-rt", "--instance", "t-cli-run-stall-none"][..], args].concat());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("starting galfenol-plant-sim"), "{args:?} started the processes: {}", stderr(&o));
    }
}

/// `experiment --stall-at-s … --stall-ticks …` (DESIGN §13): the stall table says what the stage
/// got, held without `[controller.lookahead]` and predicted with it, and costs far less with it;
/// bad values name their flag.
#[test]
fn experiment_stalls_the_controller_and_the_lookahead_rides_through() {
    let dir = tempfile::tempdir().unwrap();
    // The shipped configuration predicts; a copy turns it off.
    let without = dir.path().join("hold.toml");
    let text = std::fs::read_to_string(repo().join("config/default.toml")).unwrap();
    assert!(text.contains("\n[controller.pid]\n"));
    std::fs::write(&without, text.replacen("\n[controller.pid]\n", "\n[controller.lookahead]\nenabled = false\n\n[controller.pid]\n", 1))
        .unwrap();
    // (predicted, held, max true error µm) of the 100hz run.
    let run = |config: &Path| -> (u64, u64, f64) {
        let out = dir.path().join("out");
        let o = galfenol(&[
            "experiment",
            "--config",
            config.to_str().unwrap(),
            "--scenario",
            "100hz",
            "--controller",
            "hobdob",
            "--stall-at-s",
            "steepest",
            "--stall-ticks",
            "30",
            "--out",
            out.to_str().unwrap(),
        ]);
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(o.status.success(), "{stdout}{}", stderr(&o));
        let row = stdout.lines().find(|l| l.contains("30 ticks from tick")).unwrap_or_else(|| panic!("no stall row: {stdout}"));
        let cells: Vec<&str> = row.split('┆').map(|c| c.trim_matches(|c: char| c.is_whitespace() || c == '│')).collect();
        (cells[3].parse().unwrap(), cells[4].parse().unwrap(), cells[6].parse().unwrap())
    };
    let (predicted, held, held_um) = run(&without);
    assert_eq!((predicted, held), (0, 30));
    let (predicted, held, ahead_um) = run(&repo().join("config/default.toml"));
    assert_eq!((predicted, held), (30, 0));
    assert!(ahead_um <= 0.012 && held_um > 10.0 * ahead_um, "look-ahead {ahead_um} µm against held {held_um} µm");

    let o =
        galfenol(&["experiment", "--config", "config/default.toml", "--scenario", "1hz", "--stall-at-s", "soon", "--stall-ticks", "30"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--stall-at-s") && stderr(&o).contains("\"soon\""), "{}", stderr(&o));
    let o = galfenol(&["experiment", "--config", "config/default.toml", "--scenario", "1hz", "--stall-ticks", "30"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--stall-at-s"), "{}", stderr(&o));
}
