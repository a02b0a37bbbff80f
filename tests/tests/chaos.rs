//! The chaos soak in CI (issue 27, item 10): `galfenol chaos --faults 16` against a real-time
//! daemon and simulator, each fault kind at least once. The verdict counts: faults injected and
//! survived (the safe state on the tick the configuration's rule says, 0 V on every tick in
//! fault, the fault over after the configured good samples), the daemon alive, every gap in the
//! tick numbers counted by the daemon (skipped or dropped) or by the client, `runs.csv` and the
//! daemon's log agreeing with the trace. Where this VM's host stalls fault the loop, those faults
//! must be explained by the daemon (`io_stalled`, `steal`); they are counted, not failures.
//! Watchdogs only guard a hang; nothing here depends on how fast the machine is.

use galfenol_tests::{Proc, bin, csv_rows, repo_file, start_plant_sim, unique_instance};
use std::process::Command;
use std::time::Duration;

/// Run `galfenol ARGS`, at most `watchdog`.
fn galfenol(args: &[&str], watchdog: Duration) -> std::process::Output {
    let child = Command::new(bin("galfenol"))
        .current_dir(galfenol_tests::repo_root())
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    Proc::from_child("galfenol chaos", child).wait_with_output(watchdog)
}

fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

#[test]
fn a_counted_chaos_schedule_is_survived_fault_by_fault() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("chaos");
    let instance = unique_instance("chaos");
    let config = repo_file("config/default.toml");
    let o = galfenol(
        &[
            "chaos",
            "--faults",
            "16",
            "--seed",
            "27",
            "--instance",
            &instance,
            "--config",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(600),
    );
    let said = text(&o);
    eprintln!("{said}");
    assert!(galfenol_tests::services_of(&instance).is_empty(), "left behind: {:?}", galfenol_tests::services_of(&instance));

    let faults = csv_rows(&out.join("chaos.csv"));
    assert_eq!(faults.len(), 16, "{said}");
    let kinds: std::collections::BTreeSet<&str> = faults.iter().filter(|f| f["injected"] == "true").map(|f| f["kind"].as_str()).collect();
    assert_eq!(kinds.len(), 15, "every kind injected at least once: {kinds:?}");
    let not_survived: Vec<String> = faults
        .iter()
        .filter(|f| f["survived"] != "true")
        .map(|f| format!("{} {}: {}", f["kind"], f["detail"], f["failures_and_notes"]))
        .collect();
    assert!(not_survived.is_empty(), "faults not survived:\n{}", not_survived.join("\n"));

    let summary = &csv_rows(&out.join("chaos-summary.csv"))[0];
    let n = |k: &str| summary[k].parse::<u64>().unwrap_or_else(|_| panic!("{k} = {}", summary[k]));
    assert_eq!(summary["daemon_alive"], "true", "{summary:?}");
    assert_eq!((n("faults_injected"), n("faults_survived")), (16, 16), "{summary:?}");
    assert_eq!(n("unannounced_ticks"), 0, "every gap counted: {summary:?}");
    assert!(summary["host_stall_faults"].ends_with("(0 unexplained)"), "{summary:?}");
    assert!(summary["failures"].is_empty(), "{summary:?}");
    assert!(n("rss_anon_end_kib") <= n("rss_anon_start_kib") + n("rss_anon_budget_kib"), "{summary:?}");

    // The daemon's own accounts, read here again: every tick reached telemetry or was counted
    // dropped; the daemon's faults are the ones the table lists plus the host stalls; each is
    // logged as it begins.
    let run = csv_rows(&out.join("daemon/runs.csv")).pop().expect("a row in runs.csv");
    let r = |k: &str| run[k].parse::<u64>().unwrap();
    assert_eq!(r("records") + r("records_dropped"), r("ticks"), "{run:?}");
    assert_eq!(r("ticks"), n("ticks"));
    let listed: u64 = faults.iter().map(|f| f["daemon_faults"].parse::<u64>().unwrap()).sum();
    let stalls: u64 = summary["host_stall_faults"].split(' ').next().unwrap().parse().unwrap();
    assert_eq!(r("faults"), listed + stalls, "{run:?}");
    // Injected faults fault the daemon: at least the I/O kills and the long enough bad-sample runs.
    assert!(r("faults_io_lost") >= faults.iter().filter(|f| f["kind"] == "I/O process killed").count() as u64, "{run:?}");
    let log = std::fs::read_to_string(out.join("daemon.log")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("FAULT:")).count() as u64, r("faults"));
    assert!(o.status.success(), "exit {:?}: {said}", o.status);
}

#[test]
fn bad_arguments_are_refused_and_so_is_an_instance_a_daemon_owns() {
    for (args, says) in [
        (vec!["chaos", "--faults", "5"], "at least 15"),
        (vec!["chaos", "--duration-s", "0"], "--duration-s"),
        (vec!["chaos", "--faults", "16", "--duration-s", "60"], "cannot be used with"),
        (vec!["chaos", "--seed", "x"], "--seed"),
        (vec!["chaos", "--config", "/nonexistent/galfenol.toml"], "/nonexistent/galfenol.toml"),
    ] {
        let o = galfenol(&args, Duration::from_secs(30));
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", text(&o));
        assert!(text(&o).contains(says), "{args:?}: {}", text(&o));
    }
    let _serial = galfenol_tests::realtime_lock();
    let config = repo_file("config/default.toml");
    let instance = unique_instance("chaos-owned");
    let sim = start_plant_sim(&config, &instance, &[]);
    let daemon = galfenol_tests::start_daemon(&config, &instance, &["--scenario", "1hz", "--forever"]);
    let mut up = false;
    for _ in 0..200 {
        if galfenol_tests::services_of(&instance).iter().any(|s| s.ends_with("telemetry/status")) {
            up = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(up, "the daemon did not publish: {:?}", galfenol_tests::services_of(&instance));
    let dir = tempfile::tempdir().unwrap();
    let o = galfenol(&["chaos", "--instance", &instance, "--out", dir.path().to_str().unwrap()], Duration::from_secs(60));
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("already running on instance"), "{}", text(&o));
    assert!(daemon.is_running(), "the running daemon was left alone");
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
}
