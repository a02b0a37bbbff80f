//! The systemd units verify clean and score at most 2.0 in `systemd-analyze security`, and both
//! processes speak sd_notify as a service must: the daemon READY=1, WATCHDOG=1 at half the
//! watchdog period only while the loop ticks, STOPPING=1 after the safe state; the simulator
//! READY=1 once it serves, WATCHDOG=1 only while its I/O loop makes passes, STOPPING=1 when it
//! stops. A fake NOTIFY_SOCKET listener stands in for systemd here; tests/tests/systemd_real.rs
//! runs the units under a real one.

use galfenol_bus::ports::{IoServices, node};
use galfenol_bus::{ActuationFlags, ServiceNames};
use galfenol_tests::{Proc, bin, config_variant_text, repo_file, services_of, start_plant_sim, unique_instance};
use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `systemd-analyze verify` on a unit with ExecStart pointing at the built binaries; its output.
fn verify(unit: &str, edit: impl Fn(String) -> String) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let release = bin("galfenold").parent().unwrap().to_path_buf();
    let text = std::fs::read_to_string(repo_file(&format!("config/systemd/{unit}")))
        .unwrap()
        .replace("/usr/local/bin/", &format!("{}/", release.display()));
    std::fs::write(dir.path().join(unit), edit(text)).unwrap();
    std::fs::create_dir_all("/tmp/iceoryx2").unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(unit)
        .current_dir(dir.path())
        .output()
        .expect("systemd-analyze (Debian package systemd; scripts/test installs it)");
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn units_verify_without_any_output() {
    for unit in ["galfenold.service", "galfenol-plant-sim.service"] {
        let (ok, output) = verify(unit, |t| t);
        assert!(ok && output.trim().is_empty(), "{unit}: systemd-analyze verify said:\n{output}");
    }
}

#[test]
fn a_wrong_value_is_caught_by_the_output_check() {
    // systemd-analyze exits 0 on wrong values (warnings only): the output is what counts.
    let (_, output) = verify("galfenold.service", |t| t.replace("CPUSchedulingPolicy=fifo", "CPUSchedulingPolicy=fifoo"));
    assert!(!output.trim().is_empty(), "a wrong CPUSchedulingPolicy must be reported");
}

/// `systemd-analyze security --offline=true` on a unit as shipped: its overall exposure.
fn exposure(unit: &str) -> (f64, String) {
    let dir = tempfile::tempdir().unwrap();
    let release = bin("galfenold").parent().unwrap().to_path_buf();
    let text = std::fs::read_to_string(repo_file(&format!("config/systemd/{unit}")))
        .unwrap()
        .replace("/usr/local/bin/", &format!("{}/", release.display()));
    std::fs::write(dir.path().join(unit), text).unwrap();
    let out = Command::new("systemd-analyze")
        .args(["security", "--offline=true", "--no-pager"])
        .arg(dir.path().join(unit))
        .output()
        .expect("systemd-analyze (Debian package systemd; scripts/test installs it)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // "→ Overall exposure level for galfenold.service: 1.1 OK 🙂"
    let score = text
        .lines()
        .find_map(|l| l.split_once(&format!("Overall exposure level for {unit}: "))?.1.split_whitespace().next()?.parse::<f64>().ok())
        .unwrap_or_else(|| panic!("{unit}: no overall exposure level in:\n{text}"));
    (score, text)
}

#[test]
fn both_units_score_at_most_2_in_systemd_analyze_security() {
    for unit in ["galfenold.service", "galfenol-plant-sim.service"] {
        let (score, text) = exposure(unit);
        println!("{unit}: exposure {score}");
        assert!(score <= 2.0, "{unit}: exposure {score} > 2.0:\n{text}");
    }
}

fn messages(socket: &UnixDatagram, until: Instant, mut on: impl FnMut(&str, Instant) -> bool) {
    let mut buf = [0u8; 4096];
    while Instant::now() < until {
        if let Ok(n) = socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            if on(&text, Instant::now()) {
                return;
            }
        }
    }
}

#[test]
fn notify_ready_watchdog_and_stopping_after_the_safe_state() {
    let _serial = galfenol_tests::realtime_lock();
    let instance = unique_instance("notify");
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, config_variant_text("config/default.toml", &[("sample_timeout_ms = 2000", "sample_timeout_ms = 60000")])).unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket.set_read_timeout(Some(Duration::from_millis(20))).unwrap();

    let sim = start_plant_sim(&cfg, &instance, &["--no-rt"]);
    // A tap on the actuation service, on its own thread: the last actuation it saw and when.
    // (With --forever a SIGTERM may land between passes, so the last END_OF_RUN can be a
    // completed pass's; what matters is that the safe state is the last thing out.)
    let (tap_ready_tx, tap_ready_rx) = std::sync::mpsc::channel();
    let tap_done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let tap_instance = instance.clone();
    let tap_stop = std::sync::Arc::clone(&tap_done);
    let tap = std::thread::spawn(move || {
        let names = ServiceNames::new(&tap_instance).unwrap();
        let tap_node = node("test-tap").unwrap();
        let io = IoServices::open(&tap_node, &names).unwrap();
        let sub = io.actuation.subscriber_builder().create().unwrap();
        tap_ready_tx.send(()).unwrap();
        let mut last = None;
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline && !tap_stop.load(std::sync::atomic::Ordering::Relaxed) {
            while let Some(a) = sub.receive().unwrap() {
                last = Some((*a, Instant::now()));
            }
            std::thread::yield_now();
        }
        while let Some(a) = sub.receive().unwrap() {
            last = Some((*a, Instant::now()));
        }
        last
    });
    tap_ready_rx.recv().unwrap();

    let daemon = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args([
                "--config",
                cfg.to_str().unwrap(),
                "--instance",
                &instance,
                "--mode",
                "lockstep",
                "--no-rt",
                "--forever",
                "--scenario",
                "100hz",
            ])
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "200000")
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let mut ready = false;
    messages(&socket, Instant::now() + Duration::from_secs(20), |m, _| {
        ready = m.contains("READY=1");
        ready
    });
    assert!(ready, "READY=1 once set-up and the bus are up");

    // Running: pings at half of 200 ms.
    let mut pings = 0;
    messages(&socket, Instant::now() + Duration::from_secs(1), |m, _| {
        pings += m.matches("WATCHDOG=1").count();
        false
    });
    assert!((5..=15).contains(&pings), "{pings} watchdog pings in 1 s at a 100 ms cadence");

    // Stall the loop (lockstep waits for the stopped simulator): pings must stop.
    sim.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    while socket.recv(&mut [0u8; 256]).is_ok() {}
    let mut stalled_pings = 0;
    messages(&socket, Instant::now() + Duration::from_secs(1), |m, _| {
        stalled_pings += m.matches("WATCHDOG=1").count();
        false
    });
    assert_eq!(stalled_pings, 0, "no watchdog ping while the loop does not tick");

    // Resume, then stop: the safe state (END_OF_RUN, SAFE_STATE, 0 V) before STOPPING=1.
    sim.signal(libc::SIGCONT);
    let mut resumed = 0;
    messages(&socket, Instant::now() + Duration::from_secs(1), |m, _| {
        resumed += m.matches("WATCHDOG=1").count();
        false
    });
    assert!(resumed > 0, "pings resume with the loop");
    daemon.signal(libc::SIGTERM);
    let mut stopping_at = None;
    messages(&socket, Instant::now() + Duration::from_secs(20), |m, at| {
        if m.contains("STOPPING=1") {
            stopping_at = Some(at);
        }
        stopping_at.is_some()
    });
    let stopping_at = stopping_at.expect("STOPPING=1 on SIGTERM");
    assert!(daemon.wait(Duration::from_secs(20)).success());
    tap_done.store(true, std::sync::atomic::Ordering::Relaxed);
    let (last, safe_at) = tap.join().unwrap().expect("the tap saw actuations");
    assert!(
        last.has(ActuationFlags::END_OF_RUN) && last.has(ActuationFlags::SAFE_STATE) && last.command_v == 0.0,
        "the last actuation on SIGTERM is the safe state (END_OF_RUN, 0 V): {last:?}"
    );
    assert!(safe_at <= stopping_at, "the safe state must go out before STOPPING=1");
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
}

#[test]
fn the_simulator_is_ready_once_it_serves_and_pings_only_while_its_loop_runs() {
    let instance = unique_instance("sim-notify");
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
    let sim = Proc::spawn(
        "galfenol-plant-sim",
        Command::new(bin("galfenol-plant-sim"))
            .args(["--config", repo_file("config/default.toml").to_str().unwrap(), "--instance", &instance, "--no-rt"])
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "200000")
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let mut ready = None;
    messages(&socket, Instant::now() + Duration::from_secs(20), |m, _| {
        if m.contains("READY=1") {
            ready = Some(m.to_owned());
        }
        ready.is_some()
    });
    let ready = ready.expect("READY=1 once the simulator serves");
    assert!(ready.contains("STATUS=serving; output: "), "READY comes with what the output does: {ready}");
    assert!(!services_of(&instance).is_empty(), "READY only once its ports exist");

    // Serving (between runs its loop makes a pass every few ms): pings.
    let mut pings = 0;
    messages(&socket, Instant::now() + Duration::from_secs(1), |m, _| {
        pings += m.matches("WATCHDOG=1").count();
        false
    });
    assert!(pings >= 3, "{pings} watchdog pings in 1 s while the loop serves");

    // A stopped loop (the whole process, as a wedged device call would stop the serving thread
    // alone): no ping.
    sim.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    while socket.recv(&mut [0u8; 256]).is_ok() {}
    let mut stalled = 0;
    messages(&socket, Instant::now() + Duration::from_secs(1), |m, _| {
        stalled += m.matches("WATCHDOG=1").count();
        false
    });
    assert_eq!(stalled, 0, "no watchdog ping while the loop is stopped");
    sim.signal(libc::SIGCONT);
    let mut resumed = 0;
    messages(&socket, Instant::now() + Duration::from_secs(5), |m, _| {
        resumed += m.matches("WATCHDOG=1").count();
        resumed > 0
    });
    assert!(resumed > 0, "pings resume with the loop");

    sim.signal(libc::SIGTERM);
    let mut stopping = false;
    messages(&socket, Instant::now() + Duration::from_secs(20), |m, _| {
        stopping = m.contains("STOPPING=1");
        stopping
    });
    assert!(stopping, "STOPPING=1 when it stops serving");
    assert!(sim.wait(Duration::from_secs(20)).success());
}
