//! Watching from elsewhere (issue 16), with the real binaries and real clients written elsewhere:
//! two "hosts" on this machine (two iceoryx2 roots, sharing no shared memory) joined by `galfenol
//! bridge` over zenoh on 127.0.0.1; a Foxglove client (`@foxglove/ws-protocol`, Node) on
//! `galfenol foxglove`; the PyPI `mcap` reader on `galfenol record --format mcap`.
//!
//! Who may connect (docs/remote.md, "Who may do what"): a Foxglove client without the token, with a wrong
//! one, or from a browser page not allowed is refused at the handshake and changes nothing; a
//! process of another uid can neither reach the bus nor read the token; a bridge carries operator
//! requests only over a loopback-only or mutual-TLS link and attributes each to its zenoh peer.
//!
//! The Node and Python clients are installed by the test command (scripts/test).

use galfenol_bus::ports::IPC_ROOT_ENV;
use galfenol_tests::{Proc, bin, config_variant_text, csv_rows, repo_file, start_until_ready, unique_instance};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

/// A run of `seconds` of the 1hz scenario (10 kHz), its error window the whole run.
fn config(dir: &Path, seconds: u32) -> PathBuf {
    let path = dir.join(format!("run{seconds}.toml"));
    let text = config_variant_text(
        "config/default.toml",
        &[("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", &format!("duration_s = {seconds}.0\nerror_window_s = [1.0, {seconds}.0]"))],
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// `galfenol ARGS…` on the "host" whose iceoryx2 root is `root`, output taken.
fn galfenol(name: &str, root: &Path, args: &[&str]) -> Proc {
    Proc::spawn(name, Command::new(bin("galfenol")).env(IPC_ROOT_ENV, root).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()))
}

/// The plant simulator and the daemon on `root`: returns (sim, daemon).
fn stage(root: &Path, config: &Path, instance: &str, daemon_args: &[&str]) -> (Proc, Proc) {
    let sim = start_until_ready(
        "galfenol-plant-sim",
        Command::new(bin("galfenol-plant-sim"))
            .env(IPC_ROOT_ENV, root)
            .args(["--config", config.to_str().unwrap(), "--instance", instance])
            .args(daemon_args.iter().filter(|a| **a == "--no-rt")),
    );
    (sim, daemon_on(root, config, instance, daemon_args))
}

/// The daemon on `root`, running the 1hz scenario once.
fn daemon_on(root: &Path, config: &Path, instance: &str, daemon_args: &[&str]) -> Proc {
    Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .env(IPC_ROOT_ENV, root)
            .args(["--config", config.to_str().unwrap(), "--instance", instance, "--scenario", "1hz"])
            .args(daemon_args)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
}

/// Wait for a process's first stdout line (its "ready" line), returning it and the later lines
/// (read on, so the process never blocks on a full pipe).
fn first_line(p: &mut Proc) -> (String, std::sync::mpsc::Receiver<String>) {
    use std::io::BufRead;
    let stdout = p.child().stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (rx.recv_timeout(Duration::from_secs(30)).expect("no first line"), rx)
}

/// The instance's telemetry services on `root`, opened or created now with the daemon's settings
/// (the daemon opens them) and held until dropped; returns once `subscribers` clients are attached
/// to the trace, so a run started afterwards is seen from its first tick however slow the
/// machine is.
fn telemetry_attached(
    root: &Path,
    instance: &str,
    subscribers: usize,
) -> (iceoryx2::prelude::Node<galfenol_bus::ports::Ipc>, galfenol_bus::ports::TelemetryServices) {
    use iceoryx2::service::port_factory::PortFactory;
    let config = galfenol_bus::ports::config_with_root(root.to_str().unwrap()).unwrap();
    let node = galfenol_bus::ports::node_with("test-telemetry", &config).unwrap();
    let names = galfenol_bus::ServiceNames::new(instance).unwrap();
    let services = galfenol_bus::ports::TelemetryServices::open_or_create(&node, &names).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while services.trace.dynamic_config().number_of_subscribers() < subscribers {
        assert!(std::time::Instant::now() < deadline, "{subscribers} client(s) did not attach to {instance} within 60 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    (node, services)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Rows of a recording by (run, k).
fn by_tick(rows: &[HashMap<String, String>]) -> std::collections::BTreeMap<(u32, u64), &HashMap<String, String>> {
    rows.iter().map(|r| ((r["run_id"].parse().unwrap(), r["k"].parse().unwrap()), r)).collect()
}

/// Whether a service named `suffix` of `instance` exists under `root`.
fn exists_on(root: &Path, instance: &str, suffix: &str) -> bool {
    use iceoryx2::prelude::*;
    let config = galfenol_bus::ports::config_with_root(root.to_str().unwrap()).unwrap();
    let name = format!("galfenol/{instance}/{suffix}");
    let mut found = false;
    ipc::Service::list(&config, |s| {
        found |= s.static_details.name().to_string() == name;
        CallbackProgression::Continue
    })
    .unwrap();
    found
}

#[test]
fn a_remote_recorder_equals_the_local_one_and_the_remote_host_reaches_nothing_else() {
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("remote");
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("host-a"), dir.path().join("host-b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut export = galfenol("bridge export", &a, &["bridge", "export", "--instance", &instance, "--listen", &endpoint]);
    let mut import = galfenol("bridge import", &b, &["bridge", "import", "--instance", &instance, "--connect", &endpoint]);
    let (ready, export_lines) = first_line(&mut export);
    assert!(ready.contains("exporting"), "{ready}");
    let (ready, _) = first_line(&mut import);
    assert!(ready.contains("importing") && ready.contains("read-only"), "{ready}");
    let (local_prefix, remote_prefix) = (dir.path().join("local"), dir.path().join("remote"));
    let local = galfenol(
        "local record",
        &a,
        &["record", "--instance", &instance, "--out", local_prefix.to_str().unwrap(), "--wait-s", "30", "--ticks", "60000"],
    );
    let remote = galfenol(
        "remote record",
        &b,
        &["record", "--instance", &instance, "--out", remote_prefix.to_str().unwrap(), "--wait-s", "30", "--ticks", "60000"],
    );
    // The exporter and the local recorder on host A, the remote recorder on host B.
    let _host_a = telemetry_attached(&a, &instance, 2);
    let _host_b = telemetry_attached(&b, &instance, 1);

    // Run 1: 60 000 ticks in real time, watched from host B.
    let cfg = config(dir.path(), 6);
    let (sim, daemon) = stage(&a, &cfg, &instance, &["--trace-dir", dir.path().to_str().unwrap()]);
    // The remote monitor, until it sees the run (the daemon's first snapshot crosses the bridge).
    let mut monitor = None;
    for _ in 0..30 {
        let o = galfenol("remote monitor", &b, &["monitor", "--plain", "--instance", &instance, "--lines", "2"])
            .wait_with_output(Duration::from_secs(30));
        let running = String::from_utf8_lossy(&o.stdout).contains("RUNNING");
        monitor = Some(o);
        if running {
            break;
        }
    }
    let monitor = monitor.unwrap();
    // Host B has the telemetry and nothing else: no I/O service, and (read-only) no request service.
    for suffix in ["io/actuation", "io/sensor", "io/actuation-ready", "io/sensor-ready", "params/request"] {
        assert!(!exists_on(&b, &instance, suffix), "{suffix} must not exist on the remote host");
    }
    assert!(exists_on(&a, &instance, "io/actuation"), "the check would see it: it exists on host A");
    assert!(exists_on(&b, &instance, "telemetry/trace"));
    assert!(daemon.wait(Duration::from_secs(90)).success());
    // The last batches cross the bridge after the run: each recorder stops by itself once it
    // wrote the run's 60 000 ticks (a watchdog of 60 s: one that missed a tick never gets there).
    let (local, remote) = (local.wait_with_output(Duration::from_secs(60)), remote.wait_with_output(Duration::from_secs(60)));
    let text = String::from_utf8_lossy(&monitor.stdout);
    assert!(monitor.status.success() && text.contains("lab/1hz hobdob RUNNING") && text.contains("lateness p50"), "remote monitor: {text}");
    for (name, out) in [("local", &local), ("remote", &remote)] {
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && text.contains("gapless"), "{name} recorder: {text}{}", String::from_utf8_lossy(&out.stderr));
    }
    let (l, r) = (csv_rows(&local_prefix.with_extension("csv")), csv_rows(&remote_prefix.with_extension("csv")));
    let (lt, rt) = (by_tick(&l), by_tick(&r));
    // Both attached before the run's first batch: both hold the whole run, row for row equal.
    let common: Vec<_> = lt.keys().filter(|k| rt.contains_key(k)).collect();
    assert!(common.len() == 60_000 && l.len() == 60_000, "{} ticks in common ({} local, {} remote)", common.len(), l.len(), r.len());
    for k in &common {
        assert_eq!(lt[k], rt[k], "tick {k:?}");
    }
    assert_eq!(r.len(), 60_000, "the remote recording has the whole run");

    // Run 2: the remote side stopped (SIGSTOP) for the whole run: the loop does not notice.
    import.signal(libc::SIGSTOP);
    let local2_prefix = dir.path().join("local2");
    let local2 = galfenol(
        "local record 2",
        &a,
        &["record", "--instance", &instance, "--out", local2_prefix.to_str().unwrap(), "--wait-s", "30", "--ticks", "30000"],
    );
    // The exporter and the new recorder, before the run.
    let _host_a2 = telemetry_attached(&a, &instance, 2);
    let cfg3 = config(dir.path(), 3);
    let trace_dir2 = dir.path().join("run2");
    let daemon2 = daemon_on(&a, &cfg3, &instance, &["--trace-dir", trace_dir2.to_str().unwrap()]);
    assert!(daemon2.wait(Duration::from_secs(60)).success());
    import.signal(libc::SIGCONT);
    let local2 = local2.wait_with_output(Duration::from_secs(60));
    assert!(String::from_utf8_lossy(&local2.stdout).contains("gapless"), "{}", String::from_utf8_lossy(&local2.stdout));
    for run_dir in [dir.path().to_path_buf(), trace_dir2] {
        let row = &csv_rows(&run_dir.join("runs.csv"))[0];
        let n = |k: &str| row[k].parse::<u64>().unwrap();
        // The loop never waits for a client: the telemetry thread kept up (nothing dropped) with
        // the far side stopped as with it running.
        assert_eq!(row["end"], "Completed");
        assert_eq!(n("records_dropped"), 0, "{}", run_dir.display());
    }
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    for p in [&export, &import] {
        p.signal(libc::SIGINT);
    }
    let (e, i) = (export.wait_with_output(Duration::from_secs(20)), import.wait_with_output(Duration::from_secs(20)));
    assert!(e.status.success() && i.status.success(), "{}{}", String::from_utf8_lossy(&e.stderr), String::from_utf8_lossy(&i.stderr));
    // The bridge carried both runs' batches out (run 2 while the other side was stopped).
    let stopped: String = export_lines.try_iter().collect::<Vec<_>>().join("\n");
    let carried: u64 =
        stopped.split("telemetry/trace ").nth(1).and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next()).unwrap().parse().unwrap();
    // 900 batches in the two runs; a stall of the exporter longer than its 1 s buffer may cost a few.
    assert!(carried >= 850, "{stopped}");
}

#[test]
fn operator_requests_cross_only_when_both_sides_allow_them() {
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("remote-ops");
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("host-a"), dir.path().join("host-b"), dir.path().join("host-c"));
    for host in [&a, &b, &c] {
        std::fs::create_dir_all(host).unwrap();
    }
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut export =
        galfenol("bridge export", &a, &["bridge", "export", "--instance", &instance, "--listen", &endpoint, "--allow-operator-requests"]);
    let mut import =
        galfenol("bridge import", &b, &["bridge", "import", "--instance", &instance, "--connect", &endpoint, "--allow-operator-requests"]);
    first_line(&mut export);
    let (ready, _) = first_line(&mut import);
    assert!(ready.contains("params/get") && ready.contains("params/set"), "{ready}");
    let importer_zid = ready.split("zenoh id ").nth(1).and_then(|s| s.split(')').next()).unwrap_or_else(|| panic!("{ready}")).to_owned();
    // Host C imports from the same exporter without the flag: one side only.
    let mut import_c = galfenol("bridge import (read-only)", &c, &["bridge", "import", "--instance", &instance, "--connect", &endpoint]);
    let (ready_c, _) = first_line(&mut import_c);
    assert!(ready_c.contains("read-only"), "{ready_c}");
    // A lockstep daemon (no real time), run after run until stopped.
    let cfg = config(dir.path(), 30);
    let (sim, daemon) = stage(&a, &cfg, &instance, &["--mode", "lockstep", "--no-rt", "--forever"]);
    // The path from host B to the daemon and back is up once a read from host B is answered.
    let mut answered = false;
    for _ in 0..30 {
        let o = galfenol("params", &b, &["params", "--instance", &instance, "--wait-s", "1"]).wait_with_output(Duration::from_secs(30));
        if o.status.success() {
            answered = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(answered, "no answer to a read from host B within about 40 s");
    assert!(exists_on(&b, &instance, "params/request") && !exists_on(&b, &instance, "io/actuation"));
    // From host B: a refused change names its key; a good one is applied by the daemon on host A.
    let refused =
        galfenol("set", &b, &["set", "--instance", &instance, "controller.dob.bandwidth_hz=-5"]).wait_with_output(Duration::from_secs(30));
    let text = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{text}");
    assert!(text.contains("controller.dob.bandwidth_hz"), "{text}");
    // An accepted set from host B, and a clear-fault the daemon answers (it is not in fault).
    let set =
        galfenol("set", &b, &["set", "--instance", &instance, "controller.dob.bandwidth_hz=450"]).wait_with_output(Duration::from_secs(30));
    let said = String::from_utf8_lossy(&set.stdout);
    assert!(set.status.success() && said.contains("generation 1"), "{said}{}", String::from_utf8_lossy(&set.stderr));
    let clear = galfenol("clear-fault", &b, &["clear-fault", "--instance", &instance]).wait_with_output(Duration::from_secs(30));
    let said = String::from_utf8_lossy(&clear.stderr);
    assert!(clear.status.code() == Some(2) && said.contains("not in fault"), "{said}");
    // Host C, whose importer did not allow operator requests, sees the telemetry and no request
    // service: nothing it runs reaches the daemon.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !exists_on(&c, &instance, "telemetry/trace") {
        assert!(std::time::Instant::now() < deadline, "no telemetry on host C within 30 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!exists_on(&c, &instance, "params/request"));
    let set_c =
        galfenol("set", &c, &["set", "--instance", &instance, "controller.dob.bandwidth_hz=300"]).wait_with_output(Duration::from_secs(30));
    assert_eq!(set_c.status.code(), Some(2), "{}", String::from_utf8_lossy(&set_c.stderr));
    assert!(String::from_utf8_lossy(&set_c.stderr).contains("no daemon is running"), "{}", String::from_utf8_lossy(&set_c.stderr));
    let shown = galfenol("params", &b, &["params", "--instance", &instance]).wait_with_output(Duration::from_secs(30));
    let listed = String::from_utf8_lossy(&shown.stdout);
    assert!(
        shown.status.success() && listed.contains("[controller") && listed.starts_with("# parameter generation 1\n"),
        "{listed}{}",
        String::from_utf8_lossy(&shown.stderr)
    );
    // A request from host B that names itself (via "forged") reaches host A's daemon attributed
    // to the zenoh peer it came through, and nothing else.
    let mut watch = RequestWatch::attach(&a, &instance);
    publish_request(&b, &instance, galfenol_bus::params::ParamOp::SET, "controller.dob.bandwidth_hz=-6", "forged by the desk");
    let seen = watch.next(|r| r.op == galfenol_bus::params::ParamOp::SET && r.text.starts_with("controller.dob.bandwidth_hz=-6"));
    // (Host C's importer is connected too: the exporter may name both peers, "remote one of …".)
    assert!(seen.via.starts_with("remote ") && seen.via.contains(&importer_zid) && !seen.via.contains("forged"), "{}", seen.via);
    daemon.signal(libc::SIGINT);
    daemon.wait(Duration::from_secs(30));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    for p in [&export, &import, &import_c] {
        p.signal(libc::SIGINT);
    }
    export.wait(Duration::from_secs(20));
    import.wait(Duration::from_secs(20));
    import_c.wait(Duration::from_secs(20));
}

#[test]
fn bad_bridge_arguments_are_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let broken = dir.path().join("z.json5");
    std::fs::write(&broken, "{ mode: \"peer\", listen: { endpoints: [ }").unwrap();
    for (args, expect) in [
        (vec!["bridge", "export"], "give --listen or --connect"),
        (vec!["bridge", "import", "--connect", "127.0.0.1:7447"], "--connect 127.0.0.1:7447"),
        (vec!["bridge", "import", "--zenoh-config", broken.to_str().unwrap()], "z.json5"),
        (vec!["bridge", "export", "--listen", "tcp/127.0.0.1:0", "--instance", "a b"], "--instance"),
        (vec!["bridge", "export", "--listen", "tcp/127.0.0.1:0", "--avoid-cpu", "x"], "--avoid-cpu"),
        // Operator requests over plain TCP off loopback: refused before the session opens (192.0.2.1
        // is never contacted, and nothing listens on 0.0.0.0).
        (vec!["bridge", "import", "--connect", "tcp/192.0.2.1:7447", "--allow-operator-requests"], "--allow-operator-requests: refused"),
        (vec!["bridge", "export", "--listen", "tcp/0.0.0.0:0", "--allow-operator-requests"], "--allow-operator-requests: refused"),
        (
            vec!["bridge", "export", "--listen", "tcp/127.0.0.1:0", "--connect", "tcp/192.0.2.1:7447", "--allow-operator-requests"],
            "tcp/192.0.2.1:7447",
        ),
    ] {
        let out = galfenol("bridge", dir.path(), &args).wait_with_output(Duration::from_secs(20));
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {text}");
        assert!(text.contains(expect), "{args:?}: {text}");
    }
}

/// The trace rows of a recording as (run, k) → row, for comparing with a viewer's messages.
fn csv_by_tick(path: &Path) -> std::collections::BTreeMap<(u32, u64), HashMap<String, String>> {
    csv_rows(path).into_iter().map(|r| ((r["run_id"].parse().unwrap(), r["k"].parse().unwrap()), r)).collect()
}

/// A CSV value as the f64 a JSON message carries (NaN: null).
fn csv_number(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

#[test]
fn a_foxglove_client_decodes_the_trace_the_recorder_wrote_and_tuning_is_checked() {
    let client = repo_file("tests/clients/foxglove/client.js");
    assert!(
        repo_file("tests/clients/foxglove/node_modules/@foxglove/ws-protocol").is_dir(),
        "run scripts/test (it installs the Node client)"
    );
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("foxglove");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("host");
    std::fs::create_dir_all(&root).unwrap();
    let mut server = galfenol("foxglove", &root, &["foxglove", "--instance", &instance, "--listen", "127.0.0.1:0", "--allow-tuning"]);
    let (line, _) = first_line(&mut server);
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).unwrap_or_else(|| panic!("{line}")).to_owned();
    let prefix = dir.path().join("rec");
    let recorder = galfenol(
        "record",
        &root,
        &["record", "--instance", &instance, "--out", prefix.to_str().unwrap(), "--wait-s", "30", "--ticks", "80000"],
    );
    let node = Proc::spawn(
        "node client",
        Command::new("node")
            .args([client.to_str().unwrap(), &url, "12000", "--timeout-s", "90", "--set", "controller.dob.bandwidth_hz=-5"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    // The server and the recorder.
    let _telemetry = telemetry_attached(&root, &instance, 2);
    let cfg = config(dir.path(), 8);
    let (sim, daemon) = stage(&root, &cfg, &instance, &["--mode", "lockstep", "--no-rt"]);
    let out = node.wait_with_output(Duration::from_secs(120));
    assert!(daemon.wait(Duration::from_secs(120)).success());
    // The recorder stops by itself with the run's 80 000 ticks.
    let rec = recorder.wait_with_output(Duration::from_secs(60));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    server.signal(libc::SIGINT);
    server.wait(Duration::from_secs(20));
    assert!(out.status.success(), "node client: {}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&rec.stdout).contains("gapless"), "{}", String::from_utf8_lossy(&rec.stdout));

    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let advertised: Vec<&str> = lines.iter().find(|l| l["event"] == "advertise").unwrap()["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["topic"].as_str().unwrap())
        .collect();
    for topic in ["/trace", "/status", "/rt", "/latency"] {
        assert!(advertised.contains(&topic), "{topic} not advertised: {advertised:?}");
    }
    // 12 000 trace messages (1.2 s of ticks), each equal to the recorder's row of the same tick.
    let csv = csv_by_tick(&prefix.with_extension("csv"));
    let trace: Vec<&serde_json::Value> = lines.iter().filter(|l| l["topic"] == "/trace").map(|l| &l["data"]).collect();
    assert_eq!(trace.len(), 12_000);
    for m in &trace {
        let key = (m["run_id"].as_u64().unwrap() as u32, m["k"].as_u64().unwrap());
        let row = csv.get(&key).unwrap_or_else(|| panic!("tick {key:?} not in the recording"));
        for field in ["x_d_m", "y_meas_m", "error_m", "u_v", "d_hat_n", "h_hat_a", "i_hat_a", "y_true_m"] {
            assert_eq!(m[field].as_f64(), csv_number(&row[field]), "{field} at {key:?}");
        }
        for field in ["lateness_ns", "compute_ns", "end_to_end_ns", "flags", "generation"] {
            assert_eq!(m[field].as_u64().unwrap().to_string(), row[field], "{field} at {key:?}");
        }
    }
    // In tick order, each tick once (a client slower than the run may miss some: the server drops
    // for it rather than make anyone wait, so how many are consecutive depends on the machine).
    let keys: Vec<(u64, u64)> = trace.iter().map(|m| (m["run_id"].as_u64().unwrap(), m["k"].as_u64().unwrap())).collect();
    assert!(keys.windows(2).all(|w| w[0] < w[1]), "trace messages out of tick order");
    assert!(lines.iter().any(|l| l["topic"] == "/status" && l["data"]["scenario"] == "1hz"));
    // Every status carries the I/O side's counts of held and predicted ticks (0 in lockstep).
    for s in lines.iter().filter(|l| l["topic"] == "/status").map(|l| &l["data"]["counters"]) {
        assert!(s["io_held_ticks"].is_u64() && s["io_predicted_ticks"].is_u64(), "{s}");
    }
    assert!(lines.iter().any(|l| l["topic"] == "/latency" && l["data"]["compute"]["count"].as_u64() > Some(0)));
    // Parameters: every live key; a refused set leaves the value and says why, naming the key.
    let all = lines.iter().find(|l| l["id"] == "get-all").unwrap();
    let names: Vec<&str> = all["parameters"].as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"controller.kind") && names.contains(&"controller.dob.bandwidth_hz"), "{names:?}");
    let before =
        all["parameters"].as_array().unwrap().iter().find(|p| p["name"] == "controller.dob.bandwidth_hz").unwrap()["value"].clone();
    let set = lines.iter().find(|l| l["id"] == "set").unwrap();
    assert_eq!(set["parameters"][0]["value"], before, "a refused set leaves the value: {set}");
    let why = set["statuses"].as_array().unwrap().iter().map(|s| s["message"].as_str().unwrap()).collect::<Vec<_>>().join(" | ");
    assert!(why.contains("refused") && why.contains("controller.dob.bandwidth_hz"), "{why}");
}

#[test]
fn an_mcap_recording_reads_in_the_python_reader_and_equals_the_csv_even_when_killed() {
    let reader = repo_file("tests/clients/mcap/read_mcap.py");
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("mcap");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("host");
    std::fs::create_dir_all(&root).unwrap();
    let (csv_prefix, mcap_prefix, killed_prefix) = (dir.path().join("rec"), dir.path().join("rec-mcap"), dir.path().join("killed"));
    // The run is 80 000 ticks: the two kept recorders stop by themselves once they hold it.
    let rec = |name, prefix: &Path, format| {
        let args = [
            "record",
            "--instance",
            &instance,
            "--out",
            prefix.to_str().unwrap(),
            "--format",
            format,
            "--wait-s",
            "30",
            "--ticks",
            "80000",
        ];
        galfenol(name, &root, &args)
    };
    let csv = rec("csv record", &csv_prefix, "csv");
    let mcap = rec("mcap record", &mcap_prefix, "mcap");
    let killed = rec("mcap record (killed)", &killed_prefix, "mcap");
    // The three recorders.
    let _telemetry = telemetry_attached(&root, &instance, 3);
    // In real time (10 000 ticks a second), so "mid-run" is a time.
    let cfg = config(dir.path(), 8);
    let (sim, daemon) = stage(&root, &cfg, &instance, &[]);
    // Killed mid-run, once its file holds 8 MiB, however late the recorder got there. A chunk ends
    // at 1 MiB or at the recorder's flush every second; at about 640 B a tick with the other
    // channels (files killed at 3 and 6 MiB held 5 490 and 9 817 readable ticks), 8 MiB is some
    // 13 000 ticks of the run's 80 000 (about 50 MiB).
    let killed_path = killed_prefix.with_extension("mcap");
    while std::fs::metadata(&killed_path).map_or(0, |m| m.len()) < 8 << 20 {
        assert!(daemon.is_running(), "the run ended before the recorder to kill had written 8 MiB");
        std::thread::sleep(Duration::from_millis(20));
    }
    killed.signal(libc::SIGKILL);
    killed.wait(Duration::from_secs(10));
    assert!(daemon.wait(Duration::from_secs(120)).success());
    let (csv_out, mcap_out) = (csv.wait_with_output(Duration::from_secs(60)), mcap.wait_with_output(Duration::from_secs(60)));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
    for out in [&csv_out, &mcap_out] {
        assert!(String::from_utf8_lossy(&out.stdout).contains("gapless"), "{}", String::from_utf8_lossy(&out.stdout));
    }
    let rows = csv_by_tick(&csv_prefix.with_extension("csv"));
    // scripts/test's virtual environment where the system python refuses pip installs.
    let venv = repo_file("tests/clients/mcap/.venv/bin/python3");
    let python = if venv.exists() { venv } else { PathBuf::from("python3") };
    let read = |path: PathBuf| -> serde_json::Value {
        let out = Command::new(&python).arg(&reader).arg(&path).output().expect("python3");
        assert!(out.status.success(), "read_mcap.py {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    // (ticks equal to the CSV's, ticks in all).
    let check_trace = |m: &serde_json::Value| -> (usize, usize) {
        let fields: Vec<&str> = m["fields"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
        let col = |name: &str| fields.iter().position(|f| *f == name).unwrap();
        let trace = m["trace"].as_array().unwrap();
        let mut matched = 0;
        for t in trace {
            let key = (t[col("run_id")].as_u64().unwrap() as u32, t[col("k")].as_u64().unwrap());
            let Some(row) = rows.get(&key) else { continue };
            matched += 1;
            for f in ["x_d_m", "y_meas_m", "u_v", "error_m", "d_hat_n"] {
                assert_eq!(t[col(f)].as_f64(), csv_number(&row[f]), "{f} at {key:?}");
            }
            assert_eq!(t[col("lateness_ns")].as_u64().unwrap().to_string(), row["lateness_ns"]);
        }
        (matched, trace.len())
    };
    // The finished file: indexed, its summary's counts are what a full read finds, every trace
    // message is the CSV's row of its tick, and it holds every tick the CSV does.
    let full = read(mcap_prefix.with_extension("mcap"));
    assert_eq!(full["complete"], true);
    assert_eq!(full["summary_counts"], full["counts"]);
    for topic in ["/status", "/rt", "/latency", "/histograms"] {
        assert!(full["counts"][topic].as_u64() > Some(10), "{topic}: {}", full["counts"]);
    }
    // Both recorders were attached before the run began and both say gapless: the same ticks.
    let (matched, all) = check_trace(&full);
    assert!(matched == rows.len() && all == rows.len() && all >= 79_000, "{matched} of the CSV's {} ticks, {all} in all", rows.len());
    // The killed file: no summary, read as a stream up to its torn end, every flushed second there.
    let cut = read(killed_prefix.with_extension("mcap"));
    assert_eq!(cut["complete"], false);
    let (matched, n) = check_trace(&cut);
    assert!(n >= 10_000 && matched == n, "every whole chunk: {n} ticks, {matched} compared");
    assert!(n < 79_000, "killed mid-run: {n} ticks");
}

/// A parameter request as another process sent it.
struct SeenRequest {
    op: u32,
    via: String,
    text: String,
}

/// A second subscriber on an instance's parameter-request service (the daemon is the first):
/// what reaches the daemon, with its `via`.
struct RequestWatch {
    _node: iceoryx2::prelude::Node<galfenol_bus::ports::Ipc>,
    subscriber: iceoryx2::port::subscriber::Subscriber<galfenol_bus::ports::Ipc, galfenol_bus::params::ParamRequest, ()>,
}

impl RequestWatch {
    fn attach(root: &Path, instance: &str) -> Self {
        let config = galfenol_bus::ports::config_with_root(root.to_str().unwrap()).unwrap();
        let node = galfenol_bus::ports::node_with("test-request-watch", &config).unwrap();
        let names = galfenol_bus::ServiceNames::new(instance).unwrap();
        let (requests, _) = galfenol_bus::params::param_services(&node, &names).unwrap();
        let subscriber = requests.subscriber_builder().create().unwrap();
        Self { _node: node, subscriber }
    }

    /// The next request that `wanted` (a watchdog of 30 s).
    fn next(&mut self, wanted: impl Fn(&SeenRequest) -> bool) -> SeenRequest {
        use galfenol_bus::params::get_text;
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        let mut others = Vec::new();
        loop {
            while let Some(r) = self.subscriber.receive().unwrap() {
                let seen = SeenRequest {
                    op: r.op,
                    via: get_text(&r.via, r.via_len).unwrap().to_owned(),
                    text: get_text(&r.text, r.len).unwrap().to_owned(),
                };
                if wanted(&seen) {
                    return seen;
                }
                others.push((seen.op, seen.text));
            }
            assert!(std::time::Instant::now() < deadline, "no such parameter request within 30 s; saw {others:?}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Publish one parameter request on `root`'s instance, saying `via` about itself.
fn publish_request(root: &Path, instance: &str, op: u32, text: &str, via: &str) {
    use galfenol_bus::params::ParamRequest;
    let config = galfenol_bus::ports::config_with_root(root.to_str().unwrap()).unwrap();
    let node = galfenol_bus::ports::node_with("test-request", &config).unwrap();
    let names = galfenol_bus::ServiceNames::new(instance).unwrap();
    let (requests, _) = galfenol_bus::params::param_services(&node, &names).unwrap();
    let publisher = requests.publisher_builder().create().unwrap();
    let mut r = ParamRequest::boxed(op, 77, text, via);
    r.client_pid = 1;
    publisher.send_copy(*r).unwrap();
    // The bridge polls: keep the publisher until its subscriber has taken the sample.
    std::thread::sleep(Duration::from_millis(500));
}

/// A Foxglove WebSocket handshake to `url` (as a browser page of `origin`, if given): the socket,
/// or the HTTP status it was refused with.
fn ws_connect(url: &str, origin: Option<&str>) -> Result<tungstenite::WebSocket<std::net::TcpStream>, u16> {
    use tungstenite::client::IntoClientRequest;
    let mut request = url.into_client_request().unwrap();
    request.headers_mut().insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    if let Some(o) = origin {
        request.headers_mut().insert("origin", o.parse().unwrap());
    }
    let authority = request.uri().authority().unwrap().as_str().to_owned();
    let stream = std::net::TcpStream::connect(authority).unwrap();
    // A watchdog, not a timing assertion.
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    match tungstenite::client(request, stream) {
        Ok((ws, _)) => Ok(ws),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(response))) => Err(response.status().as_u16()),
        Err(e) => panic!("handshake with {url}: {e}"),
    }
}

/// The next JSON message from the server that `wanted`.
fn next_json(ws: &mut tungstenite::WebSocket<std::net::TcpStream>, wanted: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
    loop {
        match ws.read().expect("the server closed the connection or sent nothing for 30 s") {
            tungstenite::Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                if wanted(&v) {
                    return v;
                }
            }
            _ => continue,
        }
    }
}

fn send_json(ws: &mut tungstenite::WebSocket<std::net::TcpStream>, v: serde_json::Value) {
    ws.send(tungstenite::Message::Text(v.to_string().into())).unwrap();
}

/// Set `name` to `value` as a Foxglove client; returns (the values answered, the error statuses
/// that came before the answer).
fn foxglove_set(
    ws: &mut tungstenite::WebSocket<std::net::TcpStream>,
    id: &str,
    name: &str,
    value: serde_json::Value,
) -> (serde_json::Value, Vec<String>) {
    let parameter = if value.is_f64() {
        serde_json::json!({"name": name, "value": value, "type": "float64"})
    } else {
        serde_json::json!({"name": name, "value": value})
    };
    send_json(ws, serde_json::json!({"op": "setParameters", "id": id, "parameters": [parameter]}));
    let errors = std::cell::RefCell::new(Vec::new());
    let answer = next_json(ws, |v| {
        if v["op"] == "status" && v["level"] == 2 {
            errors.borrow_mut().push(v["message"].as_str().unwrap_or_default().to_owned());
        }
        v["op"] == "parameterValues" && v["id"] == id
    });
    (answer["parameters"].clone(), errors.into_inner())
}

/// The daemon's live parameter text on `root`, as `galfenol params` prints it.
fn live_params(root: &Path, instance: &str) -> String {
    let out = galfenol("params", root, &["params", "--instance", instance]).wait_with_output(Duration::from_secs(30));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Run `cmd` as uid and gid 65534 (nobody), with no supplementary groups.
fn as_nobody(cmd: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt;
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            if libc::setgroups(0, std::ptr::null()) != 0 || libc::setgid(65534) != 0 || libc::setuid(65534) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

#[test]
fn foxglove_admits_only_the_token_holder_and_tunes_only_live_keys_only_when_allowed() {
    use std::os::unix::fs::PermissionsExt;
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("fox-access");
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("host");
    std::fs::create_dir_all(&root).unwrap();
    // Every directory on the way may be searched by anyone: only the files' own modes protect them.
    for d in [dir.path(), root.as_path()] {
        std::fs::set_permissions(d, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let cfg = config(dir.path(), 30);
    let (sim, daemon) = stage(&root, &cfg, &instance, &["--mode", "lockstep", "--no-rt", "--forever"]);
    let mut tuning = galfenol(
        "foxglove (tuning)",
        &root,
        &["foxglove", "--instance", &instance, "--listen", "127.0.0.1:0", "--allow-tuning", "--allow-origin", "https://app.foxglove.dev"],
    );
    let (line, _) = first_line(&mut tuning);
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).unwrap_or_else(|| panic!("{line}")).to_owned();
    let (bare, token) = url.split_once("?token=").unwrap_or_else(|| panic!("no token in the URL: {line}"));
    assert_eq!(token.len(), 64, "{line}");
    let token_file = PathBuf::from(line.split("token in ").nth(1).and_then(|t| t.split(')').next()).unwrap_or_else(|| panic!("{line}")));
    assert_eq!(std::fs::read_to_string(&token_file).unwrap().trim(), token);
    assert_eq!(std::fs::metadata(&token_file).unwrap().permissions().mode() & 0o777, 0o600);
    // The daemon answers (lockstep, runs again and again).
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let before = loop {
        let out = galfenol("params", &root, &["params", "--instance", &instance]).wait_with_output(Duration::from_secs(30));
        if out.status.success() {
            break String::from_utf8_lossy(&out.stdout).into_owned();
        }
        assert!(std::time::Instant::now() < deadline, "the daemon did not answer within 60 s");
        std::thread::sleep(Duration::from_millis(200));
    };

    // Refused at the handshake: no token, a wrong one, a page of a foreign Origin even with the
    // token; a listed Origin with the token is let in.
    assert_eq!(ws_connect(bare, None).err(), Some(401));
    assert_eq!(ws_connect(&format!("{bare}?token={}", "0".repeat(64)), None).err(), Some(401));
    assert_eq!(ws_connect(&url, Some("https://evil.example")).err(), Some(403));
    assert_eq!(ws_connect(&url, Some("https://app.foxglove.dev.evil.example")).err(), Some(403));
    drop(ws_connect(&url, Some("https://app.foxglove.dev")).expect("a listed Origin with the token"));

    // Another uid: cannot reach the instance's bus, cannot read the token.
    let set = Proc::spawn(
        "set as nobody",
        as_nobody(Command::new(bin("galfenol")).env(IPC_ROOT_ENV, &root))
            .args(["set", "--instance", &instance, "--wait-s", "5", "controller.kind=pid"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(30));
    assert!(!set.status.success(), "uid 65534 tuned the daemon: {}", String::from_utf8_lossy(&set.stdout));
    let read = Proc::spawn(
        "read the token as nobody",
        as_nobody(Command::new("cat").arg(&token_file)).stdout(Stdio::piped()).stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(30));
    assert!(!read.status.success() && read.stdout.is_empty(), "uid 65534 read the token");
    assert!(String::from_utf8_lossy(&read.stderr).contains("Permission denied"), "{}", String::from_utf8_lossy(&read.stderr));
    assert_eq!(live_params(&root, &instance), before, "a refused client changed something");

    // With the token: the Parameters capability, live keys only, a live key set and attributed
    // to this connection, a key that is not live refused in the daemon's words.
    let mut ws = ws_connect(&url, None).expect("the token lets a program in");
    let info = next_json(&mut ws, |v| v["op"] == "serverInfo");
    assert_eq!(info["capabilities"], serde_json::json!(["parameters"]), "{info}");
    send_json(&mut ws, serde_json::json!({"op": "getParameters", "id": "all", "parameterNames": []}));
    let all = next_json(&mut ws, |v| v["op"] == "parameterValues" && v["id"] == "all");
    let names: Vec<&str> = all["parameters"].as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"controller.dob.bandwidth_hz"), "{names:?}");
    assert!(names.iter().all(|n| galfenol_settings::live::not_live(n).is_none()), "a key that is not live is offered: {names:?}");
    assert!(!names.contains(&"controller.sample_rate_hz"));
    let (values, errors) = foxglove_set(&mut ws, "live", "controller.dob.bandwidth_hz", serde_json::json!(450.0));
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(values[0]["value"], serde_json::json!(450.0), "{values}");
    let local = ws.get_ref().local_addr().unwrap();
    let after_set = live_params(&root, &instance);
    assert_ne!(after_set, before);
    // The daemon's record of the change: the Foxglove server's process as the daemon identified
    // it, for this connection's peer address.
    let generation = after_set.lines().find(|l| l.starts_with("# generation 1 ")).unwrap_or_else(|| panic!("{after_set}"));
    // (The view runs in galfenol-remote, which `galfenol foxglove` execs.)
    assert!(generation.contains(&format!("(galfenol-remote) for foxglove {local}")), "{generation}");
    assert!(generation.contains("controller.dob.bandwidth_hz: 600.0 → 450"), "{generation}");
    let (values, errors) = foxglove_set(&mut ws, "not-live", "controller.sample_rate_hz", serde_json::json!(5000));
    assert!(errors.iter().any(|e| e.contains("controller.sample_rate_hz: not live: restart needed")), "{errors:?}");
    assert!(values.as_array().unwrap().is_empty(), "a key that is not live has no value here: {values}");
    assert_eq!(live_params(&root, &instance), after_set, "a refused set changed something");
    drop(ws);

    // Without --allow-tuning: no Parameters capability, and a set is refused.
    let mut read_only = galfenol("foxglove (read-only)", &root, &["foxglove", "--instance", &instance, "--listen", "127.0.0.1:0"]);
    let (line, _) = first_line(&mut read_only);
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).unwrap_or_else(|| panic!("{line}")).to_owned();
    let mut ws = ws_connect(&url, None).unwrap();
    let info = next_json(&mut ws, |v| v["op"] == "serverInfo");
    assert_eq!(info["capabilities"], serde_json::json!([]), "{info}");
    send_json(&mut ws, serde_json::json!({"op": "setParameters", "id": "x", "parameters": [{"name": "controller.kind", "value": "pid"}]}));
    let refused = next_json(&mut ws, |v| v["op"] == "status");
    assert!(refused["message"].as_str().unwrap().contains("--allow-tuning"), "{refused}");
    drop(ws);
    assert_eq!(live_params(&root, &instance), after_set, "a set without --allow-tuning changed something");

    for p in [&tuning, &read_only] {
        p.signal(libc::SIGINT);
    }
    let (t, r) = (tuning.wait_with_output(Duration::from_secs(20)), read_only.wait_with_output(Duration::from_secs(20)));
    let log = String::from_utf8_lossy(&t.stderr);
    assert!(t.status.success() && r.status.success(), "{log}");
    // Each refusal is logged with its reason; 4 refused in all.
    assert!(log.contains("wrong token") && log.contains("no token") && log.contains("https://evil.example"), "{log}");
    assert!(log.contains("4 connection(s) refused"), "{log}");
    assert!(!token_file.exists(), "the token file outlived the server");
    daemon.signal(libc::SIGINT);
    daemon.wait(Duration::from_secs(30));
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
}

#[test]
fn foxglove_refuses_set_ups_that_would_expose_tuning_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    for (args, expect) in [
        (vec!["foxglove", "--listen", "0.0.0.0:0", "--allow-tuning"], "--allow-tuning:"),
        (vec!["foxglove", "--listen", "192.0.2.1:8765", "--allow-tuning"], "--allow-tuning:"),
        (vec!["foxglove", "--listen", "0.0.0.0:0", "--no-token"], "--no-token:"),
        (vec!["foxglove", "--listen", "127.0.0.1:0", "--allow-origin", "evil.example"], "--allow-origin"),
        (
            vec!["foxglove", "--listen", "127.0.0.1:0", "--tls-cert", "/nonexistent/c.pem", "--tls-key", "/nonexistent/k.pem"],
            "--tls-cert /nonexistent/c.pem",
        ),
    ] {
        let out = galfenol("foxglove", dir.path(), &args).wait_with_output(Duration::from_secs(20));
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {text}");
        assert!(text.contains(expect), "{args:?}: {text}");
        assert!(out.stdout.is_empty(), "{args:?} started: {}", String::from_utf8_lossy(&out.stdout));
    }
}

#[test]
fn foxglove_serves_wss_with_a_certificate_and_still_asks_the_token() {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    let (ca, ca_key) = (dir.path().join("ca.pem"), dir.path().join("ca-key.pem"));
    let openssl = |args: &[&str]| {
        let made = Command::new("openssl").current_dir(dir.path()).args(args).output().expect("openssl (scripts/test installs it)");
        assert!(made.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&made.stderr));
    };
    // A test CA, and the server's certificate signed by it (an end entity: CA:FALSE, the
    // loopback address as its name), as a lab's own CA would issue one.
    let ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];
    openssl(
        &[&["req", "-x509"][..], &ec, &["-days", "2", "-subj", "/CN=galfenol-test-ca", "-keyout", "ca-key.pem", "-out", "ca.pem"]].concat(),
    );
    openssl(&[&["req"][..], &ec, &["-subj", "/CN=galfenol-test", "-keyout", "key.pem", "-out", "server.csr"]].concat());
    std::fs::write(
        dir.path().join("ext.cnf"),
        "basicConstraints=critical,CA:FALSE\nsubjectAltName=IP:127.0.0.1\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n",
    )
    .unwrap();
    openssl(&[
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca-key.pem",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
        "-out",
        "cert.pem",
    ]);
    assert!(ca_key.exists() && key.exists());
    let root = dir.path().join("host");
    std::fs::create_dir_all(&root).unwrap();
    let instance = unique_instance("fox-tls");
    let mut server = galfenol(
        "foxglove (TLS)",
        &root,
        &[
            "foxglove",
            "--instance",
            &instance,
            "--listen",
            "127.0.0.1:0",
            "--allow-tuning",
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
        ]
        .into_iter()
        .chain([key.to_str().unwrap()])
        .collect::<Vec<_>>(),
    );
    let (line, _) = first_line(&mut server);
    let url = line.split_whitespace().find(|w| w.starts_with("wss://")).unwrap_or_else(|| panic!("{line}")).to_owned();
    let (bare, _) = url.split_once("?token=").unwrap();
    // A client that trusts the test CA alone.
    let mut roots = rustls::RootCertStore::empty();
    roots.add(rustls::pki_types::CertificateDer::from_pem_file(&ca).unwrap()).unwrap();
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = Arc::new(
        rustls::ClientConfig::builder_with_provider(Arc::new(provider))
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth(),
    );
    let connect = |url: &str| -> Result<(), u16> {
        use tungstenite::client::IntoClientRequest;
        let mut request = url.into_client_request().unwrap();
        request.headers_mut().insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
        let tcp = std::net::TcpStream::connect(request.uri().authority().unwrap().as_str()).unwrap();
        tcp.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let name = rustls::pki_types::ServerName::try_from("127.0.0.1").unwrap();
        let tls = rustls::StreamOwned::new(rustls::ClientConnection::new(Arc::clone(&config), name).unwrap(), tcp);
        match tungstenite::client(request, tls) {
            Ok((mut ws, _)) => {
                let first = ws.read().unwrap();
                assert!(first.to_text().unwrap().contains("serverInfo"), "{first:?}");
                Ok(())
            }
            Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => Err(r.status().as_u16()),
            Err(e) => panic!("{url}: {e}"),
        }
    };
    assert_eq!(connect(&url), Ok(()));
    assert_eq!(connect(bare), Err(401));
    // Plain WebSocket to the TLS port gets nothing.
    let plain = bare.replacen("wss://", "ws://", 1);
    let tcp = std::net::TcpStream::connect(plain.trim_start_matches("ws://").trim_end_matches('/')).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    use tungstenite::client::IntoClientRequest;
    assert!(tungstenite::client(plain.as_str().into_client_request().unwrap(), tcp).is_err());
    server.signal(libc::SIGINT);
    let out = server.wait_with_output(Duration::from_secs(20));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}
