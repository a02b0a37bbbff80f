//! The real processes over iceoryx2: lockstep equals in-process byte for byte, a real-time run
//! accounts for every tick, a second daemon is refused, a missing I/O process is reported,
//! Ctrl-C stops everything leaving no shared memory, and `galfenol run --stall-at-s` stalls the
//! loop with the look-ahead riding through. Each test uses its own instance name.

use galfenol_tests::{Proc, bin, csv_rows, files, repo_file, services_of, start_plant_sim, unique_instance};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Real-time processes: one test at a time on this machine (see `realtime_lock`).
fn serial() -> galfenol_tests::RealtimeLock {
    galfenol_tests::realtime_lock()
}

/// `galfenol experiment ARGS` through the processes (`--ipc --no-rt`) and in-process into two
/// directories of `dir`; asserts both succeed and give the same files byte for byte, and returns
/// the file names and the in-process directory.
fn both_ways_identical(dir: &std::path::Path, args: &[&str]) -> (Vec<String>, std::path::PathBuf) {
    let (ipc, local) = (dir.join("ipc"), dir.join("local"));
    for (out, extra) in [(&ipc, &["--ipc", "--no-rt"][..]), (&local, &[][..])] {
        let o = Command::new(bin("galfenol"))
            .current_dir(galfenol_tests::repo_root())
            .arg("experiment")
            .args(args)
            .args(["--out", out.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (a, b) = (files(&ipc), files(&local));
    assert_eq!(a.len(), b.len());
    for ((na, ba), (nb, bb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between --ipc and in-process");
    }
    (a.into_iter().map(|(n, _)| n).collect(), local)
}

#[test]
fn lockstep_over_ipc_is_byte_identical_to_in_process() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let args =
        ["--config", "config/default.toml", "--scenario", "100hz", "nonperiodic+disturbance", "--controller", "pid,hobdob", "--seed", "7"];
    let (names, _) = both_ways_identical(dir.path(), &args);
    assert_eq!(names.len(), 5);
}

#[test]
fn lockstep_over_ipc_is_byte_identical_to_in_process_with_learning() {
    // Learning's update runs on the daemon's helper thread; lockstep waits for each correction
    // at its period's end, as the in-process law computes it inline (pid runs without learning
    // both ways: --no-learning is passed to its daemon).
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let args = ["--config", "config/learning.toml", "--scenario", "100hz", "--controller", "pid,hobdob", "--seed", "7"];
    let (names, local) = both_ways_identical(dir.path(), &args);
    assert_eq!(names, ["lab-learning-100hz-hobdob.csv", "lab-learning-100hz-pid.csv", "learning.csv", "summary.csv"]);
    // 200 periods of hobdob were learned (pid has none).
    let rows = csv_rows(&local.join("learning.csv"));
    assert_eq!(rows.len(), 200);
    assert!(rows.iter().all(|r| r["controller"] == "hobdob"));
}

/// A 3 s real-time run of lab 1hz in the shipped layout with `replacements` made to
/// config/default.toml; returns its runs.csv row.
fn realtime_run(replacements: &[(&str, &str)]) -> std::collections::HashMap<String, String> {
    let _serial = serial();
    let instance = unique_instance("rt");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("config.toml");
    std::fs::write(&config, galfenol_tests::config_variant_text("config/default.toml", replacements)).unwrap();
    let sim = start_plant_sim(&config, &instance, &[]);
    let out = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args([
                "--config",
                config.to_str().unwrap(),
                "--instance",
                &instance,
                "--scenario",
                "1hz",
                "--trace-dir",
                dir.path().to_str().unwrap(),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(120));
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("wake lateness p50"), "{stdout}");
    // Root here: real-time set-up must have worked (DESIGN §8). The step names are logged on
    // failure too, so look for each step's success: its outcome, and no degraded set-up.
    let stderr = String::from_utf8_lossy(&out.stderr);
    for outcome in ["all current and future pages locked", "pinned to CPU 1", "SCHED_FIFO priority 80"] {
        assert!(stderr.contains(outcome), "no \"{outcome}\" in the log: {stderr}");
    }
    assert!(!stdout.contains("DEGRADED") && !stderr.contains("running degraded"), "{stdout}\n{stderr}");
    if galfenol_rt::system::euid() == 0 {
        assert!(stderr.contains("running as root") && stderr.contains("CAP_SYS_NICE"), "root must be warned: {stderr}");
    }
    let runs = csv_rows(&dir.path().join("runs.csv"));
    assert_eq!(runs.len(), 1);
    let r = &runs[0];
    let n = |k: &str| r[k].parse::<u64>().unwrap();
    assert_eq!(r["end"], "Completed");
    assert_eq!(n("ticks"), 30_000);
    let elapsed_periods = (n("last_release_ns") - n("first_release_ns")) / n("period_ns") + 1;
    assert_eq!(n("ticks") + n("skipped"), elapsed_periods, "ticks run + releases skipped = periods elapsed");
    assert_eq!(n("records"), n("ticks"));
    assert_eq!(n("records_dropped"), 0);
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
    r.clone()
}

#[test]
fn realtime_run_accounts_for_every_tick() {
    // The default: the simulator is clocked by the release grid, so the daemon notifies only
    // the ARM, tick 0 (before the simulator knows the grid), END_OF_RUN, ticks in fault and
    // ticks whose sample had not come while the simulator was not yet on the grid.
    let r = realtime_run(&[]);
    let n = |k: &str| r[k].parse::<u64>().unwrap();
    // A simulator that missed the grid would wait for events that do not come (it looks every
    // 5 ms): nearly every sample would be stale.
    assert!(n("stale_samples") * 20 < n("ticks"), "{} of {} samples stale", n("stale_samples"), n("ticks"));
    assert!(
        n("notifications") >= 3 && n("notifications") <= 3 + n("stale_samples") + n("fault_ticks"),
        "a clocked simulator is not notified per tick: {} notifications in {} ticks",
        n("notifications"),
        n("ticks")
    );
}

#[test]
fn realtime_run_with_event_wakeups_notifies_every_actuation() {
    // The layout before the clocked simulator: woken by events, below the daemon's priority.
    let r = realtime_run(&[("priority = 70\nwait = \"clock\"", "priority = 70\nwait = \"event\"")]);
    let n = |k: &str| r[k].parse::<u64>().unwrap();
    assert_eq!(n("notifications"), n("ticks") + 2, "ARM, every tick and END_OF_RUN");
}

#[test]
fn second_daemon_for_an_instance_is_refused() {
    let _serial = serial();
    let instance = unique_instance("second");
    let config = repo_file("config/default.toml");
    let _sim = start_plant_sim(&config, &instance, &["--no-rt"]);
    let first = Proc::spawn(
        "first galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", &instance, "--no-rt", "--scenario", "1hz"])
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    std::thread::sleep(Duration::from_millis(500));
    let second = Proc::spawn(
        "second galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", &instance, "--no-rt", "--scenario", "1hz"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(30));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success());
    assert!(err.contains("another daemon (galfenold) is already running for instance"), "{err}");
    first.signal(libc::SIGTERM);
    assert!(first.wait(Duration::from_secs(10)).success(), "the first daemon stops cleanly");
}

#[test]
fn daemon_without_io_process_says_what_is_missing() {
    let _serial = serial();
    let instance = unique_instance("noio");
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(
        &cfg,
        galfenol_tests::config_variant_text("config/default.toml", &[("sample_timeout_ms = 2000", "sample_timeout_ms = 300")]),
    )
    .unwrap();
    let out = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", cfg.to_str().unwrap(), "--instance", &instance, "--no-rt", "--mode", "lockstep"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(30));
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is galfenol-plant-sim (or the hardware I/O process) running"), "{err}");
    assert!(services_of(&instance).is_empty());
}

#[test]
fn ctrl_c_stops_both_processes_and_leaves_no_shared_memory() {
    let _serial = serial();
    use std::io::BufRead;
    use std::os::unix::process::CommandExt;
    let instance = unique_instance("sigint");
    let mut run = Proc::spawn(
        "galfenol run",
        Command::new(bin("galfenol"))
            .current_dir(galfenol_tests::repo_root())
            .args(["run", "--config", "config/default.toml", "--instance", &instance])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .process_group(0),
    );
    // Wait until the daemon has printed its start line: both processes are up.
    let stdout = run.child().stdout.take().unwrap();
    let mut lines = std::io::BufReader::new(stdout).lines();
    let first = lines.next().unwrap().unwrap();
    assert!(first.starts_with("galfenold: realtime mode"), "{first}");
    assert!(!services_of(&instance).is_empty(), "services exist while running");
    std::thread::sleep(Duration::from_millis(300));
    // Ctrl-C: SIGINT to the whole process group, as a terminal does.
    // SAFETY: kill(2) on the process group we created.
    unsafe { libc::kill(-run.pid(), libc::SIGINT) };
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = run.wait(Duration::from_secs(20));
    assert!(status.success(), "galfenol run exits cleanly after Ctrl-C: {status}");
    assert!(rest.iter().any(|l| l.contains("[INTERRUPTED]")), "{rest:?}");
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

/// `galfenol run --stall-at-s steepest --stall-ticks 30` with `[controller.lookahead]` enabled
/// (DESIGN §13): the daemon gets the stall knob, its loop misses the 30 releases, and the I/O
/// side plays predicted commands over them; the run's report and runs.csv count them. Lower
/// bounds only: a host stall may add skipped releases, and a prediction the helper thread made
/// late covers fewer of them (the rest are held).
#[test]
fn galfenol_run_stalls_the_loop_and_the_lookahead_rides_through() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("lookahead.toml");
    let text = std::fs::read_to_string(repo_file("config/default.toml")).unwrap();
    assert!(text.contains("\n[controller.pid]\n"));
    std::fs::write(&config, text.replacen("\n[controller.pid]\n", "\n[controller.lookahead]\nenabled = true\n\n[controller.pid]\n", 1))
        .unwrap();
    let trace_dir = dir.path().join("trace");
    let instance = unique_instance("run-stall");
    let out = Proc::spawn(
        "galfenol run",
        Command::new(bin("galfenol"))
            .args(["run", "--config", config.to_str().unwrap(), "--instance", &instance, "--scenario", "100hz"])
            .args(["--stall-at-s", "steepest", "--stall-ticks", "30", "--trace-dir", trace_dir.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(120));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(stderr.contains("misses 30 releases after tick") && stderr.contains("the I/O side plays the predicted commands"), "{stderr}");
    assert!(stderr.contains("the loop misses releases on purpose"), "the daemon got the knob: {stderr}");
    let runs = csv_rows(&trace_dir.join("runs.csv"));
    assert_eq!(runs.len(), 1, "{runs:?}");
    let n = |k: &str| runs[0][k].parse::<u64>().unwrap();
    assert!(n("skipped") >= 30, "{:?}", runs[0]);
    assert!(n("io_predicted_ticks") + n("io_held_ticks") >= 30, "every missed release was played over: {:?}", runs[0]);
    assert!(n("io_predicted_ticks") >= 1, "the look-ahead played: {:?}", runs[0]);
    assert!(stdout.contains("played a predicted one over"), "the run's report says so: {stdout}");
    assert!(services_of(&instance).is_empty(), "left behind: {:?}", services_of(&instance));
}

/// Every file and socket under `dirs`.
fn iceoryx_files(dirs: &[&str]) -> std::collections::BTreeSet<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, out: &mut std::collections::BTreeSet<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.filter_map(Result::ok) {
            let path = e.path();
            match e.file_type() {
                Ok(t) if t.is_dir() => walk(&path, out),
                Ok(_) => {
                    out.insert(path);
                }
                Err(_) => {}
            }
        }
    }
    let mut out = std::collections::BTreeSet::new();
    for d in dirs {
        walk(std::path::Path::new(d), &mut out);
    }
    out
}

#[test]
fn shared_memory_and_service_files_are_owner_only() {
    use std::os::unix::fs::PermissionsExt;
    let _serial = serial();
    let dirs = ["/dev/shm", "/tmp/iceoryx2"];
    let before = iceoryx_files(&dirs);
    let instance = unique_instance("modes");
    let sim = start_plant_sim(&repo_file("config/default.toml"), &instance, &["--no-rt"]);
    let created: Vec<_> = iceoryx_files(&dirs).difference(&before).cloned().collect();
    assert!(!created.is_empty(), "the simulator created no iceoryx2 resources?");
    for path in &created {
        if let Ok(meta) = std::fs::metadata(path) {
            let mode = meta.permissions().mode() & 0o777;
            assert_eq!(mode & 0o077, 0, "{} is mode {mode:o}: group or others could open it", path.display());
        }
    }
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
}
