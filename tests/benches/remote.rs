//! Watching from elsewhere, what it costs the loop (issue 16): the daemon's p99 wake lateness
//! with nothing attached against a bridge (export and import, two iceoryx2 roots joined over
//! zenoh on loopback) with a recorder on the far side, and a Foxglove server with a real client
//! subscribed to every channel, all attached; alternated, three 5 s runs each, medians
//! compared. And the CPU share of the bridge's two sides and of the Foxglove server
//! (utime + stime over the run's wall time, from /proc).
//!
//! Run: `cargo bench -p galfenol-tests --bench remote` (as root, as the real-time bench; Node and
//! the test client from scripts/test). Prints figures; asserts nothing.

use galfenol_bus::ports::IPC_ROOT_ENV;
use galfenol_tests::{Proc, bin, config_variant_text, csv_rows, repo_file, start_daemon, start_plant_sim_logging_to, unique_instance};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// CPU seconds (user + system) of process `pid` so far.
fn cpu_s(pid: i32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / hz
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    let five = dir.path().join("five.toml");
    std::fs::write(
        &five,
        config_variant_text(
            "config/default.toml",
            &[("duration_s = 3.0\nerror_window_s = [1.0, 3.0]", "duration_s = 5.0\nerror_window_s = [1.0, 5.0]")],
        ),
    )
    .unwrap();
    let remote_root = dir.path().join("desk");
    std::fs::create_dir_all(&remote_root).unwrap();
    let client_js = repo_file("tests/clients/foxglove/client.js");
    let mut p99: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut cpu: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for round in 0..6 {
        let attached = round % 2 == 1;
        let instance = unique_instance("bench-remote");
        let mut viewers: Vec<Proc> = Vec::new();
        if attached {
            let endpoint = format!("tcp/127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port());
            let spawn = |name: &str, root: Option<&std::path::Path>, args: &[&str]| {
                let mut c = Command::new(bin("galfenol"));
                if let Some(r) = root {
                    c.env(IPC_ROOT_ENV, r);
                }
                Proc::spawn(name, c.args(args).stdout(Stdio::piped()).stderr(Stdio::null()))
            };
            viewers.push(spawn("export", None, &["bridge", "export", "--instance", &instance, "--listen", &endpoint]));
            viewers.push(spawn("import", Some(&remote_root), &["bridge", "import", "--instance", &instance, "--connect", &endpoint]));
            viewers.push(spawn("foxglove", None, &["foxglove", "--instance", &instance, "--listen", "127.0.0.1:0"]));
            let rec = dir.path().join("desk-rec");
            viewers.push(spawn(
                "desk record",
                Some(&remote_root),
                &["record", "--instance", &instance, "--out", rec.to_str().unwrap(), "--wait-s", "30"],
            ));
            std::thread::sleep(Duration::from_millis(800));
        }
        let sim = start_plant_sim_logging_to(&five, &instance, &[], Stdio::null());
        let daemon = start_daemon(&five, &instance, &["--scenario", "1hz", "--trace-dir", dir.path().to_str().unwrap()]);
        let mut node = None;
        if attached {
            // The Foxglove client, once the server printed its port.
            use std::io::BufRead;
            let line = std::io::BufReader::new(viewers[2].child().stdout.take().unwrap()).lines().next().unwrap().unwrap();
            let url = line.split_whitespace().find(|w| w.starts_with("ws://")).unwrap().to_owned();
            node = Some(Proc::spawn(
                "node",
                Command::new("node")
                    .args([client_js.to_str().unwrap(), &url, "40000", "--timeout-s", "30"])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null()),
            ));
        }
        let (t0, c0): (Instant, Vec<f64>) = (Instant::now(), viewers.iter().take(3).map(|p| cpu_s(p.pid())).collect());
        assert!(daemon.wait(Duration::from_secs(300)).success());
        if attached {
            let wall = t0.elapsed().as_secs_f64();
            for (i, p) in viewers.iter().take(3).enumerate() {
                cpu[i].push(100.0 * (cpu_s(p.pid()) - c0[i]) / wall);
            }
        }
        drop(node);
        for v in &viewers {
            v.signal(libc::SIGINT);
        }
        for v in viewers {
            v.wait(Duration::from_secs(20));
        }
        sim.signal(libc::SIGTERM);
        sim.wait(Duration::from_secs(10));
        let runs = csv_rows(&dir.path().join("runs.csv"));
        p99[usize::from(attached)].push(runs[0]["lateness_p99_ns"].parse::<f64>().unwrap() / 1e3);
        std::fs::remove_file(dir.path().join("runs.csv")).ok();
    }
    let (without, with) = (median(&p99[0]), median(&p99[1]));
    println!(
        "p99 wake lateness, 3 × 5 s each, alternating: nothing attached {:?} µs; bridge + desk recorder + Foxglove client {:?} µs",
        p99[0], p99[1]
    );
    println!(
        "   medians {without:.1} µs vs {with:.1} µs: {:+.1} % (the runs' own spread: {:.1}–{:.1} µs unattached)",
        (with / without - 1.0) * 100.0,
        p99[0].iter().cloned().fold(f64::INFINITY, f64::min),
        p99[0].iter().cloned().fold(0.0, f64::max)
    );
    for (i, name) in ["bridge export", "bridge import", "foxglove server (1 client, every tick)"].iter().enumerate() {
        println!(
            "CPU of {name}: {:?} % of one core (median {:.1} %)",
            cpu[i].iter().map(|c| (c * 10.0).round() / 10.0).collect::<Vec<_>>(),
            median(&cpu[i])
        );
    }
}
