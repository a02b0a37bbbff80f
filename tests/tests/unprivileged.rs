//! The daemon and the plant simulator run as an unprivileged user holding only CAP_SYS_NICE and
//! CAP_IPC_LOCK (through setpriv, as the systemd units grant them): SCHED_FIFO and mlockall still
//! work, nothing warns about root, and what they create belongs to that user with owner-only modes.
//! Needs root to drop to that user (this machine and CI run the suite as root).

use galfenol_tests::{Proc, bin, config_variant_text, csv_rows};
use std::io::BufRead;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::process::{Command, Stdio};
use std::time::Duration;

const NOBODY: u32 = 65534;

fn as_nobody(ipc_root: &std::path::Path, program: &std::path::Path) -> Command {
    let mut c = Command::new("setpriv");
    c.args([
        "--reuid=65534",
        "--regid=65534",
        "--clear-groups",
        "--inh-caps=-all,+sys_nice,+ipc_lock",
        "--ambient-caps=-all,+sys_nice,+ipc_lock",
        "--bounding-set=-all,+sys_nice,+ipc_lock",
        "--",
    ])
    .arg(program)
    .env(galfenol_bus::ports::IPC_ROOT_ENV, ipc_root);
    c
}

fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().filter_map(Result::ok) {
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            walk(&e.path(), out);
        } else {
            out.push(e.path());
        }
    }
}

#[test]
fn daemon_and_simulator_run_with_only_cap_sys_nice_and_cap_ipc_lock() {
    if galfenol_rt::system::euid() != 0 {
        // CI runs as root: there a skip would hide a broken test.
        assert!(std::env::var_os("CI").is_none(), "CI=true but not root: this test needs root to drop to uid {NOBODY}");
        eprintln!("skipped: needs root to drop to uid {NOBODY} with setpriv");
        return;
    }
    let _serial = galfenol_tests::realtime_lock();
    let dir = tempfile::tempdir().unwrap();
    std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
    let (ipc_root, out) = (dir.path().join("ipc"), dir.path().join("out"));
    for d in [&ipc_root, &out] {
        std::fs::create_dir(d).unwrap();
        std::os::unix::fs::chown(d, Some(NOBODY), Some(NOBODY)).unwrap();
    }
    let cfg = dir.path().join("config.toml");
    // /dev/cpu_dma_latency is root's (a udev rule would grant it): not asked for here.
    std::fs::write(&cfg, config_variant_text("config/default.toml", &[("cpu_dma_latency = true", "cpu_dma_latency = false")])).unwrap();
    std::fs::set_permissions(&cfg, std::fs::Permissions::from_mode(0o644)).unwrap();
    let instance = galfenol_tests::unique_instance("nobody");
    let cfg_s = cfg.to_str().unwrap();

    let mut sim = Proc::spawn(
        "galfenol-plant-sim as nobody",
        as_nobody(&ipc_root, &bin("galfenol-plant-sim"))
            .args(["--config", cfg_s, "--instance", &instance])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let stdout = sim.child().stdout.take().unwrap();
    let ready = std::io::BufReader::new(stdout).lines().next().and_then(Result::ok).unwrap_or_default();
    assert!(ready.contains("ready"), "simulator did not start as nobody: {ready}");
    let sim_err = sim.child().stderr.take().unwrap();
    let sim_log = std::thread::spawn(move || std::io::read_to_string(sim_err).unwrap_or_default());

    let daemon = Proc::spawn(
        "galfenold as nobody",
        as_nobody(&ipc_root, &bin("galfenold"))
            .args(["--config", cfg_s, "--instance", &instance, "--scenario", "100hz", "--trace-dir", out.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )
    .wait_with_output(Duration::from_secs(60));
    let (d_out, d_err) = (String::from_utf8_lossy(&daemon.stdout), String::from_utf8_lossy(&daemon.stderr));
    assert!(daemon.status.success(), "{d_out}\n{d_err}");
    assert!(d_out.contains("SCHED_FIFO 80 on CPU 1, memory locked"), "{d_out}");
    assert!(!d_out.contains("DEGRADED"), "{d_out}");
    assert!(d_err.contains("all current and future pages locked") && d_err.contains("SCHED_FIFO priority 80"), "{d_err}");
    assert!(!d_err.contains("running as root"), "{d_err}");
    let r = &csv_rows(&out.join("runs.csv"))[0];
    assert_eq!(r["end"], "Completed");

    // What the processes created belongs to nobody and is owner-only.
    let mut files = Vec::new();
    walk(&ipc_root, &mut files);
    walk(std::path::Path::new("/dev/shm"), &mut files);
    let mine: Vec<_> = files.iter().filter_map(|p| std::fs::metadata(p).ok().map(|m| (p, m))).filter(|(_, m)| m.uid() == NOBODY).collect();
    assert!(!mine.is_empty(), "no iceoryx2 resources owned by uid {NOBODY}");
    for (path, m) in &mine {
        assert_eq!(m.mode() & 0o077, 0, "{} is mode {:o}", path.display(), m.mode() & 0o777);
    }

    sim.signal(libc::SIGTERM);
    assert!(sim.wait(Duration::from_secs(10)).success());
    let log = sim_log.join().unwrap();
    assert!(log.contains("all current and future pages locked") && log.contains("SCHED_FIFO priority 70"), "{log}");
    assert!(!log.contains("running as root"), "{log}");
}
