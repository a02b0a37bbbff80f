//! The shipped units under a real systemd: a minimal Debian (debootstrap, cached in
//! /var/cache/galfenol-tests) booted with `systemd-nspawn -b`, systemd as its PID 1. Inside it,
//! scripts/install installs the release binaries and the units as a lab would, and the service
//! manager itself is asked: both units reach active (Type=notify: READY was sent), the hardened
//! daemon and simulator still run SCHED_FIFO, locked in memory, on their CPUs and hold
//! /dev/cpu_dma_latency (not DEGRADED); SIGSTOP on the daemon makes the watchdog restart it;
//! SIGKILL restarts it with the parameter file and runs.csv intact; `systemctl stop` ends with
//! the simulator at the safe state put there by the daemon's END_OF_RUN (not by its timeout);
//! `journalctl -u galfenold` shows the daemon's log.
//!
//! Verdicts are states polled with generous deadlines, never durations. Skipped (with the
//! reason printed) only where a container cannot be booted at all: not root. The Debian packages
//! `debootstrap` and `systemd-container` are installed by scripts/test.

use galfenol_tests::{bin, realtime_lock, repo_file};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The cached root file system, built once by debootstrap (about 40 s to 2 min, network bound).
const ROOTFS: &str = "/var/cache/galfenol-tests/bookworm-rootfs";
/// Written last into the root file system: its presence means the build finished.
const COMPLETE_MARK: &str = ".galfenol-rootfs-complete";
const DEBOOTSTRAP_ARGS: [&str; 4] =
    ["--variant=minbase", "--include=systemd,systemd-sysv,dbus", "bookworm", "http://deb.debian.org/debian"];
/// How long any state may take to come (boot, a restart, a stop): generous, never asserted.
const DEADLINE: Duration = Duration::from_secs(120);

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The cached root file system, built when missing or incomplete (under a lock: one build at a
/// time on the machine).
fn rootfs() -> PathBuf {
    use std::os::fd::AsRawFd;
    let root = PathBuf::from(ROOTFS);
    let cache = root.parent().unwrap();
    std::fs::create_dir_all(cache).unwrap_or_else(|e| panic!("{}: {e}", cache.display()));
    let lock = std::fs::File::create(cache.join(".lock")).unwrap();
    // SAFETY: flock(2) on a descriptor we own; released when `lock` is dropped.
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) }, 0, "flock {}", cache.display());
    let complete = root.join(COMPLETE_MARK);
    if !complete.exists() {
        let building = cache.join("bookworm-rootfs.building");
        for dir in [&building, &root] {
            if dir.exists() {
                std::fs::remove_dir_all(dir).unwrap_or_else(|e| panic!("removing the incomplete {}: {e}", dir.display()));
            }
        }
        eprintln!(
            "building the test root file system: debootstrap {} {} (cached in {ROOTFS})",
            DEBOOTSTRAP_ARGS.join(" "),
            building.display()
        );
        let o = Command::new("debootstrap")
            .args(&DEBOOTSTRAP_ARGS[..3])
            .arg(&building)
            .arg(DEBOOTSTRAP_ARGS[3])
            .output()
            .expect("debootstrap (Debian package debootstrap; scripts/test installs it)");
        assert!(o.status.success(), "debootstrap failed:\n{}", text(&o));
        for f in ["usr/lib/systemd/systemd", "usr/bin/dbus-daemon", "usr/bin/journalctl"] {
            assert!(building.join(f).exists(), "debootstrap left no {f}");
        }
        std::fs::write(building.join(COMPLETE_MARK), format!("debootstrap {}\n", DEBOOTSTRAP_ARGS.join(" "))).unwrap();
        std::fs::rename(&building, &root).unwrap();
    }
    root
}

/// What the container gets of this checkout: the scripts and configuration scripts/install
/// reads, and the release binaries in its target/release (wherever cargo put them here).
fn stage(dir: &Path) {
    let copy = |from: &Path, to: &Path| {
        let o = Command::new("cp").arg("-a").arg(from).arg(to).output().unwrap();
        assert!(o.status.success(), "cp {} {}: {}", from.display(), to.display(), text(&o));
    };
    for part in ["scripts", "config", "README.md", "CHANGELOG.md", "docs"] {
        copy(&repo_file(part), &dir.join(part));
    }
    let release = dir.join("target/release");
    std::fs::create_dir_all(&release).unwrap();
    for b in ["galfenold", "galfenol-plant-sim", "galfenol"] {
        assert!(bin(b).exists(), "{} is not built (cargo build --release --bins)", bin(b).display());
        copy(&bin(b), &release.join(b));
    }
}

/// A booted container; powered off (or killed) when dropped.
struct Container {
    nspawn: Child,
    /// PID (on the host) of the container's PID 1, systemd.
    init: u32,
    log: PathBuf,
    _dir: tempfile::TempDir,
}

/// The parent PID of `pid`, from /proc/PID/stat.
fn parent_of(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse().ok()
}

/// A descendant of `ancestor` that is PID 1 of its own PID namespace.
fn init_below(ancestor: u32) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok()).find(|&pid| {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let ns_pid_is_1 =
            status.lines().any(|l| l.starts_with("NSpid:") && l.split_whitespace().last() == Some("1") && l.split_whitespace().count() > 2);
        let mut p = pid;
        let below = std::iter::from_fn(|| {
            p = parent_of(p)?;
            Some(p)
        })
        .take(8)
        .any(|p| p == ancestor);
        ns_pid_is_1 && below
    })
}

impl Container {
    /// Boot `rootfs` (read-only under a volatile overlay: the cache is never changed) with the
    /// staged checkout at /galfenol.
    fn boot(rootfs: &Path) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let staged = dir.path().join("galfenol");
        std::fs::create_dir(&staged).unwrap();
        stage(&staged);
        // A node of the host's /dev/cpu_dma_latency of its own, so that scripts/install's chgrp
        // inside changes this copy, not the host's.
        let dma = dir.path().join("cpu_dma_latency");
        let dev = std::fs::read_to_string("/sys/class/misc/cpu_dma_latency/dev").expect("the kernel's /dev/cpu_dma_latency");
        let (major, minor) = dev.trim().split_once(':').expect("major:minor");
        let o = Command::new("mknod").arg(&dma).args(["c", major, minor]).output().unwrap();
        assert!(o.status.success(), "mknod: {}", text(&o));
        let log = dir.path().join("nspawn.log");
        let machine = format!("galfenol-test-{}", std::process::id());
        let nspawn = Command::new("systemd-nspawn")
            .arg("--quiet")
            .arg("--directory")
            .arg(rootfs)
            .args(["--volatile=overlay", "--boot", "--register=no", "--keep-unit", "--machine", &machine])
            // SCHED_FIFO and mlockall inside: CAP_SYS_NICE is in nspawn's default set, CAP_IPC_LOCK
            // is not. (CAP_SYS_RESOURCE, which would let systemd raise LimitRTPRIO and
            // LimitMEMLOCK, is not in this host's bounding set at all.)
            .arg("--capability=CAP_SYS_NICE,CAP_IPC_LOCK")
            .args(["--private-network", "--resolv-conf=off", "--timezone=off", "--link-journal=no", "--console=passive"])
            .arg(format!("--bind-ro={}:/galfenol", staged.display()))
            .arg(format!("--bind={}:/dev/cpu_dma_latency", dma.display()))
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(dir.path().join("nspawn.err")).unwrap())
            .spawn()
            .expect("systemd-nspawn (Debian package systemd-container; scripts/test installs it)");
        let started = Instant::now();
        let mut container = None;
        let mut nspawn = Some(nspawn);
        while started.elapsed() < DEADLINE {
            let child = nspawn.as_mut().unwrap();
            if let Ok(Some(status)) = child.try_wait() {
                let err = std::fs::read_to_string(dir.path().join("nspawn.err")).unwrap_or_default();
                panic!("systemd-nspawn exited ({status}) before the container booted:\n{err}");
            }
            if let Some(init) = init_below(child.id()) {
                container = Some(Container { nspawn: nspawn.take().unwrap(), init, log, _dir: dir });
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let container = container.expect("no PID 1 in the container within the deadline");
        let state = container.poll("the container to finish booting", |c| {
            let o = c.run(&["systemctl", "is-system-running"]);
            let state = String::from_utf8_lossy(&o.stdout).trim().to_owned();
            matches!(state.as_str(), "running" | "degraded").then_some(state)
        });
        if state == "degraded" {
            eprintln!("the container booted degraded:\n{}", text(&container.run(&["systemctl", "--failed", "--no-pager"])));
        }
        eprintln!("container booted (systemd as PID 1, host PID {})", container.init);
        container
    }

    /// Run a command inside (all of the container's namespaces, as its root).
    fn run(&self, args: &[&str]) -> Output {
        Command::new("nsenter").args(["-t", &self.init.to_string(), "-a", "--"]).args(args).stdin(Stdio::null()).output().unwrap()
    }

    /// Run a command inside; it must succeed. Its stdout.
    fn ok(&self, args: &[&str]) -> String {
        let o = self.run(args);
        assert!(o.status.success(), "{args:?} inside the container failed:\n{}", text(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    /// `systemctl show -p NAME --value UNIT`.
    fn property(&self, unit: &str, name: &str) -> String {
        self.ok(&["systemctl", "show", "-p", name, "--value", unit]).trim().to_owned()
    }

    /// `journalctl -u UNIT` (all of it, or after `cursor`).
    fn journal(&self, unit: &str, cursor: Option<&str>) -> String {
        let mut args = vec!["journalctl", "--no-pager", "-o", "cat", "-u", unit];
        let after;
        if let Some(c) = cursor {
            after = format!("--after-cursor={c}");
            args.push(&after);
        }
        self.ok(&args)
    }

    /// The journal's cursor now (what comes later is after it).
    fn cursor(&self) -> String {
        let out = self.ok(&["journalctl", "--no-pager", "-n", "0", "--show-cursor"]);
        out.lines().find_map(|l| l.strip_prefix("-- cursor: ")).map(str::to_owned).expect("journalctl --show-cursor")
    }

    /// Poll `what` until it gives a value, up to [`DEADLINE`]; the container's state in the panic.
    fn poll<T>(&self, what: &str, mut f: impl FnMut(&Self) -> Option<T>) -> T {
        let started = Instant::now();
        while started.elapsed() < DEADLINE {
            if let Some(v) = f(self) {
                return v;
            }
            std::thread::sleep(Duration::from_millis(250));
        }
        let status = self.run(&["systemctl", "status", "--no-pager", "-n", "40", "galfenold", "galfenol-plant-sim"]);
        panic!("gave up waiting for {what} after {} s:\n{}", DEADLINE.as_secs(), text(&status));
    }

    /// The unit's main PID once it is active (READY received for Type=notify) with a new PID
    /// (not `old`).
    fn active_pid(&self, unit: &str, old: Option<u32>) -> u32 {
        self.poll(
            &format!("{unit} to be active (READY sent){}", old.map_or(String::new(), |p| format!(" with a PID other than {p}"))),
            |c| {
                let state = c.property(unit, "ActiveState");
                let pid: u32 = c.property(unit, "MainPID").parse().ok()?;
                (state == "active" && pid != 0 && Some(pid) != old).then_some(pid)
            },
        )
    }
}

impl Drop for Container {
    fn drop(&mut self) {
        let _ = self.run(&["systemctl", "poweroff"]);
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(30) {
            if let Ok(Some(_)) = self.nspawn.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        eprintln!("the container did not power off in 30 s: killed (log: {})", self.log.display());
        let _ = self.nspawn.kill();
        let _ = self.nspawn.wait();
    }
}

/// The threads of a process inside the container, from the container's /proc: (name, SCHED
/// policy, rt priority, allowed CPUs).
fn threads(c: &Container, pid: u32) -> Vec<(String, u32, u32, String)> {
    let listing = c.ok(&["sh", "-c", &format!("for t in /proc/{pid}/task/*; do cat $t/stat; grep Cpus_allowed_list $t/status; done")]);
    let lines: Vec<&str> = listing.lines().collect();
    lines
        .chunks(2)
        .filter_map(|pair| {
            let (stat, cpus) = (pair.first()?, pair.get(1)?);
            let name = stat.split_once('(')?.1.rsplit_once(')')?.0.to_owned();
            // Fields after the name: 3 = state ... 40 = rt_priority, 41 = policy.
            let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
            let rt_priority = rest.get(40 - 3)?.parse().ok()?;
            let policy = rest.get(41 - 3)?.parse().ok()?;
            Some((name, policy, rt_priority, cpus.split_whitespace().last()?.to_owned()))
        })
        .collect()
}

/// kB of a /proc/PID/status line ("VmLck:    1234 kB").
fn status_kb(status: &str, key: &str) -> u64 {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no {key} in:\n{status}"))
}

/// runs.csv's data rows (its header left out), as lines.
fn runs_rows(c: &Container) -> Vec<String> {
    let o = c.run(&["cat", "/var/lib/galfenol/runs.csv"]);
    String::from_utf8_lossy(&o.stdout).lines().skip(1).map(str::to_owned).collect()
}

const SCHED_FIFO: u32 = 1;

/// `galfenol ARGS… --instance galfenol` inside, as the service's user (shared memory is
/// owner-only).
fn galfenol(c: &Container, args: &[&str]) -> String {
    let mut cmd = vec!["setpriv", "--reuid=galfenol", "--regid=galfenol", "--init-groups", "/usr/local/bin/galfenol"];
    cmd.extend_from_slice(args);
    cmd.extend_from_slice(&["--instance", "galfenol"]);
    c.ok(&cmd)
}

/// A booted container with the units installed by scripts/install and started: (container,
/// the simulator's PID, the daemon's PID, the journal's cursor before the start). None (with
/// the reason printed) where no container can be booted.
fn installed_and_started() -> Option<(Container, u32, u32, String)> {
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    if uid != 0 {
        eprintln!("SKIPPED: booting a container with systemd-nspawn needs root, and this test runs as uid {uid}");
        return None;
    }
    let c = Container::boot(&rootfs());
    // scripts/install as a lab runs it, then the units started by the service manager.
    let out = c.ok(&["bash", "/galfenol/scripts/install"]);
    assert!(out.contains("/dev/cpu_dma_latency: crw-rw---- root:galfenol"), "the install made /dev/cpu_dma_latency the group's:\n{out}");
    let cursor = c.cursor();
    c.ok(&["systemctl", "enable", "--now", "galfenol-plant-sim", "galfenold"]);
    let sim = c.active_pid("galfenol-plant-sim", None);
    let daemon = c.active_pid("galfenold", None);
    Some((c, sim, daemon, cursor))
}

#[test]
fn the_units_under_a_real_systemd() {
    let _serial = realtime_lock();
    let Some((c, sim, daemon, cursor)) = installed_and_started() else { return };
    let sim_status = c.property("galfenol-plant-sim", "StatusText");
    assert!(sim_status.starts_with("serving; output: "), "the simulator's READY came with its status: {sim_status:?}");

    // Real time, hardened: the daemon's loop thread SCHED_FIFO 80 alone on CPU 1, its helpers on
    // the normal scheduler, all its memory locked, nothing degraded.
    let log = c.poll("the daemon's real-time set-up in its journal", |c| {
        let log = c.journal("galfenold", Some(&cursor));
        (log.contains("real time: ") || log.contains("running degraded")).then_some(log)
    });
    assert!(!log.contains("degraded"), "the hardened daemon runs degraded:\n{log}");
    let loop_threads: Vec<_> = threads(&c, daemon).into_iter().filter(|t| t.1 == SCHED_FIFO && t.2 == 80).collect();
    assert!(loop_threads.iter().any(|t| t.3 == "1"), "no SCHED_FIFO 80 thread pinned to CPU 1 in the daemon: {:?}", threads(&c, daemon));
    let status = c.ok(&["cat", &format!("/proc/{daemon}/status")]);
    assert!(status_kb(&status, "VmLck:") >= status_kb(&status, "VmRSS:"), "the daemon's memory is not all locked:\n{status}");
    let sim_threads = threads(&c, sim);
    assert!(
        sim_threads.iter().any(|t| t.1 == SCHED_FIFO && t.2 == 70 && t.3 == "1"),
        "the simulator serves SCHED_FIFO 70 on CPU 1: {sim_threads:?}"
    );
    let sim_log = c.journal("galfenol-plant-sim", Some(&cursor));
    assert!(!sim_log.contains("degraded"), "the hardened simulator runs degraded:\n{sim_log}");
    let status = c.ok(&["cat", &format!("/proc/{sim}/status")]);
    assert!(status_kb(&status, "VmLck:") >= status_kb(&status, "VmRSS:"), "the simulator's memory is not all locked:\n{status}");

    // journalctl -u galfenold shows the daemon's own log.
    let all = c.journal("galfenold", None);
    assert!(all.contains("bus up") && all.contains("cpu_dma_latency"), "journalctl -u galfenold:\n{all}");

    // A parameter set, saved in the state directory; runs.csv there too.
    let set = galfenol(&c, &["set", "controller.dob.bandwidth_hz=450"]);
    assert!(set.contains("generation 1"), "galfenol set:\n{set}");
    let saved = c.ok(&["cat", "/var/lib/galfenol/parameters.toml"]);
    assert!(saved.contains("bandwidth_hz = 450"), "the parameter file in the state directory:\n{saved}");
    let before_kill = c.poll("a row in /var/lib/galfenol/runs.csv", |c| {
        let rows = runs_rows(c);
        (!rows.is_empty()).then_some(rows)
    });

    // kill -9: restarted, the parameter file intact and loaded, runs.csv still whole.
    // The shell's kill: minbase has no procps (/bin/kill).
    c.ok(&["sh", "-c", &format!("kill -9 {daemon}")]);
    let daemon = c.active_pid("galfenold", Some(daemon));
    assert_eq!(c.ok(&["cat", "/var/lib/galfenol/parameters.toml"]), saved, "the parameter file survives kill -9");
    let params = galfenol(&c, &["params"]);
    assert!(params.contains("bandwidth_hz = 450"), "the restarted daemon loaded the saved set:\n{params}");
    let header = c.ok(&["head", "-n", "1", "/var/lib/galfenol/runs.csv"]);
    let columns = header.trim().split(',').count();
    let after_kill = c.poll("a new row in runs.csv after the restart", |c| {
        let rows = runs_rows(c);
        // Appended across the restart: the rows before the kill, then the new run's.
        (rows.len() > before_kill.len()).then_some(rows)
    });
    assert_eq!(after_kill[..before_kill.len()], before_kill[..], "the rows before kill -9 are kept, in order");
    assert!(after_kill.iter().all(|r| r.split(',').count() == columns), "runs.csv has a torn row:\n{after_kill:?}");
    eprintln!("runs.csv: {} row(s) before kill -9, {} after the restart", before_kill.len(), after_kill.len());

    // kill -STOP: no more watchdog pings; systemd restarts it (WatchdogSec=5).
    let restarts: u32 = c.property("galfenold", "NRestarts").parse().unwrap();
    let cursor = c.cursor();
    c.ok(&["sh", "-c", &format!("kill -STOP {daemon}")]);
    let daemon = c.active_pid("galfenold", Some(daemon));
    assert!(c.property("galfenold", "NRestarts").parse::<u32>().unwrap() > restarts, "the watchdog restart is counted");
    let log = c.journal("galfenold", Some(&cursor));
    assert!(log.contains("Watchdog timeout") || log.contains("Failed with result 'watchdog'"), "restarted by the watchdog:\n{log}");

    // systemctl stop: the daemon ends its run with END_OF_RUN, which the simulator applies as
    // the safe state; its actuation timeout had nothing to do.
    let before = c.property("galfenol-plant-sim", "StatusText");
    let count = |status: &str, what: &str| -> u64 {
        status
            .split(&format!("{what}: "))
            .nth(1)
            .and_then(|t| t.split(|ch: char| !ch.is_ascii_digit()).next()?.parse().ok())
            .unwrap_or_else(|| panic!("no {what} in {status:?}"))
    };
    c.ok(&["systemctl", "stop", "galfenold"]);
    assert_eq!(c.property("galfenold", "ActiveState"), "inactive");
    let after = c.poll("the simulator to report the safe state after the stop", |c| {
        let s = c.property("galfenol-plant-sim", "StatusText");
        (s.contains("output: the safe state (0 V)") && count(&s, "runs ended") > count(&before, "runs ended")).then_some(s)
    });
    // The timeout would also have applied 0 V, later: the same count of timeouts a moment on.
    std::thread::sleep(Duration::from_millis(500));
    let settled = c.property("galfenol-plant-sim", "StatusText");
    assert_eq!(count(&settled, "safe-state timeouts"), count(&after, "safe-state timeouts"), "{after} → {settled}");
    assert_eq!(
        count(&after, "safe-state timeouts"),
        count(&before, "safe-state timeouts"),
        "the safe state came from END_OF_RUN: {before} → {after}"
    );
    let _ = daemon;
}
