//! The real-time benchmarks of issue 3, one binary, all baselines measured in the same run:
//!
//! 1. lockstep over IPC (daemon + plant simulator, event wake-ups, their configured placement):
//!    mean tick time against a raw iceoryx2 ping-pong with the same messages, services, wait
//!    mechanism, CPU and priorities, plus the in-process cost of one tick (controller + twin);
//!    target: lockstep ≤ 1.25 × (round trip + in-process tick);
//! 2. the daemon's wake lateness in real time against cyclictest at the same period (100 µs),
//!    priority (80) and CPU (1), alternating in rounds, medians compared; target: p50, p99, p99.9
//!    each ≤ 1.1 × cyclictest's, and late samples ≤ 0.5 %, with overruns, skipped releases and the
//!    tracking error beside them. For three placements of the wall-clock simulator (at the
//!    daemon's priority on its CPU; below it on its CPU; below it on the other CPU);
//! 3. end-to-end tick (release → actuation sent) p99 against wake-lateness p99 + 5 µs, and the
//!    share of late (stale) sensor samples; target ≤ 0.1 %.
//!
//! 4. p99 wake lateness with 0 and with 4 attached monitors (`galfenol monitor --plain`),
//!    alternating runs; target: < 5 % change.
//! 5. live tuning: request → applied latency of one `set` per 10 ms, and the p99 wake lateness
//!    with it against without, alternated (the difference against the runs' own spread).
//! 6. riding through a stall (DESIGN §13): runs with the look-ahead on and off, alternated; for
//!    each, the median true max error of the runs that had skipped releases (the host's own
//!    stalls) against the runs that had none.
//!
//! Run: `cargo bench -p galfenol-tests --bench realtime` (as root, or with CAP_SYS_NICE and
//! CAP_IPC_LOCK; cyclictest from Debian's rt-tests); `-- lookahead` runs section 6 alone. Prints
//! figures; asserts nothing.

use galfenol_bus::ports::{IoServices, node};
use galfenol_bus::{Actuation, ActuationFlags, SensorSample, ServiceNames};
use galfenol_rt::clock::monotonic_ns;
use galfenol_rt::cyclictest::within_range_ns;
use galfenol_tests::{Proc, bin, config_variant_text, csv_rows, repo_file, start_daemon, start_plant_sim_logging_to, unique_instance};
use hdrhistogram::Histogram;
use std::process::{Command, Stdio};
use std::time::Duration;

const PING_PONGS: u64 = 30_000;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("pong") {
        pong(&args[2]);
        return;
    }
    let config = galfenol_settings::load(&repo_file("config/default.toml")).expect("config");
    if args.iter().any(|a| a == "lookahead") {
        let dir = tempfile::tempdir().unwrap();
        lookahead_rounds(dir.path(), 16);
        return;
    }
    println!(
        "galfenol real-time benchmarks (placement from config/default.toml: daemon CPU {} FIFO {}, plant simulator CPU {} FIFO {}, wait \"{}\")\n",
        config.daemon.cpu,
        config.daemon.priority,
        config.plant_sim.cpu,
        config.plant_sim.priority,
        config.plant_sim.wait.name()
    );

    // 1. Alternated rounds (the VM's noise drifts), each: the in-process tick pinned to the
    // loop's CPU at its priority and warmed up, the raw ping-pong, the lockstep run; medians.
    let scenario = config.scenario("1hz").unwrap().clone();
    let law = galfenol_control::ControlLawParams { kind: galfenol_control::ControllerKind::HobDob, ..config.controller };
    let dir = tempfile::tempdir().unwrap();
    let cfg = repo_file("config/default.toml");
    let (mut in_process, mut round_trips, mut locksteps) = (Vec::new(), Vec::new(), Vec::new());
    let mut rtt_last = None;
    let mut setup_failures: Vec<String> = Vec::new();
    for _ in 0..3 {
        let (cpu, priority) = (config.daemon.cpu, config.daemon.priority);
        let scenario = scenario.clone();
        let (tick_ns, failures) = std::thread::spawn(move || {
            let failures: Vec<String> = [galfenol_rt::setup::pin_current_thread(cpu), galfenol_rt::setup::set_fifo(priority)]
                .into_iter()
                .filter_map(|r| r.err().map(|e| e.to_string()))
                .collect();
            // Warm: one run first, then the measured one.
            let _ = galfenol_experiment::run_lockstep(law, &scenario, scenario.twin.clone(), |_| {}).unwrap();
            let t0 = monotonic_ns();
            let trace = galfenol_experiment::run_lockstep(law, &scenario, scenario.twin.clone(), |_| {}).unwrap();
            ((monotonic_ns() - t0) as f64 / trace.len() as f64, failures)
        })
        .join()
        .unwrap();
        setup_failures.extend(failures);
        in_process.push(tick_ns);
        let (rtt_mean_ns, rtt, failures) = ping_pong(&config);
        setup_failures.extend(failures);
        round_trips.push(rtt_mean_ns);
        rtt_last = Some(rtt);
        let instance = unique_instance("bench-lockstep");
        let sim = start_plant_sim_logging_to(&cfg, &instance, &[], Stdio::null());
        let stdout = run_daemon(&cfg, &instance, &["--mode", "lockstep", "--scenario", "1hz"], dir.path());
        stop(sim);
        if stdout.contains("DEGRADED") {
            setup_failures.push(format!("galfenold: {}", stdout.lines().next().unwrap_or_default()));
        }
        // runs.csv is appended across restarts: this run's row is the last.
        let runs = csv_rows(&dir.path().join("runs.csv"));
        let n = |k: &str| runs.last().unwrap()[k].parse::<f64>().unwrap();
        locksteps.push(n("elapsed_ns") / n("ticks"));
    }
    let (in_process_ns, rtt_mean_ns, lockstep_ns) = (median(&in_process), median(&round_trips), median(&locksteps));
    let rtt = rtt_last.expect("three rounds");
    let budget = rtt_mean_ns + in_process_ns;
    println!("1. lockstep tick over IPC (lab 1hz, hobdob, 30 000 ticks), medians of 3 alternated rounds");
    println!("   in-process tick (controller + twin)     {:>8.2} µs (pinned, FIFO, warm)", in_process_ns / 1e3);
    println!(
        "   raw iceoryx2 ping-pong round trip       {:>8.2} µs mean (last round: p50 {:.2} µs, p99 {:.2} µs)",
        rtt_mean_ns / 1e3,
        rtt.value_at_quantile(0.5) as f64 / 1e3,
        rtt.value_at_quantile(0.99) as f64 / 1e3
    );
    println!("   lockstep tick (daemon + simulator)      {:>8.2} µs mean = {:.0} ticks/s", lockstep_ns / 1e3, 1e9 / lockstep_ns);
    println!(
        "   ratio lockstep / (round trip + tick)    {:>8.3}   (target ≤ 1.25: {})\n",
        lockstep_ns / budget,
        judged(&setup_failures, lockstep_ns / budget <= 1.25)
    );

    // 2 + 3. Real time against cyclictest, same period, priority and CPU, alternating in rounds
    // (the VM's noise drifts over tens of seconds; alternating keeps it out of the ratios), for
    // the configured layout and the two earlier same-core ones.
    let seconds = 5;
    let rounds = 5;
    let duration =
        ("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", format!("duration_s = {seconds}.0\nerror_window_s = [1.0, {seconds}.0]"));
    // The wall-clock simulator samples on the release grid (plant_sim.adc_offset_us before each
    // release) wherever it runs; the layouts differ in where and at what priority.
    let place = |cpu: &str, priority: &str| format!("[plant_sim]\ncpu = {cpu}\npriority = {priority}");
    let (equal, below_same, below_other) = (place("1", "80"), place("1", "70"), place("0", "70"));
    let configured = place(&config.plant_sim.cpu.to_string(), &config.plant_sim.priority.to_string());
    let layouts: [(&str, Vec<(&str, &str)>); 3] = [
        (
            "simulator clocked at the daemon's priority (FIFO 80) on its CPU 1",
            vec![(duration.0, duration.1.as_str()), (configured.as_str(), equal.as_str())],
        ),
        (
            "simulator clocked at FIFO 70 on the daemon's CPU 1",
            vec![(duration.0, duration.1.as_str()), (configured.as_str(), below_same.as_str())],
        ),
        (
            "simulator clocked at FIFO 70 on the other CPU 0",
            vec![(duration.0, duration.1.as_str()), (configured.as_str(), below_other.as_str())],
        ),
    ];
    let configs: Vec<std::path::PathBuf> = layouts
        .iter()
        .enumerate()
        .map(|(i, (_, replacements))| {
            let path = dir.path().join(format!("layout-{i}.toml"));
            std::fs::write(&path, config_variant_text("config/default.toml", replacements)).unwrap();
            path
        })
        .collect();
    let (priority, cpu) = (config.daemon.priority, config.daemon.cpu);
    println!(
        "2. wake lateness at 10 kHz, FIFO {priority} on CPU {cpu}: {rounds} rounds; each round runs galfenold (lab 1hz) for {seconds} s in each layout below, each run followed by {seconds} s of cyclictest (µs)"
    );
    let mut all: Vec<Vec<Round>> = layouts.iter().map(|_| Vec::new()).collect();
    for _ in 0..rounds {
        for (l, cfg) in configs.iter().enumerate() {
            all[l].push(rt_round(cfg, dir.path(), priority, cpu, seconds));
        }
    }
    for (l, (label, _)) in layouts.iter().enumerate() {
        println!("\n   {label}");
        println!(
            "   {:<9} {:>7} {:>7} {:>7} {:>8} | {:>7} {:>7} {:>8} {:>8} | {:>8} {:>7} | {:>8} {:>7} | {:>8} {:>8}",
            "round",
            "p50",
            "p99",
            "p99.9",
            "max",
            "ct p50",
            "ct p99",
            "ct p99.9",
            "ct max",
            "e2e p99",
            "stale",
            "overruns",
            "skipped",
            "err µm",
            "true µm"
        );
        let row = |label: &str, ours: &[f64], ct: &[f64], e2e: f64, stale: f64, overruns: f64, skipped: f64, errors: [f64; 2]| {
            println!(
                "   {:<9} {:>7.1} {:>7.1} {:>7.1} {:>8.1} | {:>7.1} {:>7.1} {:>8.1} {:>8.1} | {:>8.1} {:>6.3}% | {:>8.0} {:>7.0} | {:>8.5} {:>8.5}",
                label,
                ours[0],
                ours[1],
                ours[2],
                ours[3],
                ct[0],
                ct[1],
                ct[2],
                ct[3],
                e2e,
                100.0 * stale,
                overruns,
                skipped,
                errors[0],
                errors[1]
            )
        };
        let rs = &all[l];
        for (i, r) in rs.iter().enumerate() {
            row(
                &(i + 1).to_string(),
                &r.ours,
                &r.ct.unwrap_or([f64::NAN; 5]),
                r.e2e_p99,
                r.stale / r.ticks,
                r.overruns,
                r.skipped,
                r.errors_um,
            );
        }
        let med = |f: &dyn Fn(&Round) -> f64| median(&rs.iter().map(f).collect::<Vec<_>>());
        let ours: Vec<f64> = (0..4).map(|i| med(&|r: &Round| r.ours[i])).collect();
        let ct: Vec<f64> = (0..5).map(|i| med(&|r: &Round| r.ct.map_or(f64::NAN, |c| c[i]))).collect();
        let e2e = med(&|r: &Round| r.e2e_p99);
        let stale = rs.iter().map(|r| r.stale).sum::<f64>() / rs.iter().map(|r| r.ticks).sum::<f64>();
        let errors = [med(&|r: &Round| r.errors_um[0]), med(&|r: &Round| r.errors_um[1])];
        row("median", &ours, &ct, e2e, stale, med(&|r: &Round| r.overruns), med(&|r: &Round| r.skipped), errors);
        let ratios: Vec<f64> = (0..3).map(|i| ours[i] / ct[i]).collect();
        println!(
            "   ratio of medians p50 {:.2}, p99 {:.2}, p99.9 {:.2} (target each ≤ 1.1: {}); late samples {:.3} % (target ≤ 0.5 %: {})",
            ratios[0],
            ratios[1],
            ratios[2],
            judged(&rs.iter().filter_map(|r| r.setup_failure.clone()).collect::<Vec<_>>(), ratios.iter().all(|r| *r <= 1.1)),
            100.0 * stale,
            verdict(stale <= 0.005)
        );
        println!(
            "3. end-to-end (release → actuation sent) p99 {e2e:.1} µs vs wake p99 + 5 µs = {:.1} µs: {}",
            ours[1] + 5.0,
            verdict(e2e <= ours[1] + 5.0)
        );
        println!(
            "   late sensor samples {:.3} % (target ≤ 0.1 %: {}); baseline: {:.3} % of cyclictest's cycles woke > 80 µs late (a stall that long makes any I/O process miss the period)",
            100.0 * stale,
            verdict(stale <= 0.001),
            100.0 * ct[4]
        );
    }

    // 4. Monitors attached: alternate 0 and 4 monitors, three runs each, 5 s per run, and compare
    // the medians of p99 (one pair of runs differs by more than 5 % on this VM by itself).
    let text = config_variant_text(
        "config/default.toml",
        &[("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", "duration_s = 5.0\nerror_window_s = [1.0, 5.0]")],
    );
    let five = dir.path().join("five.toml");
    std::fs::write(&five, text).unwrap();
    let mut p99: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    // Clients run where the layout puts them: on the helper CPU, not beside the loop.
    let helper = config.daemon.helper_cpus[0];
    for round in 0..6 {
        let monitors = if round % 2 == 0 { 0 } else { 4 };
        let instance = unique_instance("bench-monitors");
        let sim = start_plant_sim_logging_to(&five, &instance, &[], Stdio::null());
        let daemon = start_daemon(&five, &instance, &["--scenario", "1hz", "--trace-dir", dir.path().to_str().unwrap()]);
        std::thread::sleep(Duration::from_millis(300));
        let clients: Vec<Proc> = (0..monitors)
            .map(|_| {
                Proc::spawn(
                    "monitor",
                    Command::new("taskset")
                        .arg("-c")
                        .arg(helper.to_string())
                        .arg(bin("galfenol"))
                        .args(["monitor", "--plain", "--instance", &instance, "--lines", "10"])
                        .stdout(Stdio::null())
                        .stderr(Stdio::null()),
                )
            })
            .collect();
        assert!(daemon.wait(Duration::from_secs(300)).success());
        drop(clients);
        stop(sim);
        let runs = csv_rows(&dir.path().join("runs.csv"));
        p99[usize::from(monitors > 0)].push(runs.last().unwrap()["lateness_p99_ns"].parse::<f64>().unwrap() / 1e3);
    }
    let (without, with) = (median(&p99[0]), median(&p99[1]));
    let change = (with / without - 1.0) * 100.0;
    println!("\n4. p99 wake lateness, 3 × 5 s each, alternating: no monitor {:?} µs, 4 monitors {:?} µs", p99[0], p99[1]);
    println!("   medians {without:.1} µs vs {with:.1} µs: {change:+.1} % (target < 5 %: {})", verdict(change.abs() < 5.0));

    // 5. Live tuning: one `set` every 10 ms (f_b 600 ↔ 450 Hz) against none, alternated, three
    // 5 s runs each: request → reply latency (the reply comes once the loop took the law), and the
    // p99 wake lateness of both against the spread of the runs without tuning.
    let mut p99: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut latency = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    let mut applied = 0u64;
    for round in 0..6 {
        let tuning = round % 2 == 1;
        let instance = unique_instance("bench-tuning");
        let sim = start_plant_sim_logging_to(&five, &instance, &[], Stdio::null());
        let daemon = start_daemon(&five, &instance, &["--scenario", "1hz", "--trace-dir", dir.path().to_str().unwrap()]);
        std::thread::sleep(Duration::from_millis(300));
        if tuning {
            let mut client = galfenol_tests::TuneClient::attach(&instance, 1);
            let start = std::time::Instant::now();
            let mut k = 0u64;
            // Sets for 4 s of the 5 s run, one per 10 ms.
            while start.elapsed() < Duration::from_secs(4) {
                let value = if k.is_multiple_of(2) { 450.0 } else { 600.0 };
                let (status, _, tick, took) = client.set(&format!("controller.dob.bandwidth_hz={value}"));
                if status == galfenol_bus::params::ParamStatus::APPLIED && tick != galfenol_bus::params::NO_TICK {
                    applied += 1;
                    let _ = latency.record(took.as_nanos() as u64);
                }
                k += 1;
                let next = start + Duration::from_millis(10 * k);
                if let Some(wait) = next.checked_duration_since(std::time::Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
        }
        assert!(daemon.wait(Duration::from_secs(300)).success());
        stop(sim);
        let runs = csv_rows(&dir.path().join("runs.csv"));
        p99[usize::from(tuning)].push(runs.last().unwrap()["lateness_p99_ns"].parse::<f64>().unwrap() / 1e3);
    }
    let spread = p99[0].iter().cloned().fold(f64::MIN, f64::max) - p99[0].iter().cloned().fold(f64::MAX, f64::min);
    let (without, with) = (median(&p99[0]), median(&p99[1]));
    let us = |q: f64| latency.value_at_quantile(q) as f64 / 1e3;
    let period_us = config.sample_period_s() * 1e6;
    println!("\n5. live tuning, one set per 10 ms for 4 s of each 5 s run, 3 runs alternated with 3 without");
    println!(
        "   request → reply (the loop took the law): {applied} sets, p50 {:.0} µs ({:.1} ticks), p99 {:.0} µs ({:.1} ticks), max {:.0} µs",
        us(0.5),
        us(0.5) / period_us,
        us(0.99),
        us(0.99) / period_us,
        latency.max() as f64 / 1e3
    );
    println!(
        "   p99 wake lateness: without {:?} µs, with {:?} µs; medians {without:.1} vs {with:.1} µs, a difference of {:.1} µs against the spread of the runs without, {spread:.1} µs ({})",
        p99[0],
        p99[1],
        (with - without).abs(),
        verdict((with - without).abs() <= spread)
    );

    lookahead_rounds(dir.path(), 16);
}

/// Section 6: `runs` real-time runs of lab 1hz (5 s), the look-ahead on and off in turn; the true
/// max error of each, grouped by whether the host skipped releases in it.
fn lookahead_rounds(dir: &std::path::Path, runs: usize) {
    let five = ("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", "duration_s = 5.0\nerror_window_s = [1.0, 5.0]");
    let off = ("[controller.pid]", "[controller.lookahead]\nenabled = false\n\n[controller.pid]");
    let on_cfg = dir.join("lookahead-on.toml");
    let off_cfg = dir.join("lookahead-off.toml");
    std::fs::write(&on_cfg, config_variant_text("config/default.toml", &[five])).unwrap();
    std::fs::write(&off_cfg, config_variant_text("config/default.toml", &[five, off])).unwrap();
    // (true max error µm, skipped releases, predicted ticks) per arm.
    let mut arms: [Vec<(f64, u64, u64)>; 2] = [Vec::new(), Vec::new()];
    for run in 0..runs {
        let on = run % 2 == 0;
        let cfg = if on { &on_cfg } else { &off_cfg };
        let instance = unique_instance("bench-lookahead");
        let sim = start_plant_sim_logging_to(cfg, &instance, &[], Stdio::null());
        run_daemon(cfg, &instance, &["--scenario", "1hz"], dir);
        stop(sim);
        let rows = csv_rows(&dir.join("runs.csv"));
        let row = rows.last().unwrap();
        let n = |k: &str| row[k].parse::<u64>().unwrap();
        arms[usize::from(on)].push((row["max_error_true_um"].parse().unwrap(), n("skipped"), n("io_predicted_ticks")));
    }
    println!("\n6. riding through the host's own stalls: lab 1hz, 5 s runs, {runs} alternated (look-ahead on, off, …)");
    for (label, arm) in [("look-ahead on ", &arms[1]), ("look-ahead off", &arms[0])] {
        let stalled: Vec<f64> = arm.iter().filter(|r| r.1 > 0).map(|r| r.0).collect();
        let clean: Vec<f64> = arm.iter().filter(|r| r.1 == 0).map(|r| r.0).collect();
        let m = |v: &[f64]| if v.is_empty() { f64::NAN } else { median(v) };
        println!(
            "   {label}: {} runs with skipped releases, median true max {:.4} µm; {} without, median {:.4} µm; runs (µm, skipped, predicted) {:?}",
            stalled.len(),
            m(&stalled),
            clean.len(),
            m(&clean),
            arm.iter().map(|r| (format!("{:.4}", r.0), r.1, r.2)).collect::<Vec<_>>()
        );
    }
}

fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "NOT met" }
}

/// A verdict only from runs whose real-time set-up worked; otherwise why there is none.
fn judged(setup_failures: &[String], ok: bool) -> String {
    if setup_failures.is_empty() {
        verdict(ok).to_owned()
    } else {
        format!("no verdict: the real-time set-up failed ({})", setup_failures.join("; "))
    }
}

/// Run galfenold to completion; its stdout (the start line says DEGRADED if real-time set-up
/// failed).
fn run_daemon(cfg: &std::path::Path, instance: &str, extra: &[&str], trace_dir: &std::path::Path) -> String {
    let out = Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", cfg.to_str().unwrap(), "--instance", instance, "--trace-dir", trace_dir.to_str().unwrap()])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    )
    .wait_with_output(Duration::from_secs(300));
    assert!(out.status.success(), "galfenold failed: {}", out.status);
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stop(sim: Proc) {
    sim.signal(libc::SIGTERM);
    sim.wait(Duration::from_secs(10));
}

/// The daemon's side of a raw ping-pong: FIFO at the daemon's priority on its CPU, event wait.
fn ping_pong(config: &galfenol_settings::Config) -> (f64, Histogram<u64>, Vec<String>) {
    let instance = unique_instance("bench-pingpong");
    let me = std::env::current_exe().unwrap();
    let partner = Proc::spawn("pong", Command::new(me).args(["pong", &instance]).stdout(Stdio::piped()));
    let (cpu, priority) = (config.daemon.cpu, config.daemon.priority);
    let config_wait_daemon = config.daemon.sample_wait;
    let mut partner = partner;
    {
        use std::io::BufRead;
        let out = partner.child().stdout.take().unwrap();
        let mut l = String::new();
        std::io::BufReader::new(out).read_line(&mut l).unwrap();
    }
    let result = std::thread::spawn(move || {
        let failures: Vec<String> = [galfenol_rt::setup::pin_current_thread(cpu), galfenol_rt::setup::set_fifo(priority)]
            .into_iter()
            .filter_map(|r| r.err().map(|e| e.to_string()))
            .collect();
        let names = ServiceNames::new(&instance).unwrap();
        let node = node("bench-ping").unwrap();
        let io = IoServices::open(&node, &names).unwrap();
        let publisher = io.actuation.publisher_builder().create().unwrap();
        let subscriber = io.sensor.subscriber_builder().create().unwrap();
        let notifier = io.actuation_event.notifier_builder().create().unwrap();
        let event_wait = config_wait_daemon == galfenol_settings::WaitMode::Event;
        let listener = event_wait.then(|| io.sensor_event.listener_builder().create().unwrap());
        // Let the partner's subscriber connect.
        std::thread::sleep(Duration::from_millis(100));
        let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).unwrap();
        let start = monotonic_ns();
        for k in 0..PING_PONGS {
            let t0 = monotonic_ns();
            publisher.loan_uninit().unwrap().write_payload(Actuation::new(0, k, 0, 0.0, 0)).send().unwrap();
            notifier.notify().unwrap();
            'wait: loop {
                while let Some(s) = subscriber.receive().unwrap() {
                    if s.sequence == k + 1 {
                        break 'wait;
                    }
                }
                match &listener {
                    Some(l) => {
                        let _ = l.timed_wait(|_| {}, Duration::from_millis(100));
                    }
                    None => std::hint::spin_loop(),
                }
            }
            let _ = h.record((monotonic_ns() - t0).max(1));
        }
        let mean = (monotonic_ns() - start) as f64 / PING_PONGS as f64;
        publisher.loan_uninit().unwrap().write_payload(Actuation::new(0, PING_PONGS, 0, 0.0, ActuationFlags::END_OF_RUN)).send().unwrap();
        notifier.notify().unwrap();
        (mean, h, failures)
    })
    .join()
    .unwrap();
    partner.wait(Duration::from_secs(10));
    result
}

/// The simulator's side of the ping-pong, as its own process: its CPU and priority, event wait.
fn pong(instance: &str) {
    let config = galfenol_settings::load(&repo_file("config/default.toml")).unwrap();
    let _ = galfenol_rt::setup::pin_current_thread(config.plant_sim.cpu);
    if config.plant_sim.priority > 0 {
        let _ = galfenol_rt::setup::set_fifo(config.plant_sim.priority);
    } else {
        let _ = galfenol_rt::setup::set_nice(-20);
    }
    let spin = config.plant_sim.wait == galfenol_settings::WaitMode::Spin;
    let names = ServiceNames::new(instance).unwrap();
    let node = node("bench-pong").unwrap();
    let io = IoServices::open(&node, &names).unwrap();
    let publisher = io.sensor.publisher_builder().create().unwrap();
    let subscriber = io.actuation.subscriber_builder().create().unwrap();
    let notifier = io.sensor_event.notifier_builder().create().unwrap();
    let listener = (!spin).then(|| io.actuation_event.listener_builder().create().unwrap());
    println!("ready");
    use std::io::Write;
    let _ = std::io::stdout().flush();
    loop {
        while let Some(a) = subscriber.receive().unwrap() {
            if a.has(ActuationFlags::END_OF_RUN) {
                return;
            }
            publisher.loan_uninit().unwrap().write_payload(SensorSample::new(0, a.sequence + 1, 0, 0.0)).send().unwrap();
            notifier.notify().unwrap();
            // As the simulator does in lockstep: at the daemon's priority, hand it the CPU.
            std::thread::yield_now();
        }
        match &listener {
            Some(l) => {
                let _ = l.timed_wait(|_| {}, Duration::from_millis(100));
            }
            None => std::hint::spin_loop(),
        }
    }
}

/// One round: the daemon in real time in the layout of `cfg`, then cyclictest.
fn rt_round(cfg: &std::path::Path, dir: &std::path::Path, priority: u8, cpu: usize, seconds: u64) -> Round {
    let instance = unique_instance("bench-rt");
    let sim = start_plant_sim_logging_to(cfg, &instance, &[], Stdio::null());
    let stdout = run_daemon(cfg, &instance, &["--scenario", "1hz"], dir);
    stop(sim);
    let rows = csv_rows(&dir.join("runs.csv"));
    let runs = [rows.last().unwrap()];
    let us = |k: &str| runs[0][k].parse::<f64>().unwrap() / 1e3;
    let in_range = |k: &str| within_range_ns(runs[0][k].parse::<u64>().unwrap()) as f64 / 1e3;
    let ct = galfenol_rt::cyclictest::run(priority, cpu, 100, seconds * 10_000).map_err(|e| println!("   {e}")).ok().map(|h| {
        // Percentiles over cyclictest's histogram range (its overflows are counted at its max).
        let q = |p: f64| within_range_ns(h.value_at_quantile(p)) as f64 / 1e3;
        let late = h.count_between(80_001, h.max()) as f64 / h.len() as f64;
        [q(0.5), q(0.99), q(0.999), h.max() as f64 / 1e3, late]
    });
    Round {
        // The daemon's percentiles over the same range as cyclictest's; its max as measured.
        ours: [in_range("lateness_p50_ns"), in_range("lateness_p99_ns"), in_range("lateness_p999_ns"), us("lateness_max_ns")],
        e2e_p99: us("end_to_end_p99_ns"),
        stale: runs[0]["stale_samples"].parse().unwrap(),
        ticks: runs[0]["ticks"].parse().unwrap(),
        overruns: runs[0]["overruns"].parse().unwrap(),
        skipped: runs[0]["skipped"].parse().unwrap(),
        errors_um: [runs[0]["max_error_um"].parse().unwrap(), runs[0]["max_error_true_um"].parse().unwrap()],
        setup_failure: stdout.contains("DEGRADED").then(|| stdout.lines().next().unwrap_or_default().to_owned()),
        ct,
    }
}

/// One real-time round: the daemon's figures from runs.csv and cyclictest's right after.
struct Round {
    /// Wake lateness p50, p99, p99.9, max, µs.
    ours: [f64; 4],
    e2e_p99: f64,
    stale: f64,
    ticks: f64,
    /// Ticks that finished after the next release, and releases skipped (a stall spent computing
    /// or preempted shows here, not in the wake lateness).
    overruns: f64,
    skipped: f64,
    /// Max tracking error over the window, measured and true, µm.
    errors_um: [f64; 2],
    /// The daemon's start line if its real-time set-up failed (no verdict from such a round).
    setup_failure: Option<String>,
    /// cyclictest p50, p99, p99.9, max (µs) and its share of cycles later than 80 µs.
    ct: Option<[f64; 5]>,
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
