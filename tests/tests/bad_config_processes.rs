//! Bad configuration meets the real binaries: every case of the shared table (plus what only a
//! running process can check: a CPU this machine lacks, a missing or unreadable file) makes
//! `galfenold` and `galfenol-plant-sim` exit 2 with file, line and key, before anything starts:
//! no process keeps running and no shared memory is left for the instance.

use galfenol_tests::{bin, repo_file, services_of, unique_instance};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

include!("../../crates/settings/tests/cases/bad_configs_table.rs");

/// Run `program --config path --instance instance` with a watchdog; (exit code, stderr).
fn run(program: &str, path: &Path, instance: &str) -> (Option<i32>, String) {
    let child = Command::new(bin(program))
        .args(["--config", path.to_str().unwrap(), "--instance", instance])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let out = galfenol_tests::Proc::from_child(program, child).wait_with_output(Duration::from_secs(20));
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn check(what: &str, path: &Path, key: Option<&str>, reason: &str) {
    for program in ["galfenold", "galfenol-plant-sim"] {
        let instance = unique_instance("badcfg");
        let (code, err) = run(program, path, &instance);
        assert_eq!(code, Some(2), "{program}, {what}: exit {code:?}: {err}");
        let file = path.file_name().unwrap().to_string_lossy();
        assert!(err.contains(&*file), "{program}, {what}: the file is not named: {err}");
        if let Some(key) = key {
            assert!(err.contains(&format!("{file}:")) && err.contains(&format!("key `{key}`")), "{program}, {what}: {err}");
        }
        assert!(err.contains(reason), "{program}, {what}: reason lacks \"{reason}\": {err}");
        assert!(!err.contains("panicked"), "{program}, {what}: {err}");
        assert!(services_of(&instance).is_empty(), "{program}, {what}: shared memory left: {:?}", services_of(&instance));
    }
}

#[test]
fn every_table_case_stops_both_binaries_before_anything_starts() {
    let text = std::fs::read_to_string(repo_file("config/default.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    assert!(CASES.len() >= 30);
    for (i, &(what, from, to, key, reason)) in CASES.iter().enumerate() {
        let path = dir.path().join(format!("broken-{i}.toml"));
        std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
        check(what, &path, Some(key), reason);
    }
}

#[test]
fn machine_checks_missing_and_unreadable_files() {
    let text = std::fs::read_to_string(repo_file("config/default.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cpus = galfenol_rt::system::available_cpus();
    let absent = (0..64).find(|c| !cpus.contains(c)).unwrap();
    // The daemon checks its CPUs, the simulator its own.
    let daemon_cpu = dir.path().join("daemon-cpu.toml");
    std::fs::write(
        &daemon_cpu,
        text.replacen("[daemon]\nmode = \"realtime\"\ncpu = 1", &format!("[daemon]\nmode = \"realtime\"\ncpu = {absent}"), 1),
    )
    .unwrap();
    let instance = unique_instance("badcpu");
    let (code, err) = run("galfenold", &daemon_cpu, &instance);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("key `daemon.cpu`") && err.contains("does not exist on this machine"), "{err}");
    let sim_cpu = dir.path().join("sim-cpu.toml");
    std::fs::write(&sim_cpu, text.replacen("[plant_sim]\ncpu = 1", &format!("[plant_sim]\ncpu = {absent}"), 1)).unwrap();
    let (code, err) = run("galfenol-plant-sim", &sim_cpu, &instance);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("key `plant_sim.cpu`") && err.contains("does not exist on this machine"), "{err}");
    assert!(services_of(&instance).is_empty());

    check("missing file", &dir.path().join("no-such.toml"), None, "no-such.toml");
    // A directory cannot be read as a file, whoever runs the test (root reads any mode).
    let not_a_file = dir.path().join("a-directory.toml");
    std::fs::create_dir(&not_a_file).unwrap();
    check("unreadable file", &not_a_file, None, "a-directory.toml");
}

#[test]
fn simulator_wait_override_obeys_the_file_rules() {
    let config = repo_file("config/default.toml");
    let instance = unique_instance("badwait");
    let run_with = |wait: &str| {
        let out = Command::new(bin("galfenol-plant-sim"))
            .args(["--config", config.to_str().unwrap(), "--instance", &instance, "--wait", wait])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let out = galfenol_tests::Proc::from_child("galfenol-plant-sim", out).wait_with_output(Duration::from_secs(20));
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    // The shipped layout puts the simulator at FIFO 70 on the daemon's CPU: a spinner there is
    // refused from the command line as it is from the file.
    let (code, err) = run_with("spin");
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--wait spin") && err.contains("livelocks"), "{err}");
    let (code, err) = run_with("sleepy");
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("possible values: clock, event, spin"), "{err}");
    assert!(services_of(&instance).is_empty(), "{:?}", services_of(&instance));
}

#[test]
fn a_bad_instance_name_is_bad_input_for_every_binary() {
    // The same mistake gets the same answer everywhere: the message names --instance, exit 2.
    let config = repo_file("config/default.toml");
    let cfg = config.to_str().unwrap();
    let cases: [(&str, Vec<&str>); 7] = [
        ("galfenold", vec!["--config", cfg, "--instance", "a/b", "--no-rt"]),
        ("galfenol-plant-sim", vec!["--config", cfg, "--instance", "a/b", "--no-rt"]),
        ("galfenol-loopback-io", vec!["--config", cfg, "--instance", "a/b", "--no-rt"]),
        ("galfenol", vec!["monitor", "--instance", "a/b", "--plain"]),
        ("galfenol", vec!["record", "--instance", "a/b", "--out", "/nonexistent/never-written"]),
        ("galfenol", vec!["clear-fault", "--instance", "a/b"]),
        ("galfenol", vec!["io-check", "--instance", "a/b"]),
    ];
    for (program, args) in cases {
        let out = galfenol_tests::Proc::spawn(
            program,
            std::process::Command::new(bin(program)).args(&args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()),
        )
        .wait_with_output(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{program} {args:?}: {err}");
        assert!(err.contains("--instance") && err.contains("a/b"), "{program} {args:?}: {err}");
    }
}
