//! The chaos soak (`galfenol chaos`): a seeded schedule of faults against a real-time daemon and
//! simulator started here as real processes. The I/O process killed and restarted, stopped for
//! times shorter and longer than the timeouts, bad samples of every kind the simulator injects,
//! clients killed and stopped, a tuning flood, valid and invalid parameter sets, a recorder on a
//! full tmpfs, CPU hogs on every CPU.
//!
//! For each fault it judges from what the processes report: the daemon's published trace,
//! checked tick by tick by the [`referee`]; its log's explanations; `runs.csv`; and
//! `/proc/<pid>/status`. Each fault must end in the safe state on the tick its rule says, the
//! daemon must stay up, every gap in the tick numbers must be counted, and the daemon's private
//! memory must stay within its budget. The verdict counts ticks and faults, never wall time;
//! wall-clock limits here only guard against a hang.
//!
//! Starts and stops every process it uses and leaves nothing running; never runs anything at
//! SCHED_FIFO besides the daemon and the simulator, whose own configuration says so.

pub mod referee;
pub mod report;
pub mod schedule;

use crate::exit::BadInput;
use crate::launch::{Guarded, sibling};
use anyhow::{Context, bail};
use galfenol_bus::params::{ParamOp, ParamReply, ParamRequest, ParamStatus};
use galfenol_bus::ports::Ipc;
use galfenol_bus::telemetry::{FaultCause, RejectReason, StatusFlags, TraceFlags, unpack_events};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use referee::{Referee, Rules, Tick};
use report::{DaemonFault, FaultResult, Summary};
use schedule::{Budget, Client, Fault, Kind, SampleFault};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The daemon's private memory may grow this much from the start of the schedule to its end, KiB
/// (the soak's budget is 512 KiB over passes without tuning; accepted parameter sets add history).
pub const RSS_ANON_BUDGET_KIB: u64 = 1024;

/// The name of the scenario the soak runs (one run for the whole schedule).
pub const SCENARIO: &str = "chaos";

/// A hang guard: no single wait of the soak lasts longer.
/// The most releases the daemon may have skipped before an injection: its samples appear up to
/// this many ticks earlier in the trace. Each restart of the I/O process costs a few dozen to a
/// few hundred, and they add up over a long soak (past 2 000 in a 600 s one); the injection is the
/// latest run of its kind before the planned tick, so the slack may exceed the spacing of two
/// injections (3 600 ticks at 10 kHz).
const SKIP_SLACK_TICKS: u64 = 20_000;

const WATCHDOG: Duration = Duration::from_secs(30);

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    pub config: PathBuf,
    pub instance: String,
    pub seed: u64,
    pub budget: Budget,
    /// Logs, `runs.csv`, `chaos.csv` and `chaos-summary.csv` go here.
    pub out: PathBuf,
    /// Keep the daemon's per-tick trace CSV (large: 10 000 rows a second).
    pub keep_trace: bool,
}

/// What came out.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub results: Vec<FaultResult>,
    pub summary: Summary,
    pub period_s: f64,
    pub max_misses: u32,
    pub max_bad: u32,
}

impl Outcome {
    pub fn passed(&self) -> bool {
        self.summary.passed(&self.results)
    }
}

/// The following-error bound of the soak's copy of the configuration, µm, when the file's is
/// tighter: the soak's valid parameter sets switch controllers and DOB bandwidths at random, also
/// while the stage catches up after an injected I/O loss. There the lab files' 1 µm is crossed (a
/// hob → hobdob switch 285 ms after a resume reached 1.007 µm), the fault latches until an
/// operator clears it, and the rest of the schedule would run against a loop held at 0 V. The
/// following-error fault is `tests/tests/control_faults.rs`'s subject, not the soak's.
pub const SOAK_TRACKING_ERROR_UM: f64 = 5.0;

/// And the clamp fault's bound, ticks (100 ms at 10 kHz), for the same reason: a stage catching up
/// after a 0.3 s stop held the command at the limit for 100 ticks 70 ms after the resume (the lab
/// files' `max_clamped_ticks`), and the fault latched.
pub const SOAK_MAX_CLAMPED_TICKS: i64 = 1000;

/// The configuration's text with one scenario appended: the first scenario's reference and twin,
/// long enough for the whole schedule; the following error bounded at [`SOAK_TRACKING_ERROR_UM`]
/// and the clamp at [`SOAK_MAX_CLAMPED_TICKS`] at least.
pub fn soak_config_text(text: &str, duration_s: f64) -> Result<String, String> {
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e| format!("not valid TOML: {e}"))?;
    if let Some(daemon) = doc.get_mut("daemon").and_then(|d| d.as_table_like_mut()) {
        let bound = daemon.get("max_tracking_error_um").and_then(|v| v.as_float()).unwrap_or(0.0);
        if bound < SOAK_TRACKING_ERROR_UM {
            daemon.insert("max_tracking_error_um", toml_edit::value(SOAK_TRACKING_ERROR_UM));
        }
        let clamped = daemon.get("max_clamped_ticks").and_then(|v| v.as_integer()).unwrap_or(0);
        if clamped < SOAK_MAX_CLAMPED_TICKS {
            daemon.insert("max_clamped_ticks", toml_edit::value(SOAK_MAX_CLAMPED_TICKS));
        }
    }
    let scenarios = doc.get_mut("scenario").and_then(|s| s.as_array_of_tables_mut()).ok_or("no [[scenario]] to take the reference from")?;
    if scenarios.iter().any(|s| s.get("name").and_then(|n| n.as_str()) == Some(SCENARIO)) {
        return Err(format!("it already has a scenario named \"{SCENARIO}\""));
    }
    let mut soak = scenarios.get(0).ok_or("no [[scenario]] to take the reference from")?.clone();
    let fade_in_s = soak.get("fade_in_s").and_then(|v| v.as_float()).unwrap_or(0.0);
    soak["name"] = toml_edit::value(SCENARIO);
    soak["duration_s"] = toml_edit::value(duration_s);
    let mut window = toml_edit::Array::new();
    window.push(fade_in_s.max(0.0));
    window.push(duration_s);
    soak["error_window_s"] = toml_edit::value(window);
    scenarios.push(soak);
    Ok(doc.to_string())
}

/// A field of `/proc/<pid>/status` in KiB.
fn status_kib(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(&format!("{field}:")))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a child of ours.
    unsafe { libc::kill(pid as i32, sig) };
}

/// What the telemetry reader shares with the schedule.
#[derive(Default)]
struct Seen {
    referee: Option<Referee>,
    /// Flags and counters of the newest status snapshot.
    status_flags: u32,
    counters: Option<galfenol_bus::telemetry::Counters>,
    batches_lost: u64,
}

struct Shared {
    seen: Mutex<Seen>,
    stop: AtomicBool,
}

impl Shared {
    fn with<T>(&self, f: impl FnOnce(&mut Referee) -> T) -> T {
        let mut s = self.seen.lock().expect("telemetry reader");
        f(s.referee.as_mut().expect("referee"))
    }

    fn last_sequence(&self) -> Option<u64> {
        self.with(|r| r.last_sequence)
    }
}

/// Read the trace and status of `instance` until told to stop, feeding the referee. Runs at
/// nice −15 (it is the measuring instrument; the CPU hogs run at nice 0).
fn read_telemetry(instance: String, shared: Arc<Shared>, attached: std::sync::mpsc::Sender<anyhow::Result<()>>) {
    // SAFETY: setpriority(2) on this thread (Linux: a thread id is a process id for it).
    unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, -15) };
    let deadline = Instant::now() + WATCHDOG;
    let mut client = loop {
        match crate::telemetry::Client::attach(&instance, "galfenol-chaos") {
            Ok(Some(c)) => break c,
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            Ok(None) => {
                let _ = attached.send(Err(anyhow::anyhow!("the daemon did not publish telemetry on \"{instance}\" within {WATCHDOG:?}")));
                return;
            }
            Err(e) => {
                let _ = attached.send(Err(e));
                return;
            }
        }
    };
    let _ = attached.send(Ok(()));
    let mut dropped_total = 0;
    while !shared.stop.load(Ordering::Acquire) {
        let mut seen = shared.seen.lock().expect("telemetry reader");
        let Seen { referee, status_flags, counters, batches_lost } = &mut *seen;
        let referee = referee.as_mut().expect("referee");
        let r = client.poll(
            |s, _| {
                *status_flags = s.flags;
                *counters = Some(s.counters);
            },
            |b, lost| {
                if lost > 0 {
                    *batches_lost += lost;
                    referee.client_lost();
                }
                if b.records_dropped_total > dropped_total {
                    dropped_total = b.records_dropped_total;
                    referee.daemon_dropped();
                }
                for s in &b.samples[..b.count as usize] {
                    referee.tick(Tick { sequence: s.sequence, flags: s.flags, events: s.events, command_v: s.signals.command_v });
                }
            },
        );
        drop(seen);
        if let Err(e) = r {
            eprintln!("chaos: reading telemetry: {e:#}");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// All of `pipe`, read on a thread of its own (a child blocked on a full pipe never exits).
fn read_in_background(pipe: Option<std::process::ChildStderr>) -> std::sync::mpsc::Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut text = String::new();
        if let Some(mut p) = pipe {
            let _ = std::io::Read::read_to_string(&mut p, &mut text);
        }
        let _ = tx.send(text);
    });
    rx
}

/// A tuning client on the bus (as `galfenol set` is), for the flood and the parameter sets.
struct Tuner {
    _node: iceoryx2::prelude::Node<Ipc>,
    publisher: Publisher<Ipc, ParamRequest, ()>,
    subscriber: Subscriber<Ipc, ParamReply, ()>,
    next: u64,
}

impl Tuner {
    fn attach(instance: &str) -> anyhow::Result<Self> {
        let names = galfenol_bus::ServiceNames::new(instance)?;
        let node = galfenol_bus::ports::node("galfenol-chaos-tuning")?;
        let (requests, replies) =
            galfenol_bus::params::param_services_existing(&node, &names)?.context("the daemon has no tuning service")?;
        let publisher = requests.publisher_builder().create().map_err(|e| anyhow::anyhow!("tuning requests: {e}"))?;
        let subscriber = replies.subscriber_builder().create().map_err(|e| anyhow::anyhow!("tuning replies: {e}"))?;
        Ok(Self { _node: node, publisher, subscriber, next: 1 })
    }

    /// Send one request; returns its id.
    fn send(&mut self, op: u32, text: &str) -> anyhow::Result<u64> {
        let id = (u64::from(std::process::id()) << 32) | self.next;
        self.next += 1;
        let r = ParamRequest::boxed(op, id, text, "");
        self.publisher.send_copy(*r).map_err(|e| anyhow::anyhow!("sending a tuning request: {e}"))?;
        Ok(id)
    }

    /// Replies received so far: (request id, status, text).
    fn replies(&mut self) -> Vec<(u64, u32, String)> {
        let mut out = Vec::new();
        while let Ok(Some(r)) = self.subscriber.receive() {
            let text = galfenol_bus::params::get_text(&r.text, r.len).unwrap_or("(not UTF-8)").to_owned();
            out.push((r.request_id, r.status, text));
        }
        out
    }

    /// Send and wait for the reply (None: none within `wait`).
    fn ask(&mut self, op: u32, text: &str, wait: Duration) -> anyhow::Result<Option<(u32, String)>> {
        let id = self.send(op, text)?;
        let deadline = Instant::now() + wait;
        while Instant::now() < deadline {
            if let Some((_, status, text)) = self.replies().into_iter().find(|r| r.0 == id) {
                return Ok(Some((status, text)));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(None)
    }
}

/// A tmpfs mounted for the full-disk fault, unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size_kib: u64) -> Result<Self, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size_kib}k,mode=0700"), "galfenol-chaos"])
            .arg(dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !out.status.success() {
            return Err(format!("mount -t tmpfs (needs root): {}", String::from_utf8_lossy(&out.stderr).trim()));
        }
        Ok(Self(dir.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// Busy threads on every CPU of this process's mask (normal scheduler, nice 0), until dropped.
struct Hogs {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Hogs {
    fn start(threads_per_cpu: u32) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for cpu in galfenol_rt::system::available_cpus() {
            for _ in 0..threads_per_cpu {
                let stop = Arc::clone(&stop);
                threads.push(std::thread::spawn(move || {
                    // SAFETY: a zeroed cpu_set_t with one CPU set, for this thread only.
                    unsafe {
                        let mut set: libc::cpu_set_t = std::mem::zeroed();
                        libc::CPU_SET(cpu, &mut set);
                        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                        libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, 0);
                    }
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                    }
                }));
            }
        }
        Self { stop, threads }
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The processes and files of one soak.
struct Soak {
    opts: Options,
    config_path: PathBuf,
    config: galfenol_settings::Config,
    period_s: f64,
    rules: Rules,
    shared: Arc<Shared>,
    daemon: Option<Guarded>,
    daemon_pid: u32,
    sim: Option<Guarded>,
    sims_started: u32,
    tuner: Option<Tuner>,
    rss_peak_kib: u64,
}

/// A fault's window and its kind-specific findings, before the whole run's analysis.
struct Pending {
    index: usize,
    fault: Fault,
    injected: bool,
    from: u64,
    to: u64,
    /// For bad samples: (first tick, count) injected.
    injection: Option<(u64, u32)>,
    watch: Option<usize>,
    failures: Vec<String>,
    notes: Vec<String>,
}

impl Soak {
    fn galfenol(&self) -> anyhow::Result<Command> {
        let mut c = Command::new(std::env::current_exe().context("locating the galfenol executable")?);
        c.stdin(Stdio::null());
        Ok(c)
    }

    fn start_sim(&mut self, inject: &[String]) -> anyhow::Result<()> {
        let log_path = self.opts.out.join(format!("sim-{}.log", self.sims_started));
        self.sims_started += 1;
        let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
        let mut cmd = Command::new(sibling("galfenol-plant-sim")?);
        cmd.arg("--config").arg(&self.config_path).args(["--instance", &self.opts.instance]);
        for i in inject {
            cmd.args(["--inject", i]);
        }
        let mut sim = Guarded::spawn("galfenol-plant-sim", cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(log))?;
        let stdout = sim.child().stdout.take().context("simulator stdout")?;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            let _ = tx.send(lines.next().and_then(Result::ok).is_some_and(|l| l.contains("ready")));
            for _ in lines {}
        });
        match rx.recv_timeout(WATCHDOG) {
            Ok(true) => {
                self.sim = Some(sim);
                Ok(())
            }
            _ => bail!("galfenol-plant-sim was not ready within {WATCHDOG:?} (its log: {})", log_path.display()),
        }
    }

    fn sim_pid(&mut self) -> Option<u32> {
        self.sim.as_mut().map(|s| s.child().id())
    }

    fn daemon_alive(&mut self) -> bool {
        self.daemon.as_mut().is_some_and(|d| matches!(d.child().try_wait(), Ok(None)))
    }

    fn sample_rss(&mut self) -> Option<u64> {
        let kib = status_kib(self.daemon_pid, "RssAnon")?;
        self.rss_peak_kib = self.rss_peak_kib.max(kib);
        Some(kib)
    }

    /// Wait until the trace reaches tick `k` (a watchdog guards a daemon that stopped publishing).
    fn wait_for_tick(&self, k: u64) -> anyhow::Result<()> {
        let deadline = Instant::now()
            + WATCHDOG
            + Duration::from_secs_f64(k.saturating_sub(self.shared.last_sequence().unwrap_or(0)) as f64 * self.period_s);
        while self.shared.last_sequence().unwrap_or(0) < k {
            if Instant::now() > deadline {
                bail!("the daemon's trace did not reach tick {k} (hang guard)");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }

    /// Wait until the daemon is out of fault for `quiet` ticks in a row; returns the last tick seen,
    /// or why not (a hang guard).
    fn settle(&self) -> Result<u64, String> {
        let quiet = u64::from(self.rules.recovery_ticks) + (self.config.daemon.resume_ramp_ns as f64 / 1e9 / self.period_s) as u64 + 2000;
        let deadline = Instant::now() + WATCHDOG;
        loop {
            let (last, fault_end, in_fault) = {
                let seen = self.shared.seen.lock().expect("telemetry reader");
                let r = seen.referee.as_ref().expect("referee");
                let open = r.faults.last().is_some_and(|f| f.end.is_none());
                (r.last_sequence.unwrap_or(0), r.faults.last().and_then(|f| f.end), open || seen.status_flags & StatusFlags::FAULT != 0)
            };
            if !in_fault && fault_end.is_none_or(|e| last >= e + quiet) {
                return Ok(last);
            }
            if Instant::now() > deadline {
                return Err(format!("still in fault {WATCHDOG:?} after the fault (tick {last})"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn new_pending(&self, index: usize, fault: &Fault) -> Pending {
        let from = self.shared.last_sequence().unwrap_or(0);
        Pending {
            index,
            fault: fault.clone(),
            injected: true,
            from,
            to: from,
            injection: None,
            watch: None,
            failures: vec![],
            notes: vec![],
        }
    }

    fn finish(&mut self, p: &mut Pending) {
        match self.settle() {
            Ok(last) => p.to = last,
            Err(e) => {
                p.failures.push(e);
                p.to = self.shared.last_sequence().unwrap_or(p.from);
            }
        }
        if !self.daemon_alive() {
            p.failures.push("the daemon exited".into());
        }
        self.sample_rss();
    }

    /// An I/O kill, and the bad-sample faults the restarted process injects.
    fn io_kill(&mut self, index: usize, fault: &Fault, bad: &[(usize, Fault)]) -> anyhow::Result<Vec<Pending>> {
        let Fault::IoKill { down_ms } = fault else { unreachable!("an I/O kill") };
        let mut kill = self.new_pending(index, fault);
        if let Some(pid) = self.sim_pid() {
            signal(pid, libc::SIGKILL);
        }
        drop(self.sim.take());
        std::thread::sleep(Duration::from_millis(*down_ms));
        // The injections: far enough ahead that the new process has joined, recovered and ramped
        // up; spaced so that each fault is over before the next begins.
        let period_s = self.period_s;
        let ticks = move |s: f64| (s / period_s) as u64;
        let spacing = u64::from(self.rules.recovery_ticks) + ticks(self.config.daemon.resume_ramp_ns as f64 / 1e9) + ticks(0.3);
        let mut at = self.shared.last_sequence().unwrap_or(0) + ticks(1.0);
        let mut specs = Vec::new();
        let mut planned = Vec::new();
        for (i, f) in bad {
            let Fault::BadSamples { kind, count } = f else { unreachable!("bad samples") };
            specs.push(format!("{}@{at}x{count}", kind.name()));
            let mut p = self.new_pending(*i, f);
            p.injection = Some((at, *count));
            p.from = at.saturating_sub(1);
            p.to = at + u64::from(*count) + spacing - 1;
            // Samples are numbered by release, the trace by tick: releases skipped before the
            // injection put its samples up to that many ticks earlier in the trace.
            p.watch = Some(self.shared.with(|r| r.watch(at.saturating_sub(SKIP_SLACK_TICKS), at + u64::from(*count) + 1)));
            planned.push(p);
            at += u64::from(*count) + spacing;
        }
        self.start_sim(&specs)?;
        let joined = self.shared.last_sequence().unwrap_or(0);
        if let Some(first) = planned.first_mut()
            && joined + ticks(0.2) > first.injection.map_or(0, |i| i.0)
        {
            first.notes.push(format!("the new I/O process was ready at about tick {joined}, close to the injection"));
        }
        match planned.first() {
            Some(first) => {
                kill.to = first.from.saturating_sub(1);
                self.wait_for_tick(kill.to)?;
                if !self.daemon_alive() {
                    kill.failures.push("the daemon exited".into());
                }
            }
            None => self.finish(&mut kill),
        }
        let mut out = vec![kill];
        let n = planned.len();
        for (j, mut p) in planned.into_iter().enumerate() {
            self.wait_for_tick(p.to)?;
            if j + 1 == n {
                self.finish(&mut p);
            } else if !self.daemon_alive() {
                p.failures.push("the daemon exited".into());
            }
            out.push(p);
        }
        Ok(out)
    }

    fn io_stop(&mut self, index: usize, fault: &Fault) -> Pending {
        let Fault::IoStop { stop_us } = fault else { unreachable!("an I/O stop") };
        let mut p = self.new_pending(index, fault);
        match self.sim_pid() {
            Some(pid) => {
                signal(pid, libc::SIGSTOP);
                std::thread::sleep(Duration::from_micros(*stop_us));
                signal(pid, libc::SIGCONT);
            }
            None => {
                p.injected = false;
                p.notes.push("no I/O process to stop".into());
            }
        }
        self.finish(&mut p);
        p
    }

    /// Start a client, then kill or stop it.
    fn client(&mut self, index: usize, fault: &Fault) -> anyhow::Result<Pending> {
        let mut p = self.new_pending(index, fault);
        let (client, kill_after, stop) = match fault {
            Fault::ClientKill { client, after_ms } => (*client, *after_ms, None),
            Fault::ClientStop { client, stop_ms } => (*client, 50, Some(*stop_ms)),
            _ => unreachable!("a client fault"),
        };
        let prefix = self.opts.out.join(format!("client-{index}"));
        let mut cmd = self.galfenol()?;
        match client {
            Client::Monitor => cmd.args(["monitor", "--plain", "--instance", &self.opts.instance]),
            Client::Record => cmd.args(["record", "--instance", &self.opts.instance, "--out"]).arg(&prefix),
            Client::Params => cmd.args(["params", "--instance", &self.opts.instance]),
        };
        let mut child = Guarded::spawn("galfenol client", cmd.stdout(Stdio::null()).stderr(Stdio::piped()))?;
        let pid = child.child().id();
        // A params request is over in milliseconds: hit it while it runs.
        let after = if client == Client::Params { kill_after % 20 } else { kill_after };
        std::thread::sleep(Duration::from_millis(after));
        match stop {
            None => {
                signal(pid, libc::SIGKILL);
                let status = child.wait(WATCHDOG)?;
                p.notes.push(format!("galfenol {}: {status}", client.name()));
            }
            Some(ms) => {
                signal(pid, libc::SIGSTOP);
                std::thread::sleep(Duration::from_millis(ms));
                signal(pid, libc::SIGCONT);
                if client != Client::Params {
                    std::thread::sleep(Duration::from_millis(300));
                    signal(pid, libc::SIGTERM);
                }
                let said = read_in_background(child.child().stderr.take());
                let status = child.wait(WATCHDOG);
                let said = said.recv_timeout(Duration::from_secs(5)).ok();
                match status {
                    Ok(s) => p.notes.push(format!(
                        "galfenol {} after SIGCONT: {s}{}",
                        client.name(),
                        said.and_then(|t| t.lines().rfind(|l| !l.trim().is_empty()).map(|l| format!(", said \"{}\"", l.trim())))
                            .unwrap_or_default()
                    )),
                    Err(e) => p.failures.push(format!("galfenol {} did not stop after SIGCONT: {e:#}", client.name())),
                }
            }
        }
        for ext in ["csv", "hlog"] {
            let _ = std::fs::remove_file(prefix.with_extension(ext));
        }
        self.finish(&mut p);
        Ok(p)
    }

    fn tuner(&mut self) -> anyhow::Result<&mut Tuner> {
        if self.tuner.is_none() {
            self.tuner = Some(Tuner::attach(&self.opts.instance)?);
        }
        Ok(self.tuner.as_mut().expect("attached"))
    }

    fn flood(&mut self, index: usize, fault: &Fault) -> anyhow::Result<Pending> {
        let Fault::TuningFlood { per_s, duration_ms } = fault else { unreachable!("a flood") };
        let mut p = self.new_pending(index, fault);
        let seed = self.opts.seed;
        let tuner = self.tuner()?;
        let start = Instant::now();
        let (mut sent, mut replies, mut limited) = (0u64, 0u64, 0u64);
        let total = u64::from(*per_s) * duration_ms / 1000;
        while sent < total {
            let due = start + Duration::from_secs_f64(sent as f64 / f64::from(*per_s));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let text = format!("controller.dob.bandwidth_hz={}", 450 + (sent.wrapping_mul(7919) ^ seed) % 300);
            let op = if sent % 2 == 0 { ParamOp::GET } else { ParamOp::SET };
            tuner.send(op, if op == ParamOp::GET { "" } else { &text })?;
            sent += 1;
            for (_, status, text) in tuner.replies() {
                replies += 1;
                limited += u64::from(status == ParamStatus::REFUSED && text.contains("in a second"));
            }
        }
        // The service answers again once the flood is over (it may still refuse for the rest of
        // the second: asked again until answered, under the hang guard).
        let deadline = Instant::now() + WATCHDOG;
        let answered = loop {
            std::thread::sleep(Duration::from_millis(200));
            let late = tuner.replies();
            replies += late.len() as u64;
            match tuner.ask(ParamOp::GET, "", Duration::from_secs(2))? {
                Some((ParamStatus::APPLIED, _)) => break true,
                _ if Instant::now() > deadline => break false,
                _ => {}
            }
        };
        if !answered {
            p.failures.push(format!("the tuning service did not answer within {WATCHDOG:?} after the flood"));
        }
        p.notes.push(format!(
            "{sent} requests sent in {:.2} s, {replies} replies ({limited} over the rate limit)",
            start.elapsed().as_secs_f64()
        ));
        self.finish(&mut p);
        Ok(p)
    }

    fn param_sets(&mut self, index: usize, fault: &Fault) -> anyhow::Result<Pending> {
        let Fault::ParamSets { sets } = fault else { unreachable!("parameter sets") };
        let mut p = self.new_pending(index, fault);
        let (mut applied, mut refused) = (0, 0);
        for set in sets {
            // Busy, in fault or over the rate: the set is sent again (the reason is not the set's).
            let deadline = Instant::now() + WATCHDOG;
            let reply = loop {
                let r = self.tuner()?.ask(ParamOp::SET, &set.text, Duration::from_secs(5))?;
                let transient = |t: &str| t.starts_with("busy") || t.starts_with("in fault") || t.contains("in a second");
                match r {
                    Some((ParamStatus::REFUSED, t)) if transient(&t) && Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    other => break other,
                }
            };
            let one_line = set.text.replace('\n', " ");
            match reply {
                None => p.failures.push(format!("no reply to `{one_line}`")),
                Some((status, text)) => {
                    let accepted = status == ParamStatus::APPLIED
                        || status == ParamStatus::FOR_NEXT_RUN
                        || status == ParamStatus::APPLIED_NOT_PERSISTED;
                    if accepted {
                        applied += 1;
                    } else {
                        refused += 1;
                    }
                    if accepted != set.valid {
                        p.failures.push(format!(
                            "`{one_line}`: {} ({})",
                            if accepted { "accepted" } else { "refused" },
                            text.lines().next().unwrap_or("")
                        ));
                    }
                }
            }
        }
        p.notes.push(format!("{applied} applied, {refused} refused"));
        self.finish(&mut p);
        Ok(p)
    }

    fn full_disk(&mut self, index: usize, fault: &Fault) -> anyhow::Result<Pending> {
        let Fault::FullDisk { size_kib } = fault else { unreachable!("a full disk") };
        let mut p = self.new_pending(index, fault);
        let dir = self.opts.out.join(format!("full-{index}"));
        match Tmpfs::mount(&dir, *size_kib) {
            Err(e) => {
                p.injected = false;
                p.notes.push(e);
            }
            Ok(mount) => {
                let prefix = mount.0.join("rec");
                let mut cmd = self.galfenol()?;
                cmd.args(["record", "--instance", &self.opts.instance, "--duration-s", "5", "--out"]).arg(&prefix);
                let mut rec = Guarded::spawn("galfenol record", cmd.stdout(Stdio::null()).stderr(Stdio::piped()))?;
                let said = read_in_background(rec.child().stderr.take());
                match rec.wait(WATCHDOG) {
                    Ok(status) => {
                        let said = said.recv_timeout(Duration::from_secs(5)).unwrap_or_default();
                        let last = said.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("(nothing)").trim().to_owned();
                        p.notes.push(format!("recorder: {status}, said \"{last}\""));
                        if status.success() {
                            p.notes.push("the recorder exited 0 on a full disk".into());
                        }
                    }
                    Err(e) => p.failures.push(format!("the recorder on a full disk: {e:#}")),
                }
                drop(mount);
                let _ = std::fs::remove_dir(&dir);
            }
        }
        self.finish(&mut p);
        Ok(p)
    }

    fn hog(&mut self, index: usize, fault: &Fault) -> Pending {
        let Fault::CpuHog { duration_ms, threads_per_cpu } = fault else { unreachable!("a hog") };
        let mut p = self.new_pending(index, fault);
        let hogs = Hogs::start(*threads_per_cpu);
        std::thread::sleep(Duration::from_millis(*duration_ms));
        drop(hogs);
        self.finish(&mut p);
        p
    }
}

/// The daemon log's fault lines: (first tick of the fault, explanation), from the lines that end
/// a fault (`tick=E … ticks_in_fault=D … explained=X`), and the count of lines that begin one.
pub fn log_explanations(log: &str) -> (u64, Vec<(u64, String)>) {
    let field = |line: &str, name: &str| -> Option<String> {
        let at = line.find(&format!(" {name}="))? + name.len() + 2;
        Some(line[at..].split_whitespace().next()?.trim_matches('"').to_owned())
    };
    let clean = |l: &str| -> String {
        // Strip ANSI colour sequences.
        let mut out = String::with_capacity(l.len());
        let mut chars = l.chars();
        while let Some(c) = chars.next() {
            if c == '\u{1b}' {
                for d in chars.by_ref() {
                    if d.is_ascii_alphabetic() {
                        break;
                    }
                }
            } else {
                out.push(c);
            }
        }
        out
    };
    let mut begun = 0;
    let mut ended = Vec::new();
    for line in log.lines().map(clean) {
        if line.contains("FAULT:") {
            begun += 1;
        }
        if let (Some(tick), Some(d), Some(x)) = (field(&line, "tick"), field(&line, "ticks_in_fault"), field(&line, "explained"))
            && let (Ok(tick), Ok(d)) = (tick.parse::<u64>(), d.parse::<u64>())
        {
            ended.push((tick.saturating_sub(d), x));
        }
    }
    (begun, ended)
}

/// Each fault's window where the trace shows it ([`align`]), and each window ended where the
/// next begins: a window shifted earlier takes its ticks from the one before, so that every daemon
/// fault is judged in exactly one window.
fn align_all(pending: &mut [Pending], r: &Referee, rules: Rules) {
    // Injections come in order: each is found after the one before it ended.
    let mut after = 0;
    for p in pending.iter_mut() {
        align(p, r, rules, after);
        if let (Fault::BadSamples { .. }, Some((start, count))) = (&p.fault, p.injection) {
            after = start + u64::from(count);
        }
    }
    for i in 1..pending.len() {
        let from = pending[i].from;
        if pending[i - 1].to >= from {
            pending[i - 1].to = from.saturating_sub(1).max(pending[i - 1].from);
        }
    }
}

/// Bad samples are planned by sample number (release index), judged by tick: releases the daemon
/// skipped before the injection (while the I/O process restarted) put it that many ticks earlier.
/// Shift the window by the offset seen: the start of the injection's run at most SKIP_SLACK_TICKS before the
/// planned tick. The signature is a run of `max_bad` rejected ticks (or of the whole injection, if
/// shorter), not of the whole injection: a host stall during it leaves ticks without a sample
/// among the rejected ones. A run of dropped samples must be whole (a stall makes short ones).
fn align(p: &mut Pending, r: &Referee, rules: Rules, after: u64) {
    if let (Fault::BadSamples { kind, count }, Some((planned, _)), Some(w)) = (&p.fault, p.injection, p.watch)
        && *kind != SampleFault::Duplicate
    {
        // The latest tick at or before the planned one that starts a run of the injected kind
        // (the injections before it in the same window are earlier; a stray missing sample of a
        // host stall is not a run).
        let signature = |t: &Tick| match kind {
            SampleFault::Drop => t.flags & TraceFlags::STALE_SAMPLE != 0,
            _ => t.flags & TraceFlags::REJECTED_SAMPLE != 0,
        };
        let ticks = &r.watches[w].ticks;
        let run = if *kind == SampleFault::Drop { *count } else { (*count).min(rules.max_bad) };
        let n = (run as usize).min(ticks.len());
        let start = (0..ticks.len().saturating_sub(n.saturating_sub(1))).rev().find(|&i| {
            ticks[i].sequence + SKIP_SLACK_TICKS >= planned
                && ticks[i].sequence >= after
                && ticks[i].sequence <= planned
                // A run starts after a good sample (a tick without one inside an injection, a host
                // stall's, does not start a new run).
                && (i == 0 || ticks[i - 1].flags & (TraceFlags::STALE_SAMPLE | TraceFlags::REJECTED_SAMPLE) == 0)
                && ticks[i..i + n].iter().all(signature)
        });
        if let Some(t) = start.map(|i| ticks[i]) {
            let offset = planned - t.sequence;
            if offset > 0 {
                p.notes.push(format!("seen {offset} tick(s) before its sample number ({offset} release(s) skipped before it)"));
            }
            p.from = p.from.saturating_sub(offset);
            p.to = p.to.saturating_sub(offset);
            p.injection = Some((t.sequence, p.injection.map_or(0, |i| i.1)));
        }
    }
}

/// How many of `inside` ticks of an injection must show it: all, except time-backwards: the fault
/// it causes (at the `max_bad`-th) restarts the validator's clock, and the later samples, shifted
/// back but increasing, are accepted from there on.
fn expected_seen(kind: SampleFault, inside: usize, rules: Rules) -> usize {
    if kind == SampleFault::TimeBackwards { inside.min(rules.max_bad as usize) } else { inside }
}

/// Judge one fault's window from the referee's findings.
/// (Call [`align_all`] on the schedule first.)
fn judge(mut p: Pending, r: &Referee, explanations: &[(u64, String)], rules: Rules) -> FaultResult {
    let mut failures = std::mem::take(&mut p.failures);
    let mut notes = std::mem::take(&mut p.notes);
    let faults: Vec<DaemonFault> = r
        .faults_between(p.from, p.to)
        .into_iter()
        .map(|f| DaemonFault {
            begin: f.begin,
            cause: f.cause.map_or("unknown".into(), |c| c.name().to_owned()),
            periods_to_safe: f.periods_to_safe_state(),
            explained: explanations.iter().find(|e| e.0 == f.begin).map(|e| e.1.clone()),
        })
        .collect();
    for v in r.violations_between(p.from, p.to) {
        failures.push(format!("tick {}: {}", v.sequence, v.what));
    }
    for f in r.faults_between(p.from, p.to) {
        if f.end.is_none() {
            failures.push(format!("the fault of tick {} did not end", f.begin));
        }
    }
    let kind = p.fault.kind();
    let no_fault_expected =
        matches!(kind, Kind::ClientKill | Kind::ClientStop | Kind::TuningFlood | Kind::ParamSets | Kind::FullDisk | Kind::CpuHog);
    for f in &faults {
        // A fault where none was caused must be a host stall the daemon explained.
        let stall = matches!(f.explained.as_deref(), Some("io_stalled" | "steal"));
        if no_fault_expected && !stall {
            failures.push(format!("a fault ({}) at tick {} that no host stall explains ({:?})", f.cause, f.begin, f.explained));
        } else if no_fault_expected {
            notes.push(format!("a host stall faulted the loop at tick {} (explained={})", f.begin, f.explained.as_deref().unwrap_or("")));
        }
    }
    match &p.fault {
        Fault::IoKill { .. } if p.injected && !faults.iter().any(|f| f.cause == FaultCause::IoLost.name()) => {
            failures.push("the I/O process was killed and no \"I/O lost\" fault followed".into());
        }
        // 3× the bound in µs at 10 kHz or slower: the missing samples alone fault it.
        Fault::IoStop { stop_us } if p.injected && *stop_us >= 3 * u64::from(rules.max_misses) * 100 && faults.is_empty() => {
            failures.push(format!("stopped {:.1} ms and no fault", *stop_us as f64 / 1e3));
        }
        Fault::BadSamples { kind, count } => {
            let ticks: &[Tick] = p.watch.map_or(&[], |w| &r.watches[w].ticks);
            let (planned, n) = p.injection.unwrap_or((0, 0));
            let reason = match kind {
                SampleFault::Nan | SampleFault::Inf => Some(RejectReason::NonFinite),
                SampleFault::OutOfRange => Some(RejectReason::OutOfRange),
                SampleFault::TimeBackwards => Some(RejectReason::TimeNotAdvancing),
                SampleFault::SequenceAhead => Some(RejectReason::SequenceAhead),
                _ => None,
            };
            let matching = |t: &&Tick| match kind {
                SampleFault::Drop => t.flags & TraceFlags::STALE_SAMPLE != 0,
                SampleFault::Duplicate => t.flags & (TraceFlags::REJECTED_SAMPLE | TraceFlags::STALE_SAMPLE) == 0,
                _ => t.flags & TraceFlags::REJECTED_SAMPLE != 0 && unpack_events(t.events).0 == reason,
            };
            let first = planned;
            let inside: Vec<&Tick> = ticks.iter().filter(|t| t.sequence >= first && t.sequence < first + u64::from(n)).collect();
            let seen_as_injected = inside.iter().filter(|t| matching(t)).count();
            if inside.is_empty() {
                failures.push(format!("no record of ticks {first}..{} (the injection was not seen)", first + u64::from(n)));
            } else if seen_as_injected < expected_seen(*kind, inside.len(), rules) {
                let shown: Vec<String> =
                    inside.iter().take(3).map(|t| format!("{}: flags {:#x} events {:#x}", t.sequence, t.flags, t.events)).collect();
                failures.push(format!(
                    "{} of {} ticks {first}..{} show the injected {} (first: {})",
                    seen_as_injected,
                    inside.len(),
                    first + u64::from(n),
                    kind.name(),
                    shown.join(", ")
                ));
            }
            if *kind == SampleFault::Duplicate {
                let flagged = ticks.iter().filter(|t| t.flags & TraceFlags::DUPLICATE_SAMPLE != 0).count();
                if flagged == 0 && !inside.is_empty() {
                    failures.push("no tick flagged a duplicate sample".into());
                }
            }
            let must_fault = (kind.rejected() && *count >= rules.max_bad) || (*kind == SampleFault::Drop && *count >= rules.max_misses);
            if must_fault && faults.is_empty() && !inside.is_empty() {
                failures.push(format!("{count} × {} and no fault", kind.name()));
            }
            if !must_fault && !faults.is_empty() {
                // The referee already says whether the rule allowed it.
                notes.push("faulted although the injection alone does not reach the rule (a host stall added to it)".into());
            }
        }
        _ => {}
    }
    let data_lost_ticks = r.gaps_in(p.from, p.to);
    FaultResult {
        index: p.index,
        kind,
        detail: p.fault.describe(),
        injected: p.injected,
        from: p.from,
        to: p.to,
        faults,
        data_lost_ticks,
        failures,
        notes,
    }
}

/// Run the soak.
pub fn run(opts: Options) -> anyhow::Result<Outcome> {
    let config = galfenol_settings::load(&opts.config)?;
    if config.daemon.mode != galfenol_settings::TimingMode::Realtime {
        return Err(BadInput(format!(
            "{}: the chaos soak runs the daemon in real time (daemon.mode = \"realtime\")",
            opts.config.display()
        ))
        .into());
    }
    if config.daemon.on_recovery != galfenol_settings::RecoveryPolicy::Resume {
        return Err(BadInput(format!(
            "{}: the chaos soak needs daemon.on_recovery = \"resume\" (with \"hold\" every fault waits for an operator)",
            opts.config.display()
        ))
        .into());
    }
    let names = galfenol_bus::ServiceNames::new(&opts.instance).map_err(|e| BadInput(format!("--instance: {e}")))?;
    {
        let node = galfenol_bus::ports::node("galfenol-chaos-check")?;
        if galfenol_bus::ports::TelemetryServices::open_existing(&node, &names)?.is_some() {
            return Err(BadInput(format!(
                "a daemon is already running on instance \"{}\": the chaos soak starts its own; stop it or choose another --instance",
                opts.instance
            ))
            .into());
        }
    }
    let period_s = config.sample_period_s();
    let bounds = schedule::Bounds {
        miss_bound_us: (f64::from(config.daemon.max_consecutive_misses) * period_s * 1e6) as u64,
        max_misses: config.daemon.max_consecutive_misses,
        max_bad: config.daemon.max_consecutive_bad_samples,
        actuation_timeout_ms: config.plant_sim.actuation_timeout_ns / 1_000_000,
        sample_timeout_ms: config.daemon.sample_timeout_ns / 1_000_000,
    };
    let faults = schedule::schedule(opts.seed, opts.budget, &bounds).map_err(|e| BadInput(e.to_string()))?;
    let estimated_s: f64 = faults.iter().map(Fault::estimated_s).sum();
    std::fs::create_dir_all(&opts.out).map_err(|e| BadInput(format!("cannot create output directory {}: {e}", opts.out.display())))?;
    let text = std::fs::read_to_string(&opts.config).with_context(|| format!("reading {}", opts.config.display()))?;
    // Room for a slow machine: the run lasts until the schedule ends, then it is stopped.
    let soak_text = soak_config_text(&text, (estimated_s * 4.0 + 120.0).ceil())
        .map_err(|e| BadInput(format!("{}: cannot add the soak's scenario: {e}", opts.config.display())))?;
    let config_path = opts.out.join("chaos.toml");
    std::fs::write(&config_path, &soak_text).with_context(|| format!("writing {}", config_path.display()))?;
    let config = galfenol_settings::load(&config_path)
        .map_err(|e| BadInput(format!("the soak's configuration (the scenario \"{SCENARIO}\" added to {}): {e}", opts.config.display())))?;
    let rules = Rules {
        max_misses: config.daemon.max_consecutive_misses,
        max_bad: config.daemon.max_consecutive_bad_samples,
        recovery_ticks: config.daemon.recovery_ticks,
    };
    eprintln!(
        "chaos: seed {}, {} faults (about {:.0} s), instance \"{}\", files in {}",
        opts.seed,
        faults.len(),
        estimated_s,
        opts.instance,
        opts.out.display()
    );
    let shared =
        Arc::new(Shared { seen: Mutex::new(Seen { referee: Some(Referee::new(rules)), ..Seen::default() }), stop: AtomicBool::new(false) });
    let mut soak = Soak {
        opts: opts.clone(),
        config_path: config_path.clone(),
        config,
        period_s,
        rules,
        shared: Arc::clone(&shared),
        daemon: None,
        daemon_pid: 0,
        sim: None,
        sims_started: 0,
        tuner: None,
        rss_peak_kib: 0,
    };
    let started = Instant::now();
    soak.start_sim(&[])?;
    let trace_dir = opts.out.join("daemon");
    let daemon_log = opts.out.join("daemon.log");
    let mut daemon = Guarded::spawn(
        "galfenold",
        Command::new(sibling("galfenold")?)
            .arg("--config")
            .arg(&config_path)
            .args(["--instance", &opts.instance, "--scenario", SCENARIO, "--trace-dir"])
            .arg(&trace_dir)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(opts.out.join("daemon.out")).context("creating daemon.out")?)
            .stderr(std::fs::File::create(&daemon_log).context("creating daemon.log")?),
    )?;
    soak.daemon_pid = daemon.child().id();
    soak.daemon = Some(daemon);
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = {
        let (instance, shared) = (opts.instance.clone(), Arc::clone(&shared));
        std::thread::spawn(move || read_telemetry(instance, shared, tx))
    };
    rx.recv().context("the telemetry reader")??;
    // Warm-up: a second of ticks without a fault, every buffer allocated.
    soak.wait_for_tick((1.0 / period_s) as u64)?;
    soak.settle().map_err(|e| anyhow::anyhow!("the daemon did not start cleanly: {e}"))?;
    let rss_start = soak.sample_rss().context("reading the daemon's /proc/<pid>/status")?;
    let first_tick = shared.last_sequence().unwrap_or(0);

    let mut pending: Vec<Pending> = Vec::new();
    let mut i = 0;
    while i < faults.len() {
        let f = &faults[i];
        eprintln!("chaos: {}/{}: {}", i + 1, faults.len(), f.describe());
        if !soak.daemon_alive() {
            bail!("the daemon exited before fault {} (its log: {})", i + 1, daemon_log.display());
        }
        match f {
            Fault::IoKill { .. } => {
                let bad: Vec<(usize, Fault)> = faults[i + 1..]
                    .iter()
                    .enumerate()
                    .take_while(|(_, g)| matches!(g, Fault::BadSamples { .. }))
                    .map(|(j, g)| (i + 1 + j, g.clone()))
                    .collect();
                let n = bad.len();
                pending.extend(soak.io_kill(i, f, &bad)?);
                i += n;
            }
            Fault::BadSamples { .. } => unreachable!("bad samples follow an I/O kill (the schedule's rule)"),
            Fault::IoStop { .. } => pending.push(soak.io_stop(i, f)),
            Fault::ClientKill { .. } | Fault::ClientStop { .. } => pending.push(soak.client(i, f)?),
            Fault::TuningFlood { .. } => pending.push(soak.flood(i, f)?),
            Fault::ParamSets { .. } => pending.push(soak.param_sets(i, f)?),
            Fault::FullDisk { .. } => pending.push(soak.full_disk(i, f)?),
            Fault::CpuHog { .. } => pending.push(soak.hog(i, f)),
        }
        i += 1;
    }
    let rss_end = soak.sample_rss().unwrap_or(0);
    let alive = soak.daemon_alive();
    // Stop: the daemon ends its run (a row in runs.csv) and exits; the reader takes the last batches.
    soak.tuner = None;
    let daemon = soak.daemon.take().expect("the daemon");
    signal(soak.daemon_pid, libc::SIGINT);
    let daemon_status = daemon.wait(WATCHDOG);
    std::thread::sleep(Duration::from_millis(300));
    shared.stop.store(true, Ordering::Release);
    let _ = reader.join();
    let mut sim_said = String::new();
    if let Some(mut sim) = soak.sim.take() {
        sim.terminate();
        let _ = sim.wait(WATCHDOG);
        let log = std::fs::read_to_string(opts.out.join(format!("sim-{}.log", soak.sims_started - 1))).unwrap_or_default();
        sim_said = log.lines().rfind(|l| l.contains("stopped")).unwrap_or("").to_owned();
    }
    let elapsed_s = started.elapsed().as_secs_f64();

    let log = std::fs::read_to_string(&daemon_log).unwrap_or_default();
    let (log_begun, explanations) = log_explanations(&log);
    let seen = shared.seen.lock().expect("telemetry reader");
    let r = seen.referee.as_ref().expect("referee");
    align_all(&mut pending, r, rules);
    let results: Vec<FaultResult> = pending.into_iter().map(|p| judge(p, r, &explanations, rules)).collect();

    let mut summary = Summary {
        seed: opts.seed,
        elapsed_s,
        daemon_alive: alive,
        rss_anon_start_kib: rss_start,
        rss_anon_end_kib: rss_end,
        rss_anon_peak_kib: soak.rss_peak_kib,
        rss_anon_budget_kib: RSS_ANON_BUDGET_KIB,
        records_seen: r.records,
        skipped_ticks: r.gaps.skipped_ticks,
        dropped_ticks: r.gaps.dropped_ticks,
        client_lost_ticks: r.gaps.client_lost_ticks,
        unannounced_ticks: r.gaps.unannounced_ticks,
        ..Summary::default()
    };
    match daemon_status {
        Ok(s) => {
            summary.daemon_exit = s.to_string();
            if !s.success() {
                summary.daemon_alive = false;
                summary.failures.push(format!("the daemon exited with {s} when stopped"));
            }
        }
        Err(e) => {
            summary.daemon_alive = false;
            summary.daemon_exit = format!("{e:#}");
            summary.failures.push(format!("the daemon did not stop: {e:#}"));
        }
    }
    // Faults outside every fault's window: host stalls, each explained by the daemon.
    let windows: Vec<(u64, u64)> = results.iter().map(|x| (x.from, x.to)).collect();
    for f in r.faults.iter().filter(|f| f.begin >= first_tick && !windows.iter().any(|w| (w.0..=w.1).contains(&f.begin))) {
        summary.host_stall_faults += 1;
        let why = explanations.iter().find(|e| e.0 == f.begin).map(|e| e.1.as_str());
        if !matches!(why, Some("io_stalled" | "steal")) {
            summary.host_stall_unexplained += 1;
            summary.failures.push(format!("a fault at tick {} outside every injected fault, explained={why:?}", f.begin));
        }
    }
    for v in r.violations.iter().filter(|v| !windows.iter().any(|w| (w.0..=w.1).contains(&v.sequence))) {
        summary.failures.push(format!("tick {}: {}", v.sequence, v.what));
    }
    // The daemon's own counts against what the trace showed.
    let runs = trace_dir.join("runs.csv");
    match crate::chaos::read_last_run(&runs) {
        Err(e) => summary.failures.push(format!("{e:#}")),
        Ok(row) => {
            let n = |k: &str| row.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            summary.ticks = n("ticks");
            let client_lossless = r.gaps.client_lost_ticks == 0 && seen.batches_lost == 0;
            let checks = [
                ("faults", n("faults"), r.faults.len() as u64),
                ("records", n("records"), r.records),
                ("records_dropped", n("records_dropped"), r.gaps.dropped_ticks),
            ];
            for (column, daemon_says, trace_shows) in checks {
                let consistent = if client_lossless { daemon_says == trace_shows } else { daemon_says >= trace_shows };
                if !consistent {
                    summary.failures.push(format!("runs.csv {column} = {daemon_says}, the trace shows {trace_shows}"));
                }
            }
            if n("records") + n("records_dropped") != n("ticks") {
                summary.failures.push(format!(
                    "runs.csv: records {} + dropped {} ≠ ticks {}",
                    n("records"),
                    n("records_dropped"),
                    n("ticks")
                ));
            }
            if log_begun != n("faults") || explanations.len() as u64 != n("faults") {
                summary.failures.push(format!(
                    "the daemon's log begins {log_begun} and explains {} fault(s); runs.csv counts {}",
                    explanations.len(),
                    n("faults")
                ));
            }
        }
    }
    if !sim_said.is_empty() {
        eprintln!("chaos: the last simulator's exit line: {}", sim_said.trim());
    }
    drop(seen);
    if !opts.keep_trace {
        let trace = trace_dir.join(galfenol_trace::trace_file_name(&soak.config.family, SCENARIO, soak.config.controller.kind.name()));
        let _ = std::fs::remove_file(trace);
    }
    report::write_files(&opts.out, &results, &summary, period_s)?;
    Ok(Outcome { results, summary, period_s, max_misses: rules.max_misses, max_bad: rules.max_bad })
}

/// The table and the whole run's figures, as `galfenol chaos` prints them.
pub fn render(o: &Outcome) -> String {
    let s = &o.summary;
    let mut out = format!(
        "chaos soak, seed {}: {} of {} faults injected survived, {:.0} s\n{}\n",
        s.seed,
        o.results.iter().filter(|r| r.survived()).count(),
        o.results.iter().filter(|r| r.injected).count(),
        s.elapsed_s,
        report::table(&o.results, o.period_s, o.max_misses, o.max_bad)
    );
    out += &format!(
        "safe state: from the cause's first tick (first missing or rejected sample) to the first tick at 0 V in fault; bound: daemon.max_consecutive_misses = {} or max_consecutive_bad_samples = {} ticks\n",
        o.max_misses, o.max_bad
    );
    out += &format!(
        "daemon: {} (exit {}); RssAnon {} → {} KiB (peak {}, budget +{} KiB)\n",
        if s.daemon_alive { "alive through every fault" } else { "EXITED" },
        s.daemon_exit,
        s.rss_anon_start_kib,
        s.rss_anon_end_kib,
        s.rss_anon_peak_kib,
        s.rss_anon_budget_kib
    );
    out += &format!(
        "ticks: {} run, {} records seen; gaps: {} skipped (overruns), {} dropped by the daemon, {} lost by this client, {} unannounced; {} host-stall fault(s) outside the injected ones ({} unexplained)\n",
        s.ticks,
        s.records_seen,
        s.skipped_ticks,
        s.dropped_ticks,
        s.client_lost_ticks,
        s.unannounced_ticks,
        s.host_stall_faults,
        s.host_stall_unexplained
    );
    for r in o.results.iter().filter(|r| !r.survived()) {
        let why = if r.injected { r.failures.join("; ") } else { format!("not injected: {}", r.notes.join("; ")) };
        out += &format!("fault {} ({}, {}): {why}\n", r.index + 1, r.kind.name(), r.detail);
    }
    for f in &s.failures {
        out += &format!("FAIL: {f}\n");
    }
    out += if o.passed() { "verdict: every fault survived\n" } else { "verdict: FAILED\n" };
    out
}

/// The last row of a `runs.csv`, by column name.
pub fn read_last_run(path: &Path) -> anyhow::Result<std::collections::HashMap<String, String>> {
    let mut r = csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
    let header: Vec<String> = r.headers().with_context(|| format!("reading {}", path.display()))?.iter().map(str::to_owned).collect();
    let last = r
        .records()
        .last()
        .with_context(|| format!("{}: no run", path.display()))?
        .with_context(|| format!("reading {}", path.display()))?;
    Ok(header.into_iter().zip(last.iter().map(str::to_owned)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_soak_scenario_is_the_first_one_made_long_and_the_config_still_validates() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let soak = soak_config_text(&text, 700.0).unwrap();
        let config = galfenol_settings::parse(&path, &soak).unwrap();
        let s = config.scenario(SCENARIO).unwrap();
        assert_eq!(s.duration_s, 700.0);
        assert_eq!(s.ticks, 7_000_000);
        assert_eq!(config.scenarios.len(), 5);
        assert_eq!(config.daemon.max_tracking_error_m, SOAK_TRACKING_ERROR_UM * 1e-6, "the lab's 1 µm raised for the soak");
        assert_eq!(config.daemon.max_clamped_ticks as i64, SOAK_MAX_CLAMPED_TICKS);
        let again = soak_config_text(&soak, 10.0).unwrap_err();
        assert!(again.contains("already has a scenario named \"chaos\""), "{again}");
        assert!(soak_config_text("family = \"x\"", 10.0).unwrap_err().contains("no [[scenario]]"));
    }

    #[test]
    fn the_log_gives_each_fault_its_first_tick_and_explanation() {
        let log = "\u{1b}[33m WARN\u{1b}[0m galfenol_daemon::fault_log: FAULT: I/O process lost; safe state (0 V) every tick (explained when it ends) scenario=\"chaos\" tick=1200 last_good_sample_tick=1180\n\
                   WARN galfenol_daemon::fault_log: fault over: resuming (I/O process lost) scenario=\"chaos\" tick=1400 ticks_in_fault=200 max_io_lateness_us=0 steal_ms=0 max_loop_lateness_us=3 explained=io_exited\n\
                   ERROR galfenol_daemon::fault_log: fault over: resuming (I/O process lost): no evidence scenario=\"chaos\" tick=9100 ticks_in_fault=100 explained=unexplained\n";
        let (begun, ended) = log_explanations(log);
        assert_eq!(begun, 1);
        assert_eq!(ended, [(1200, "io_exited".to_owned()), (9000, "unexplained".to_owned())]);
    }

    fn pending(fault: Fault, from: u64, to: u64) -> Pending {
        Pending { index: 3, fault, injected: true, from, to, injection: None, watch: None, failures: vec![], notes: vec![] }
    }

    const RULES: Rules = Rules { max_misses: 3, max_bad: 2, recovery_ticks: 2 };

    fn t(k: u64, flags: u32, events: u32, u: f64) -> Tick {
        Tick { sequence: k, flags, events, command_v: u }
    }

    #[test]
    fn a_killed_io_process_must_fault_and_a_client_fault_must_not_unless_a_stall_explains_it() {
        use galfenol_bus::telemetry::pack_events;
        let mut r = Referee::new(RULES);
        let lost = pack_events(None, Some(FaultCause::IoLost));
        r.tick(t(0, 0, 0, 1.0));
        r.tick(t(1, TraceFlags::STALE_SAMPLE, 0, 1.0));
        r.tick(t(2, TraceFlags::STALE_SAMPLE | TraceFlags::FAULT | TraceFlags::IO_EXITED, lost, 0.0));
        r.tick(t(3, TraceFlags::FAULT, lost, 0.0));
        r.tick(t(4, 0, 0, 0.5));
        let kill = judge(pending(Fault::IoKill { down_ms: 10 }, 0, 4), &r, &[(2, "io_exited".into())], RULES);
        assert!(kill.survived(), "{:?}", kill.failures);
        assert_eq!(kill.faults[0].periods_to_safe, Some(2));
        let nothing = judge(pending(Fault::IoKill { down_ms: 10 }, 5, 9), &r, &[], RULES);
        assert!(nothing.failures.iter().any(|f| f.contains("no \"I/O lost\" fault")), "{:?}", nothing.failures);
        let hog = Fault::CpuHog { duration_ms: 10, threads_per_cpu: 1 };
        let stalled = judge(pending(hog.clone(), 0, 4), &r, &[(2, "steal".into())], RULES);
        assert!(stalled.survived() && stalled.notes[0].contains("host stall"), "{stalled:?}");
        let unexplained = judge(pending(hog, 0, 4), &r, &[(2, "unexplained".into())], RULES);
        assert!(!unexplained.survived());
    }

    #[test]
    fn injected_samples_must_show_in_the_trace_and_fault_past_the_rule() {
        use galfenol_bus::telemetry::pack_events;
        let nan = pack_events(Some(RejectReason::NonFinite), None);
        let bad = pack_events(Some(RejectReason::NonFinite), Some(FaultCause::BadSamples));
        let mut r = Referee::new(RULES);
        let w = r.watch(10, 13);
        r.tick(t(9, 0, 0, 1.0));
        r.tick(t(10, TraceFlags::REJECTED_SAMPLE, nan, 1.0));
        r.tick(t(11, TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        r.tick(t(12, TraceFlags::FAULT, bad, 0.0));
        r.tick(t(13, 0, 0, 0.1));
        let mut p = pending(Fault::BadSamples { kind: SampleFault::Nan, count: 2 }, 9, 13);
        (p.injection, p.watch) = (Some((10, 2)), Some(w));
        let ok = judge(p, &r, &[(11, "bad_samples".into())], RULES);
        assert!(ok.survived(), "{:?}", ok.failures);
        // Claimed as out-of-range: the ticks show another reason.
        let mut p = pending(Fault::BadSamples { kind: SampleFault::OutOfRange, count: 2 }, 9, 13);
        (p.injection, p.watch) = (Some((10, 2)), Some(w));
        assert!(judge(p, &r, &[], RULES).failures.iter().any(|f| f.contains("0 of 2 ticks")));
        // Injected where no record was kept: not seen.
        let mut p = pending(Fault::BadSamples { kind: SampleFault::Drop, count: 5 }, 20, 30);
        (p.injection, p.watch) = (Some((20, 5)), Some(w));
        assert!(judge(p, &r, &[], RULES).failures.iter().any(|f| f.contains("not seen")));
    }

    #[test]
    fn a_window_shifted_earlier_ends_the_one_before_so_each_fault_is_judged_once() {
        use galfenol_bus::telemetry::pack_events;
        let nan = pack_events(Some(RejectReason::NonFinite), None);
        let bad = pack_events(Some(RejectReason::NonFinite), Some(FaultCause::BadSamples));
        let mut r = Referee::new(RULES);
        // Planned at sample 15; three releases were skipped before it, so the trace shows it at 12.
        let w = r.watch(15u64.saturating_sub(SKIP_SLACK_TICKS), 18);
        for k in 0..12 {
            r.tick(t(k, 0, 0, 1.0));
        }
        r.tick(t(12, TraceFlags::REJECTED_SAMPLE, nan, 1.0));
        r.tick(t(13, TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        r.tick(t(14, TraceFlags::FAULT, bad, 0.0));
        for k in 15..25 {
            r.tick(t(k, 0, 0, 0.1));
        }
        let kill = pending(Fault::IoKill { down_ms: 10 }, 0, 13);
        let mut samples = pending(Fault::BadSamples { kind: SampleFault::Nan, count: 2 }, 14, 20);
        (samples.injection, samples.watch) = (Some((15, 2)), Some(w));
        let mut schedule = vec![kill, samples];
        align_all(&mut schedule, &r, RULES);
        assert_eq!((schedule[0].to, schedule[1].from, schedule[1].injection), (10, 11, Some((12, 2))));
        let judged: Vec<FaultResult> = schedule.into_iter().map(|p| judge(p, &r, &[(13, "bad_samples".into())], RULES)).collect();
        assert_eq!((judged[0].faults.len(), judged[1].faults.len()), (0, 1), "the bad samples' fault is the bad samples' alone");
        assert!(judged[1].survived(), "{:?}", judged[1].failures);
    }

    #[test]
    fn a_stall_inside_an_injection_does_not_hide_it() {
        use galfenol_bus::telemetry::pack_events;
        let nan = pack_events(Some(RejectReason::NonFinite), None);
        let bad = pack_events(Some(RejectReason::NonFinite), Some(FaultCause::BadSamples));
        let mut r = Referee::new(RULES);
        // Five NaN samples planned at 15, seen from 12, with a tick without a sample among them.
        let w = r.watch(0, 22);
        for k in 0..12 {
            r.tick(t(k, 0, 0, 1.0));
        }
        r.tick(t(12, TraceFlags::REJECTED_SAMPLE, nan, 1.0));
        r.tick(t(13, TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        r.tick(t(14, TraceFlags::STALE_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        r.tick(t(15, TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        r.tick(t(16, TraceFlags::REJECTED_SAMPLE | TraceFlags::FAULT, bad, 0.0));
        let mut p = pending(Fault::BadSamples { kind: SampleFault::Nan, count: 5 }, 14, 22);
        (p.injection, p.watch) = (Some((15, 5)), Some(w));
        align(&mut p, &r, RULES, 0);
        assert_eq!((p.from, p.injection), (11, Some((12, 5))), "aligned on the first {} rejected in a row", RULES.max_bad);
    }

    #[test]
    fn the_injection_is_the_latest_run_of_its_kind_before_the_planned_tick_and_its_start() {
        use galfenol_bus::telemetry::pack_events;
        let nan = pack_events(Some(RejectReason::NonFinite), None);
        let mut r = Referee::new(RULES);
        let w = r.watch(0, 40);
        // An earlier injection at 5..9, this one at 20..26 (planned at 30: ten releases skipped).
        for k in 0..40 {
            let rejected = (5..9).contains(&k) || (20..26).contains(&k);
            r.tick(t(k, if rejected { TraceFlags::REJECTED_SAMPLE } else { 0 }, if rejected { nan } else { 0 }, 1.0));
        }
        let mut p = pending(Fault::BadSamples { kind: SampleFault::Nan, count: 6 }, 29, 40);
        (p.injection, p.watch) = (Some((30, 6)), Some(w));
        align(&mut p, &r, RULES, 0);
        assert_eq!(p.injection, Some((20, 6)), "the latest run's first tick, not the earlier injection's nor a tick inside the run");
        // Never before the end of the injection before it.
        let mut q = pending(Fault::BadSamples { kind: SampleFault::Nan, count: 4 }, 9, 19);
        (q.injection, q.watch) = (Some((12, 4)), Some(w));
        align(&mut q, &r, RULES, 9);
        assert_eq!(q.injection, Some((12, 4)), "the earlier run (5..9) belongs to the injection before: not taken");
        assert_eq!(expected_seen(SampleFault::TimeBackwards, 17, RULES), RULES.max_bad as usize);
        assert_eq!(expected_seen(SampleFault::Nan, 17, RULES), 17);
    }
}
