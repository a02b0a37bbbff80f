//! Soak: the real processes in real time, scenarios repeated (`galfenold --forever`) with a
//! recorder attached, for `GALFENOL_SOAK_PASSES` completed passes (default 4) and at least
//! `GALFENOL_SOAK_S` seconds (default 0; the 10-minute soak of docs/failure-behaviour.md sets 600). Every tick of every pass the recorder saw whole is recorded or counted as missing,
//! resident memory of both processes stays flat, and no fault is unexplained: each fault the
//! daemon logs must come with its own CPU starved at the same time (a machine stall: on this VM
//! the hypervisor steals the CPU for milliseconds now and then; the steal time is printed).

use galfenol_tests::{Proc, bin, csv_rows, repo_file, start_plant_sim, unique_instance};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A field of `/proc/<pid>/status` in KiB ("VmRSS", "RssAnon", "VmLck").
fn status_kib(pid: i32, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with(&format!("{field}:"))).unwrap_or_else(|| panic!("no {field} in {status}"));
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

fn rss_kib(pid: i32) -> u64 {
    status_kib(pid, "VmRSS")
}

/// The daemon's memory targets (docs/architecture.md, "Memory"), KiB: private resident memory and locked memory.
const DAEMON_RSS_ANON_MAX_KIB: u64 = 8 * 1024;
const DAEMON_VM_LCK_MAX_KIB: u64 = 64 * 1024;

/// Passes that `runs.csv` lists as completed so far (the file is appended per run).
fn completed_passes(runs_csv: &std::path::Path) -> usize {
    if !runs_csv.exists() {
        return 0;
    }
    csv_rows(runs_csv).iter().filter(|r| r["end"] == "Completed").count()
}

#[test]
fn soak_realtime_with_a_recorder() {
    let _serial = galfenol_tests::realtime_lock();
    // The verdict counts passes and ticks, never what fits in a wall-clock window: the soak runs
    // until GALFENOL_SOAK_PASSES passes (default 4) have completed, and at least GALFENOL_SOAK_S
    // seconds (default 0; the 10-minute soak of docs/failure-behaviour.md sets 600). A watchdog only guards a hang.
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u64>().ok());
    let want_passes = env("GALFENOL_SOAK_PASSES").unwrap_or(4).max(2) as usize;
    let soak_s = env("GALFENOL_SOAK_S").unwrap_or(0);
    let watchdog = Duration::from_secs(soak_s + 60 * want_passes as u64 + 120);
    let config = repo_file("config/default.toml");
    let instance = unique_instance("soak");
    let dir = tempfile::tempdir().unwrap();
    let runs_csv = dir.path().join("runs.csv");
    let steal_before = galfenol_rt::system::steal_ns();
    let sim = start_plant_sim(&config, &instance, &[]);
    let log = dir.path().join("galfenold.log");
    let daemon = Proc::spawn(
        "galfenold --forever",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", &instance, "--scenario", "1hz", "--forever"])
            .args(["--trace-dir", dir.path().to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap()),
    );
    let prefix = dir.path().join("soak");
    let recorder = Proc::spawn(
        "galfenol record",
        Command::new(bin("galfenol"))
            .args(["record", "--instance", &instance, "--out", prefix.to_str().unwrap(), "--wait-s", "20"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let started = Instant::now();
    let wait_for_passes = |n: usize| {
        while completed_passes(&runs_csv) < n {
            assert!(started.elapsed() < watchdog, "watchdog: {} of {n} passes completed in {watchdog:?}", completed_passes(&runs_csv));
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    // Memory once the first pass has completed (every buffer allocated and locked) …
    wait_for_passes(1);
    let (daemon_start, sim_start) = (rss_kib(daemon.pid()), rss_kib(sim.pid()));
    let mut peak = (daemon_start, sim_start);
    let locked = |pid| (status_kib(pid, "RssAnon"), status_kib(pid, "VmLck"));
    let (anon_start, lck_start) = locked(daemon.pid());
    let mut peak_locked = (anon_start, lck_start);
    // Every reading: RssAnon and VmLck move with the run's phase (per-run buffers are freed and
    // made again each pass), so growth compares the high-water marks of the two halves.
    let mut locked_readings = vec![(anon_start, lck_start)];
    let soak_until = started + Duration::from_secs(soak_s);
    while completed_passes(&runs_csv) < want_passes || Instant::now() < soak_until {
        assert!(
            started.elapsed() < watchdog,
            "watchdog: {} of {want_passes} passes completed in {watchdog:?}",
            completed_passes(&runs_csv)
        );
        std::thread::sleep(Duration::from_secs(1));
        peak = (peak.0.max(rss_kib(daemon.pid())), peak.1.max(rss_kib(sim.pid())));
        let (anon, lck) = locked(daemon.pid());
        peak_locked = (peak_locked.0.max(anon), peak_locked.1.max(lck));
        locked_readings.push((anon, lck));
    }
    // … and at the end.
    let (daemon_end, sim_end) = (rss_kib(daemon.pid()), rss_kib(sim.pid()));
    let (anon_end, lck_end) = locked(daemon.pid());
    locked_readings.push((anon_end, lck_end));
    let elapsed_s = started.elapsed().as_secs_f64();
    recorder.signal(libc::SIGINT);
    let rec = recorder.wait_with_output(Duration::from_secs(30));
    daemon.signal(libc::SIGINT);
    assert!(daemon.wait(Duration::from_secs(30)).success());
    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    let said = String::from_utf8_lossy(&rec.stdout).into_owned();
    assert!(rec.status.success(), "{said}{}", String::from_utf8_lossy(&rec.stderr));

    // The daemon's own accounting: every pass ran all its ticks, and telemetry got each one.
    let runs = csv_rows(&runs_csv);
    let completed: Vec<_> = runs.iter().filter(|r| r["end"] == "Completed").collect();
    let n = |r: &std::collections::HashMap<String, String>, k: &str| r[k].parse::<u64>().unwrap();
    assert!(completed.len() >= want_passes, "{} passes completed, {want_passes} awaited", completed.len());
    for r in &completed {
        assert_eq!(n(r, "ticks"), 30_000);
        assert_eq!(n(r, "records") + n(r, "records_dropped"), 30_000, "every tick reached telemetry or was counted dropped");
        assert_eq!(n(r, "faults_bad_samples"), 0, "the simulator never sends bad samples: {r:?}");
    }
    // Every fault is logged, and each must be explained by evidence that the I/O side could not
    // run (its samples published late, or steal time over the window).
    let logged = std::fs::read_to_string(&log).unwrap();
    let faults: u64 = runs.iter().map(|r| n(r, "faults")).sum();
    let fault_lines = galfenol_tests::assert_faults_explained(&logged, faults);
    let steal_s = (galfenol_rt::system::steal_ns() - steal_before) as f64 / 1e9;

    // The recorder: passes it saw whole (k from 0 to 29 999) are complete, or their gaps were reported.
    // Streamed: a 10-minute recording has 6 million rows. Each pass is (first k, last k, rows).
    let mut reader = csv::Reader::from_path(prefix.with_extension("csv")).unwrap();
    let k_column = reader.headers().unwrap().iter().position(|h| h == "k").unwrap();
    let mut passes: Vec<(u64, u64, u64)> = Vec::new();
    for record in reader.records() {
        let k: u64 = record.unwrap()[k_column].parse().unwrap();
        match passes.last_mut() {
            Some(p) if k > p.1 => {
                p.1 = k;
                p.2 += 1;
            }
            _ => passes.push((k, k, 1)),
        }
    }
    let whole: Vec<_> = passes.iter().filter(|p| p.0 == 0 && p.1 == 29_999).collect();
    assert!(whole.len() >= completed.len().saturating_sub(2), "{} whole passes recorded of {}", whole.len(), completed.len());
    let missing: u64 = whole.iter().map(|p| 30_000 - p.2).sum();
    if missing > 0 {
        assert!(said.contains("GAPS"), "{missing} ticks missing but the recorder said: {said}");
    } else {
        assert!(said.contains("gapless"), "{said}");
    }

    let growth = (daemon_end as i64 - daemon_start as i64, sim_end as i64 - sim_start as i64);
    eprintln!(
        "soak daemon memory: RssAnon {anon_start} → {anon_end} KiB (peak {}), VmLck {lck_start} → {lck_end} KiB (peak {}); targets {DAEMON_RSS_ANON_MAX_KIB} and {DAEMON_VM_LCK_MAX_KIB} KiB",
        peak_locked.0, peak_locked.1
    );
    eprintln!(
        "soak {elapsed_s:.0} s: {} passes, {} whole passes recorded, {missing} ticks missing; RSS daemon {daemon_start} → {daemon_end} KiB (peak {}), simulator {sim_start} → {sim_end} KiB (peak {}); {faults} fault(s), each explained from the I/O side; {steal_s:.2} s of CPU stolen by the hypervisor meanwhile",
        completed.len(),
        whole.len(),
        peak.0,
        peak.1
    );
    for line in &fault_lines {
        eprintln!("  {line}");
    }
    // Flat: per-run buffers are freed and re-made each pass; nothing accumulates.
    assert!(growth.0 <= 1024 && peak.0 <= daemon_start + 4096, "daemon RSS grew: {growth:?}, peak {peak:?}");
    assert!(growth.1 <= 256, "simulator RSS grew: {growth:?}");
    // Small and locked: what the loop and its helpers need, nothing reserved and locked besides.
    // Skipped only where memory could not be locked (the daemon says so; CI runs as root).
    if lck_start > 0 {
        assert!(peak_locked.0 <= DAEMON_RSS_ANON_MAX_KIB, "daemon RssAnon peaked at {} KiB", peak_locked.0);
        assert!(peak_locked.1 <= DAEMON_VM_LCK_MAX_KIB, "daemon VmLck peaked at {} KiB", peak_locked.1);
        let high_water = |r: &[(u64, u64)]| r.iter().fold((0, 0), |m, &(a, l)| (m.0.max(a), m.1.max(l)));
        let half = locked_readings.len() / 2;
        let (first, second) = (high_water(&locked_readings[..half]), high_water(&locked_readings[half..]));
        assert!(
            second.0 <= first.0 + 512 && second.1 <= first.1 + 512,
            "locked memory grew: high-water RssAnon {} → {}, VmLck {} → {} KiB (first half of the readings → second)",
            first.0,
            second.0,
            first.1,
            second.1
        );
    } else {
        assert!(std::env::var_os("CI").is_none(), "under CI the daemon must lock its memory (VmLck 0)");
    }
}
