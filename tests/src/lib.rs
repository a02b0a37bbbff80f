//! Shared helpers of the end-to-end tests: where the repository and the built binaries are,
//! unique instance names, child processes that never outlive a test, and what iceoryx2 services
//! an instance still has.
//!
//! Test support only; never shipped.

pub mod disk;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().expect("repository root")
}

/// A file of the repository.
pub fn repo_file(relative: &str) -> PathBuf {
    repo_root().join(relative)
}

/// Load a shipped config after replacing text in it (to derive variants, e.g. the nominal twin).
pub fn config_variant(relative: &str, replacements: &[(&str, &str)]) -> galfenol_settings::Config {
    let text = config_variant_text(relative, replacements);
    galfenol_settings::parse(Path::new(relative), &text).expect("variant config is valid")
}

/// The text of a shipped config with replacements applied.
pub fn config_variant_text(relative: &str, replacements: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(repo_file(relative)).expect("shipped config");
    for (from, to) in replacements {
        assert!(text.contains(from), "test bug: `{from}` not in {relative}");
        text = text.replace(from, to);
    }
    text
}

/// A built binary of the workspace (beside this test executable's `deps/` directory).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(Path::parent).expect("target profile directory");
    let path = dir.join(name);
    assert!(path.exists(), "{} is not built: run `cargo build --release --bins` first (scripts/test does)", path.display());
    path
}

/// An instance name no other test (or deployment) uses.
pub fn unique_instance(tag: &str) -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    format!("t-{tag}-{}-{}", std::process::id(), NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
}

/// A child process killed when dropped (a failing test leaves nothing running).
pub struct Proc {
    child: Option<Child>,
    pub name: String,
}

impl Proc {
    pub fn spawn(name: &str, cmd: &mut Command) -> Self {
        let child = cmd.spawn().unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        Self { child: Some(child), name: name.to_owned() }
    }

    /// Take charge of an already spawned child.
    pub fn from_child(name: &str, child: Child) -> Self {
        Self { child: Some(child), name: name.to_owned() }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().expect("running").id() as i32
    }

    pub fn child(&mut self) -> &mut Child {
        self.child.as_mut().expect("running")
    }

    /// Whether it has not exited yet. It only peeks (waitid with WNOWAIT): a later [`Proc::wait`]
    /// still gets the exit status.
    pub fn is_running(&self) -> bool {
        // SAFETY: waitid(2) on our own child; WNOWAIT leaves it waitable.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        let r = unsafe { libc::waitid(libc::P_PID, self.pid() as libc::id_t, &mut info, libc::WEXITED | libc::WNOHANG | libc::WNOWAIT) };
        r == 0 && unsafe { info.si_pid() } == 0
    }

    pub fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.pid(), signal) };
    }

    /// Wait at most `timeout` (a watchdog, not a timing assertion); panics if it does not exit.
    pub fn wait(mut self, timeout: Duration) -> ExitStatus {
        let mut child = self.child.take().expect("running");
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                return s;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!("{} did not exit within {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn wait_with_output(mut self, timeout: Duration) -> std::process::Output {
        let child = self.child.take().expect("running");
        let (tx, rx) = std::sync::mpsc::channel();
        let pid = child.id() as i32;
        std::thread::spawn(move || {
            let _ = tx.send(child.wait_with_output());
        });
        match rx.recv_timeout(timeout) {
            Ok(out) => out.expect("wait_with_output"),
            Err(_) => {
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(pid, libc::SIGKILL) };
                panic!("{} did not exit within {timeout:?}", self.name)
            }
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The plant simulator on `instance` with extra arguments; returns once it printed "ready". Its
/// log goes to this process's stderr.
pub fn start_plant_sim(config: &Path, instance: &str, extra: &[&str]) -> Proc {
    start_plant_sim_logging_to(config, instance, extra, std::process::Stdio::inherit())
}

/// [`start_plant_sim`] with its log (stderr) sent to `log`.
pub fn start_plant_sim_logging_to(config: &Path, instance: &str, extra: &[&str], log: std::process::Stdio) -> Proc {
    start_until_ready(
        "galfenol-plant-sim",
        Command::new(bin("galfenol-plant-sim"))
            .args(["--config", config.to_str().unwrap(), "--instance", instance])
            .args(extra)
            .stderr(log),
    )
}

/// Spawn an I/O process (its stdout is taken) and return once its first line says "ready".
pub fn start_until_ready(name: &str, cmd: &mut Command) -> Proc {
    use std::io::BufRead;
    let mut p = Proc::spawn(name, cmd.stdout(std::process::Stdio::piped()));
    let stdout = p.child().stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut lines = std::io::BufReader::new(stdout).lines();
        let _ = tx.send(lines.next().and_then(Result::ok).unwrap_or_default());
        for _ in lines {}
    });
    let line = rx.recv_timeout(Duration::from_secs(20)).unwrap_or_else(|_| panic!("{name}: no ready line"));
    assert!(line.contains("ready"), "{name}: unexpected first line: {line}");
    p
}

/// `galfenold --config CONFIG --instance INSTANCE ARGS…`, output discarded.
pub fn start_daemon(config: &Path, instance: &str, args: &[&str]) -> Proc {
    Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", instance])
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    )
}

/// Names of the iceoryx2 services that still exist for `instance`.
pub fn services_of(instance: &str) -> Vec<String> {
    use iceoryx2::prelude::*;
    let prefix = format!("galfenol/{instance}/");
    let mut names = Vec::new();
    ipc::Service::list(&galfenol_bus::ports::iceoryx_config().expect("iceoryx2 configuration"), |s| {
        let name = s.static_details.name().to_string();
        if name.starts_with(&prefix) {
            names.push(name);
        }
        CallbackProgression::Continue
    })
    .expect("listing iceoryx2 services");
    names
}

/// Every file of `dir` (not recursive) as (name, bytes), sorted by name: for byte-for-byte comparisons.
pub fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| {
            let e = e.unwrap();
            (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap())
        })
        .collect();
    v.sort();
    v
}

/// Rows of a CSV file as header → value maps.
pub fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_owned).collect();
    r.records().map(|rec| header.iter().cloned().zip(rec.unwrap().iter().map(str::to_owned)).collect()).collect()
}

/// Held by every test that runs real-time (SCHED_FIFO) processes or spinners: one machine-wide
/// lock (`flock` on a file in the temp directory), so that no two such runs share the loop's CPU,
/// whichever test binary, thread or checkout they come from. Dropping it releases the lock.
pub struct RealtimeLock {
    _file: std::fs::File,
}

/// Take the machine-wide real-time lock, waiting for whoever holds it.
pub fn realtime_lock() -> RealtimeLock {
    use std::os::fd::AsRawFd;
    let path = std::env::temp_dir().join("galfenol-tests-realtime.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    loop {
        // SAFETY: flock(2) on a descriptor we own; it blocks until the lock is ours.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } == 0 {
            return RealtimeLock { _file: file };
        }
        let e = std::io::Error::last_os_error();
        assert_eq!(e.kind(), std::io::ErrorKind::Interrupted, "flock {}: {e}", path.display());
    }
}

/// A scenario with the wall-clock I/O side (the `galfenol-io` contract and the simulator's twin
/// device) in simulated time: every release exactly on the grid, each actuation published
/// `publish_after_ns` after its release, samples taken at the configured ADC offset. What the
/// real-time processes do on a machine with no jitter; the trace has the experiment's rows.
pub fn wall_clock_run(
    config: &galfenol_settings::Config,
    scenario: &galfenol_settings::Scenario,
    law: galfenol_control::ControlLawParams,
    publish_after_ns: u64,
) -> Vec<galfenol_trace::TraceRow> {
    use galfenol_bus::{Actuation, ActuationFlags, SensorSample};
    use galfenol_io::{CommandCeiling, Contract, Device};
    let run_id = config.scenarios.iter().position(|s| s.name == scenario.name).expect("scenario of this config") as u32;
    let opts = galfenol_io::ServeOptions::from_config(config, "test", config.plant_sim.command_ceiling_v).expect("a validated ceiling");
    let period_ns = opts.timing.period_ns;
    let mut device = galfenol_plant_sim::TwinDevice::new(config.clone(), None, false);
    let mut contract = Contract::new(opts.timing, CommandCeiling::new(opts.command_ceiling_v).expect("a validated ceiling"), &[]);
    let mut law = galfenol_control::ControlLaw::new(scenario.law_params(law), scenario.reference.clone()).expect("law");
    let mut samples: Vec<SensorSample> = Vec::new();
    let arm = Actuation::new(run_id, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE);
    let first_release_ns = 1_000_000;
    contract.on_actuation(&arm, first_release_ns - period_ns, &mut device, &mut |s| samples.push(s)).expect("ARM");
    let mut rows = Vec::with_capacity(scenario.ticks as usize);
    for k in 0..scenario.ticks {
        let release_ns = first_release_ns + k * period_ns;
        contract.on_time(release_ns, &mut device, &mut |s| samples.push(s));
        let s = *samples.iter().rev().find(|s| s.sequence == k).expect("the sample of each tick is there at its release");
        let out = law.step(k, s.displacement_m);
        let mut a = Actuation::new(run_id, k, release_ns, out.command_v, 0);
        a.published_ns = release_ns + publish_after_ns;
        contract.on_actuation(&a, a.published_ns, &mut device, &mut |s| samples.push(s)).expect("actuation");
        rows.push(galfenol_trace::TraceRow {
            t_s: k as f64 * law.params().sample_period_s,
            signals: galfenol_trace::signals_of(&out, s.displacement_m, s.true_displacement_m, s.current_a),
            clamped: out.clamped,
        });
        if samples.len() > 64 {
            samples.drain(..32);
        }
    }
    let _ = device.sample_flags();
    rows
}

/// Check a daemon's log against its `faults` count: every fault is logged as it begins
/// ("FAULT:") and explained as it ends (`explained=…`), and no explanation is `unexplained`
/// (a fault without evidence that the I/O side could not run fails the test). Returns the
/// explanation lines.
pub fn assert_faults_explained(log: &str, faults: u64) -> Vec<String> {
    let begun = log.lines().filter(|l| l.contains("FAULT:")).count() as u64;
    let ended: Vec<String> = log.lines().filter(|l| l.contains(" explained=")).map(str::to_owned).collect();
    assert_eq!(begun, faults, "every fault is logged as it begins:\n{log}");
    assert_eq!(ended.len() as u64, faults, "every fault is explained as it ends:\n{}", ended.join("\n"));
    let unexplained: Vec<&String> = ended.iter().filter(|l| l.contains("explained=unexplained")).collect();
    assert!(unexplained.is_empty(), "faults without evidence that the I/O side could not run: {unexplained:?}");
    ended
}

/// A live-tuning client on the bus, as `galfenol set` is, without a process per request (for the
/// race test and the bench).
pub struct TuneClient {
    _node: iceoryx2::prelude::Node<galfenol_bus::ports::Ipc>,
    publisher: iceoryx2::port::publisher::Publisher<galfenol_bus::ports::Ipc, galfenol_bus::params::ParamRequest, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<galfenol_bus::ports::Ipc, galfenol_bus::params::ParamReply, ()>,
    client: u64,
    next: u64,
}

/// A reply: status, generation, the tick it took effect at (`NO_TICK`: none), request → reply.
pub type TuneReply = (u32, u64, u64, Duration);

impl TuneClient {
    /// Attach to the daemon of `instance` (it must be running); `client` tells request ids apart.
    pub fn attach(instance: &str, client: u64) -> Self {
        let names = galfenol_bus::ServiceNames::new(instance).unwrap();
        let node = galfenol_bus::ports::node("tune-client").unwrap();
        let (requests, replies) =
            galfenol_bus::params::param_services_existing(&node, &names).unwrap().expect("the daemon's tuning services");
        let publisher = requests.publisher_builder().create().unwrap();
        let subscriber = replies.subscriber_builder().create().unwrap();
        Self { _node: node, publisher, subscriber, client, next: 0 }
    }

    /// Send `KEY=VALUE` lines and wait for the reply (a watchdog of 30 s, not a timing assertion).
    pub fn set(&mut self, text: &str) -> TuneReply {
        self.try_set(text, Duration::from_secs(30)).expect("no reply to a parameter request in 30 s")
    }

    /// [`Self::set`], giving up after `wait` (the daemon may be gone).
    pub fn try_set(&mut self, text: &str, wait: Duration) -> Option<TuneReply> {
        use galfenol_bus::params::{ParamOp, ParamRequest};
        let request_id = (self.client << 32) | self.next;
        self.next += 1;
        let r = ParamRequest::boxed(ParamOp::SET, request_id, text, "");
        let sent = Instant::now();
        self.publisher.send_copy(*r).unwrap();
        loop {
            if let Ok(Some(reply)) = self.subscriber.receive()
                && reply.request_id == request_id
            {
                return Some((reply.status, reply.generation, reply.applied_at_tick, sent.elapsed()));
            }
            if sent.elapsed() >= wait {
                return None;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// A field of `/proc/<pid>/status` in KiB ("VmRSS", "RssAnon", "VmLck"); None if the process or
/// the field is gone.
pub fn proc_status_kib(pid: i32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(&format!("{field}:")))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// A raw parameter request, byte for byte what another process may send (no check on this side).
#[derive(Debug, Clone, PartialEq)]
pub struct RawParamRequest {
    pub protocol_version: u32,
    pub op: u32,
    pub fade_ms: f64,
    pub at_tick: u64,
    /// The `len` field as sent (it may claim more than the bytes given, or more than the field).
    pub len: u32,
    /// The bytes of the text field (at most `PARAM_TEXT_BYTES` are sent).
    pub text: Vec<u8>,
}

impl TuneClient {
    /// Send `raw` as it is and wait at most `wait` for its reply: (status, reply text).
    pub fn try_raw(&mut self, raw: &RawParamRequest, wait: Duration) -> Option<(u32, String)> {
        use galfenol_bus::params::{PARAM_TEXT_BYTES, ParamRequest, VIA_BYTES, get_text};
        let request_id = (self.client << 32) | self.next;
        self.next += 1;
        let mut r = Box::new(ParamRequest {
            protocol_version: raw.protocol_version,
            op: raw.op,
            request_id,
            client_pid: std::process::id(),
            client_uid: 0,
            fade_ms: raw.fade_ms,
            at_tick: raw.at_tick,
            len: raw.len,
            via_len: 0,
            via: [0; VIA_BYTES],
            text: [0; PARAM_TEXT_BYTES],
        });
        let n = raw.text.len().min(PARAM_TEXT_BYTES);
        r.text[..n].copy_from_slice(&raw.text[..n]);
        let sent = Instant::now();
        self.publisher.send_copy(*r).ok()?;
        loop {
            if let Ok(Some(reply)) = self.subscriber.receive()
                && reply.request_id == request_id
            {
                let text = get_text(&reply.text, reply.len).map_or_else(|e| format!("(reply text: {e})"), str::to_owned);
                return Some((reply.status, text));
            }
            if sent.elapsed() >= wait {
                return None;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// A variant of the lab configuration (`config/default.toml` with `replacements`) written to
/// `dir/config.toml`; returns its path.
pub fn lab_variant(dir: &Path, replacements: &[(&str, &str)]) -> PathBuf {
    let path = dir.join("config.toml");
    std::fs::write(&path, config_variant_text("config/default.toml", replacements)).unwrap();
    path
}

/// `galfenold --config CONFIG --instance INSTANCE --trace-dir TRACE_DIR ARGS…`, its output piped.
pub fn daemon_tracing(config: &Path, instance: &str, trace_dir: &Path, args: &[&str]) -> Proc {
    Proc::spawn(
        "galfenold",
        Command::new(bin("galfenold"))
            .args(["--config", config.to_str().unwrap(), "--instance", instance, "--trace-dir", trace_dir.to_str().unwrap()])
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    )
}

/// A whole-number column of a CSV row (`runs.csv`), or a panic naming it.
pub fn row_u64(row: &std::collections::HashMap<String, String>, key: &str) -> u64 {
    row[key].parse().unwrap_or_else(|_| panic!("{key} = {:?}", row[key]))
}
