//! The daemon as a library: [`Daemon::start`] loads the configuration, spawns the helper threads,
//! sets up real time and the bus; [`Daemon::run`] runs the scenarios and reports each run;
//! shutdown always runs, on success, on error and on drop: it sends the safe state, sets `done`,
//! joins every thread and tells systemd STOPPING.
//!
//! It runs on the thread that becomes the loop thread (iceoryx2 ports are not Send). It prints
//! the start line and each run's report; everything real-time is in [`control_loop`].

use crate::control_loop::{self, LoopParams, LoopShared};
use crate::helpers::{
    HelperPlacement, SMALL_STACK_BYTES, TELEMETRY_FIFO_PRIORITY, TELEMETRY_STACK_BYTES, TUNING_STACK_BYTES, spawn_helper,
};
use crate::io::DaemonIo;
use crate::io_watch::{self, IoWatch};
use crate::record::{self, RunEnd};
use crate::report::{RunReport, RunsCsv, RunsCsvError, RunsCsvOpened};
use crate::setup::{RtStatus, setup_realtime};
use crate::supervisor::Supervisor;
use crate::telemetry::{self, RtShared, TelemetrySetup};
use crate::tuning::{self, TuningSetup};
use galfenol_bus::ports::BusError;
use galfenol_bus::{Actuation, ActuationFlags, ServiceNames};
use galfenol_control::{ControlLaw, ControlLawError, ControlLawParams, ControllerKind};
use galfenol_settings::live::LiveConfig;
use galfenol_settings::{Config, ConfigError, RecoveryPolicy, TimingMode, WaitMode};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// How the command line changes what the configuration says: typed, parsed once (by `main.rs`'s
/// clap parsers); only what needs the file (scenario names, the instance's services) is checked
/// against it in [`Daemon::start`].
#[derive(Debug, Clone)]
pub struct Options {
    /// Instance prefix of the bus services (default: `bus.instance`).
    pub instance: Option<String>,
    /// The timing mode (default: `daemon.mode`).
    pub mode: Option<TimingMode>,
    /// Run only these scenarios, in this order (default: all, in file order).
    pub scenarios: Vec<String>,
    /// The controller (default: `controller.kind`).
    pub controller: Option<ControllerKind>,
    /// Write each run's trace and `runs.csv` here.
    pub trace_dir: Option<PathBuf>,
    /// Skip the real-time set-up: runs degraded, says so.
    pub no_rt: bool,
    /// Run the scenarios again and again until SIGTERM.
    pub forever: bool,
    /// Test only: hold every actuation this many µs before publishing it.
    pub test_actuation_delay_us: u64,
    /// Test only: (tick, releases): at that tick of every real-time run the loop misses that many
    /// releases after its actuation (an injected stall of the controller).
    pub test_stall: Option<(u64, u64)>,
    /// Default fade of a live switch, ms (the requests may say otherwise).
    pub fade_ms: f64,
    /// Run without learning control even where `[controller.learning]` enables it.
    pub no_learning: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            instance: None,
            mode: None,
            scenarios: Vec::new(),
            controller: None,
            trace_dir: None,
            no_rt: false,
            no_learning: false,
            forever: false,
            test_actuation_delay_us: 0,
            test_stall: None,
            fade_ms: DEFAULT_FADE_MS,
        }
    }
}

/// Default fade of a live switch (DESIGN §11), ms.
pub const DEFAULT_FADE_MS: f64 = 20.0;

/// Why the daemon could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// A command-line value is wrong: `option` names it.
    #[error("{option}: {message}")]
    BadOption { option: &'static str, message: String },
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// (Its message says the cause; not a `source`, so it is not printed twice.)
    #[error("--instance: {0}")]
    Instance(galfenol_bus::names::InstanceError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("building the control law: {0}")]
    Law(ControlLawError),
    #[error("spawning the {thread} thread: {cause}")]
    Spawn { thread: &'static str, cause: std::io::Error },
    #[error("installing the signal handler: {0}")]
    Signal(std::io::Error),
    #[error("real-time set-up failed and daemon.require_rt = true, refusing to run:\n  {0}")]
    RealTimeRequired(String),
    #[error(transparent)]
    RunsCsv(#[from] RunsCsvError),
    /// `daemon.parameter_file` is in a directory the daemon cannot write (refused at start:
    /// otherwise every tuned set would be lost at the next restart).
    #[error("daemon.parameter_file = {}: {reason}", path.display())]
    ParameterFile { path: PathBuf, reason: String },
    #[error("the telemetry thread stopped before reporting run {0}")]
    TelemetryGone(String),
    /// The check before anything moves refused a scenario (its message names the time, the
    /// predicted volts and the limit).
    #[error("reference check: {0}")]
    Reference(String),
}

impl DaemonError {
    /// Bad input the user must fix (exit status 2), as opposed to a failure while running.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Self::BadOption { .. } | Self::Config(_) | Self::Instance(_) | Self::Reference(_) | Self::ParameterFile { .. })
    }
}

/// How the runs went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every run completed, or a signal stopped the daemon.
    Done,
    /// A run was aborted (the I/O process did not answer; lockstep faulted).
    Aborted,
}

/// The threads and the shutdown that always runs.
struct Threads {
    done: Arc<AtomicBool>,
    telemetry: Option<JoinHandle<()>>,
    tuning: Option<JoinHandle<()>>,
    watcher: Option<JoinHandle<()>>,
    learning: Option<JoinHandle<()>>,
    lookahead: Option<JoinHandle<()>>,
    supervisor: Option<Supervisor>,
}

impl Threads {
    /// Set done, join every helper, then tell systemd STOPPING (the safe state went out before).
    fn shut_down(&mut self) {
        self.done.store(true, Ordering::Release);
        for handle in [self.telemetry.take(), self.tuning.take(), self.watcher.take(), self.learning.take(), self.lookahead.take()]
            .into_iter()
            .flatten()
        {
            let _ = handle.join();
        }
        if let Some(s) = self.supervisor.take() {
            s.stop();
        }
    }
}

impl Drop for Threads {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// A started daemon, ready to run its scenarios.
pub struct Daemon {
    config: Config,
    instance: String,
    mode: TimingMode,
    kind: ControllerKind,
    laws: Vec<(u32, ControlLaw)>,
    /// Where a law built here sends what its helpers need (learning's update, the prediction
    /// helper's copy).
    engines: crate::feed::LawHelpers,
    /// `runs.csv` in the trace directory, opened at start.
    runs_csv: Option<RunsCsv>,
    forever: bool,
    /// Test only: the injected stall of every real-time run.
    test_stall: Option<(u64, u64)>,
    stop: Arc<AtomicBool>,
    rt: RtStatus,
    rt_shared: Arc<RtShared>,
    watch: Arc<IoWatch>,
    feed: crate::feed::Feed,
    /// Parameter sets accepted by the tuning thread, for the runs that start later.
    next_runs: rtrb::Consumer<(u64, ControlLawParams)>,
    /// The generation the laws of the next runs were built with.
    generation: u64,
    reports: std::sync::mpsc::Receiver<RunReport>,
    // Declared before `threads`: the ports are dropped after the safe state is sent and before
    // the threads are joined (fields drop in order).
    io: DaemonIo,
    _node: iceoryx2::prelude::Node<galfenol_bus::ports::Ipc>,
    threads: Threads,
}

fn bad(option: &'static str, message: String) -> DaemonError {
    DaemonError::BadOption { option, message }
}

/// Which scenarios to run, by index.
fn select_scenarios(config: &Config, names: &[String]) -> Result<Vec<u32>, DaemonError> {
    if names.is_empty() {
        return Ok((0..config.scenarios.len() as u32).collect());
    }
    names
        .iter()
        .map(|n| {
            config.scenarios.iter().position(|s| &s.name == n).map(|i| i as u32).ok_or_else(|| {
                bad(
                    "--scenario",
                    format!(
                        "no scenario named \"{n}\" (the file has: {})",
                        config.scenarios.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ")
                    ),
                )
            })
        })
        .collect()
}

impl Daemon {
    /// Load `config_path`, apply `options`, and bring everything up in the order docs/architecture.md gives:
    /// helper threads, then memory locking, pinning and SCHED_FIFO on this thread, then the bus.
    pub fn start(config_path: &Path, options: Options) -> Result<Self, DaemonError> {
        let no_rt = options.no_rt;
        let Plan { config, instance, names, mode, runs, runs_csv } = Plan::resolve(config_path, &options)?;
        // Signals first: every thread spawned later inherits the handlers' process-wide state.
        let stop = galfenol_edge::stop_on_signals().map_err(DaemonError::Signal)?;
        let (live, generation, parameter_file) =
            live_set(config_path, &config, options.controller.unwrap_or(config.controller.kind), options.no_learning)?;
        let kind = live.config.controller.kind;
        check_references(&config, &live, kind, &runs)?;
        let mut laws = build_laws(&config, &live, &runs)?;

        // Before any thread exists: one malloc arena (every arena would be locked by mlockall).
        if !no_rt && let Err(e) = galfenol_rt::setup::single_malloc_arena() {
            tracing::warn!(step = "malloc arenas", "{e}");
        }
        // Helper threads before this thread is pinned and raised: they keep the normal policy.
        let placement = |nice, fifo| HelperPlacement {
            cpus: if no_rt { Vec::new() } else { config.daemon.helper_cpus.clone() },
            nice: if no_rt { None } else { nice },
            fifo: if no_rt { None } else { fifo },
        };
        let (feed, feed_rx, others) = crate::feed::feed();
        let crate::feed::FeedOthers { tuner, law_helpers: engines, learning_helper, lookahead_helper } = others;
        let rt_shared = Arc::new(RtShared::default());
        let done = Arc::new(AtomicBool::new(false));
        let mut threads = Threads {
            done: Arc::clone(&done),
            telemetry: None,
            tuning: None,
            watcher: None,
            learning: None,
            lookahead: None,
            supervisor: None,
        };
        // Learning control's update (a period-long FFT) runs on a helper, never on the loop.
        // (Always: a live parameter set may turn learning on.)
        {
            let done = Arc::clone(&done);
            threads.learning = Some(
                spawn_helper("learning", &placement(None, None), SMALL_STACK_BYTES, move || {
                    crate::learning_helper::run_helper(learning_helper, done)
                })
                .map_err(|cause| DaemonError::Spawn { thread: "learning", cause })?,
            );
        }
        // The commands predicted ahead of each actuation (riding through a stall) are computed
        // on a helper from the loop's state, never on the loop.
        {
            let done = Arc::clone(&done);
            threads.lookahead = Some(
                spawn_helper("lookahead", &placement(None, None), SMALL_STACK_BYTES, move || {
                    crate::lookahead_helper::run_helper(crate::lookahead_helper::Helper::new(lookahead_helper), done)
                })
                .map_err(|cause| DaemonError::Spawn { thread: "lookahead", cause })?,
            );
        }
        for (run_id, law) in &mut laws {
            engines.adopt(*run_id, generation, law);
        }
        let setup = TelemetrySetup {
            family: config.family.clone(),
            controller: kind.name().to_owned(),
            scenarios: config.scenarios.iter().map(|s| (s.name.clone(), s.error_window_s)).collect(),
            trace_dir: options.trace_dir.clone(),
            realtime: mode == TimingMode::Realtime,
            publish_on: Some(names.clone()),
            snapshot_period_ns: 100_000_000,
            hold_faults: config.daemon.on_recovery == RecoveryPolicy::Hold,
        };
        let (report_tx, reports) = std::sync::mpsc::channel::<RunReport>();
        let (rt_for_telemetry, done_for_telemetry) = (Arc::clone(&rt_shared), Arc::clone(&done));
        // Ahead of batch load on the helper CPUs (FIFO 1; nice −5 where FIFO is refused), behind
        // everything else real-time.
        threads.telemetry = Some(
            spawn_helper("telemetry", &placement(Some(-5), Some(TELEMETRY_FIFO_PRIORITY)), TELEMETRY_STACK_BYTES, move || {
                telemetry::run(setup, rt_for_telemetry, feed_rx, done_for_telemetry, |r| {
                    let _ = report_tx.send(r);
                })
            })
            .map_err(|cause| DaemonError::Spawn { thread: "telemetry", cause })?,
        );
        log_machine(&config);
        threads.supervisor =
            Some(Supervisor::spawn(&placement(None, None)).map_err(|cause| DaemonError::Spawn { thread: "supervisor", cause })?);
        let watch = Arc::new(IoWatch::default());
        if config.daemon.watch_io_pid {
            threads.watcher = Some(
                io_watch::spawn(Arc::clone(&watch), Arc::clone(&done), &placement(Some(io_watch::NICE), None))
                    .map_err(|cause| DaemonError::Spawn { thread: "I/O watcher", cause })?,
            );
        }
        let (next_runs_tx, next_runs) = rtrb::RingBuffer::new(64);
        let tuning_setup = TuningSetup {
            names: names.clone(),
            live,
            generation,
            parameter_file,
            default_fade_ms: options.fade_ms,
            engines: engines.clone(),
        };
        let (tuning_config, tuning_rt, tuning_done) = (config.clone(), Arc::clone(&rt_shared), Arc::clone(&done));
        threads.tuning = Some(
            spawn_helper("tuning", &placement(None, None), TUNING_STACK_BYTES, move || {
                tuning::run(tuning_setup, tuning_config, tuning_rt, tuner, next_runs_tx, tuning_done)
            })
            .map_err(|cause| DaemonError::Spawn { thread: "tuning", cause })?,
        );
        let rt = real_time(&config, no_rt, mode, &rt_shared)?;
        let status = rt.summary();

        let node = galfenol_bus::ports::node("galfenold")?;
        let wait = if mode == TimingMode::Lockstep { config.daemon.sample_wait } else { WaitMode::Spin };
        let io = DaemonIo::new(&node, &names, wait)?.with_actuation_delay_ns(options.test_actuation_delay_us * 1_000);
        if let Some((tick, releases)) = options.test_stall {
            tracing::warn!(tick, releases, "test knob: the loop misses releases on purpose at this tick of every real-time run");
        }
        if options.test_actuation_delay_us > 0 {
            tracing::warn!(delay_us = options.test_actuation_delay_us, "test knob: every actuation is delayed on purpose");
        }
        tracing::info!(instance = %instance, ?mode, controller = kind.name(), runs = runs.len(), "bus up");
        tracing::info!("{}", buffer_depths(&config));
        println!(
            "galfenold: {} mode, {} at {} Hz, {} run(s), instance \"{instance}\"; {status}",
            mode.name(),
            kind.name(),
            (1.0 / config.sample_period_s()).round(),
            runs.len()
        );
        let _ = std::io::stdout().flush();
        if let Some(s) = &threads.supervisor {
            s.ready();
        }
        Ok(Self {
            config,
            instance,
            mode,
            kind,
            laws,
            engines,
            runs_csv,
            forever: options.forever,
            test_stall: options.test_stall,
            stop,
            rt,
            rt_shared,
            watch,
            feed,
            next_runs,
            generation,
            reports,
            io,
            _node: node,
            threads,
        })
    }

    /// Run the scenarios (again and again with `forever`), print each run's report and append it
    /// to `runs.csv`; then shut down (whatever happened).
    pub fn run(mut self) -> Result<Outcome, DaemonError> {
        let result = self.run_passes();
        if result.is_err() {
            // The loop may have stopped mid-run: the stage must not keep the last command.
            let _ = self.io.send(Actuation::new(0, 0, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE), true);
        }
        if self.stop.load(Ordering::Relaxed) {
            tracing::info!("stopped by signal; safe state (0 V) sent");
        }
        // The safe state went out with the last run's END_OF_RUN: only now tell systemd we stop.
        self.threads.shut_down();
        result
    }

    fn run_passes(&mut self) -> Result<Outcome, DaemonError> {
        let mut runs_csv = self.runs_csv.take();
        let total = self.laws.len();
        let mut pass = 0usize;
        let heartbeat = self.threads.supervisor.as_ref().map(|s| Arc::clone(&s.health));
        let no_heartbeat = std::sync::atomic::AtomicU64::new(0);
        loop {
            for i in 0..total {
                self.take_new_parameters()?;
                let (run_id, law) = &mut self.laws[i];
                law.reset();
                let params = LoopParams {
                    parameter_generation: self.generation,
                    test_stall: self.test_stall,
                    ..LoopParams::from_config(&self.config, *run_id, self.mode)
                };
                let shared = LoopShared {
                    stop: &self.stop,
                    heartbeat: heartbeat.as_ref().map_or(&no_heartbeat, |h| &h.heartbeat),
                    watch: &self.watch,
                    clear: &self.rt_shared.clear,
                };
                self.rt_shared.current_run.store(i64::from(*run_id), Ordering::Release);
                let result = control_loop::run(law, &self.io, &params, &mut self.feed, &shared);
                self.rt_shared.current_run.store(-1, Ordering::Release);
                let (end, _) = result.map_err(|e| match e {
                    control_loop::LoopError::Bus(b) => DaemonError::Bus(b),
                })?;
                let scenario = &self.config.scenarios[*run_id as usize];
                // The loop is done with this run; the report comes from the telemetry thread.
                let report = self.reports.recv().map_err(|_| DaemonError::TelemetryGone(scenario.name.clone()))?;
                let of = if self.forever { "∞".to_owned() } else { total.to_string() };
                println!("[{}/{of}] {report}", pass * total + i + 1);
                let _ = std::io::stdout().flush();
                // One row per run as it ends (a service running --forever keeps appending), fsynced.
                // A failed write leaves the file on its last whole row; the next run tries again.
                if let Some(w) = &mut runs_csv
                    && let Err(e) = w.append(&report)
                {
                    tracing::error!("the row of run {} is not in runs.csv: {e}", scenario.name);
                    println!("    RUNS.CSV ROW NOT WRITTEN: {e}");
                    let _ = std::io::stdout().flush();
                }
                let why = match end {
                    RunEnd::Completed => None,
                    RunEnd::Interrupted => return Ok(Outcome::Done),
                    RunEnd::IoTimeout => Some(format!(
                        "no sample from the I/O process within {} ms — is galfenol-plant-sim (or the hardware I/O process) running on instance \"{}\"?",
                        self.config.daemon.sample_timeout_ns / 1_000_000,
                        self.instance
                    )),
                    RunEnd::Faulted => Some(match crate::report::lockstep_fault(&report.counters) {
                        crate::report::LockstepFault::FollowingError => format!(
                            "following error beyond daemon.max_tracking_error_um = {} µm (lockstep has no recovery)",
                            self.config.daemon.max_tracking_error_m * 1e6
                        ),
                        crate::report::LockstepFault::Clamped => format!(
                            "{} commands in a row at the command limit (daemon.max_clamped_ticks; lockstep has no recovery)",
                            self.config.daemon.max_clamped_ticks
                        ),
                        crate::report::LockstepFault::BadSamples => format!(
                            "{} rejected samples in a row (lockstep has no recovery)",
                            self.config.daemon.max_consecutive_bad_samples
                        ),
                    }),
                };
                if let Some(why) = why {
                    eprintln!("galfenold: run {} aborted: {why}; safe state (0 V) sent", scenario.name);
                    return Ok(Outcome::Aborted);
                }
            }
            pass += 1;
            if !self.forever || self.stop.load(Ordering::Relaxed) {
                return Ok(Outcome::Done);
            }
        }
    }

    /// Between runs: rebuild the laws if the tuning thread accepted new parameters (allocates,
    /// so never during a run).
    fn take_new_parameters(&mut self) -> Result<(), DaemonError> {
        let mut latest = None;
        while let Ok(p) = self.next_runs.pop() {
            latest = Some(p);
        }
        if let Some((generation, params)) = latest
            && generation != self.generation
        {
            for (run_id, law) in &mut self.laws {
                self.engines.retire(law);
                let scenario = &self.config.scenarios[*run_id as usize];
                *law = ControlLaw::new(scenario.law_params(params), scenario.reference.clone()).map_err(DaemonError::Law)?;
                self.engines.adopt(*run_id, generation, law);
            }
            self.generation = generation;
            self.kind = params.kind;
        }
        Ok(())
    }

    /// The controller the runs use.
    pub fn controller(&self) -> ControllerKind {
        self.kind
    }

    /// The real-time status after set-up.
    pub fn realtime_status(&self) -> &RtStatus {
        &self.rt
    }
}

/// What the command line and the file decide before anything starts: the configuration (with the
/// machine's CPU checks), the instance, the mode, the runs, and `runs.csv` opened.
struct Plan {
    config: Config,
    instance: String,
    names: ServiceNames,
    mode: TimingMode,
    runs: Vec<u32>,
    runs_csv: Option<RunsCsv>,
}

impl Plan {
    fn resolve(config_path: &Path, options: &Options) -> Result<Self, DaemonError> {
        let available = galfenol_rt::system::available_cpus();
        let no_rt = options.no_rt;
        let config = galfenol_settings::load_with(config_path, |c| {
            if no_rt { Vec::new() } else { galfenol_settings::machine::daemon_cpu_problems(c, &available) }
        })?;
        let instance = options.instance.clone().unwrap_or_else(|| config.instance.clone());
        let names = ServiceNames::new(&instance).map_err(DaemonError::Instance)?;
        let mode = options.mode.unwrap_or(config.daemon.mode);
        let runs = select_scenarios(&config, &options.scenarios)?;
        if let Some(dir) = &options.trace_dir {
            std::fs::create_dir_all(dir).map_err(|e| bad("--trace-dir", format!("cannot create {}: {e}", dir.display())))?;
        }
        // runs.csv is opened (appended to, or moved aside) before anything starts: a directory
        // the daemon cannot write is refused here, naming it.
        let runs_csv = options
            .trace_dir
            .as_ref()
            .map(|dir| open_runs_csv(&dir.join("runs.csv")))
            .transpose()
            .map_err(|e| bad("--trace-dir", e.to_string()))?;
        Ok(Self { config, instance, names, mode, runs, runs_csv })
    }
}

/// The live parameter set to start with: the configuration's text with the command line's
/// controller (and `--no-learning`) applied, and the parameter file's set on top (a corrupt one is
/// refused, and the daemon says so); its generation and the parameter file, checked writable.
fn live_set(
    config_path: &Path,
    config: &Config,
    kind: ControllerKind,
    no_learning: bool,
) -> Result<(LiveConfig, u64, Option<PathBuf>), DaemonError> {
    let text = std::fs::read_to_string(config_path).map_err(|e| bad("--config", format!("cannot read {}: {e}", config_path.display())))?;
    let mut sets = vec![format!("controller.kind=\"{}\"", kind.name())];
    if no_learning {
        sets.push("controller.learning.enabled=false".into());
    }
    let live = LiveConfig::new(text, config.clone()).set(&sets).map_err(|e| {
        let flag = if no_learning { "--controller/--no-learning" } else { "--controller" };
        bad(flag, e.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))
    })?;
    let parameter_file = config.daemon.parameter_file.as_ref().map(|f| config_path.parent().unwrap_or(Path::new(".")).join(f));
    if let Some(path) = &parameter_file {
        crate::parameter_file::check_writable(path).map_err(|reason| DaemonError::ParameterFile { path: path.clone(), reason })?;
    }
    let (live, generation) = match &parameter_file {
        Some(path) => crate::parameter_file::load(path, live),
        None => (live, 0),
    };
    Ok((live, generation, parameter_file))
}

/// The check before anything moves: every selected scenario's predicted command against the
/// limit, refused before any thread or port exists. (`excite` plays its program and tracks no
/// reference.)
fn check_references(config: &Config, live: &LiveConfig, kind: ControllerKind, runs: &[u32]) -> Result<(), DaemonError> {
    let mut refusals = Vec::new();
    let checked: &[u32] = if kind == ControllerKind::Excite { &[] } else { runs };
    for &run_id in checked {
        let check = galfenol_settings::reference_check::check_scenario(&live.config.controller, &config.scenarios[run_id as usize])
            .map_err(DaemonError::Law)?;
        tracing::info!(target: "galfenold::reference", "{}", check.summary());
        for w in check.warnings() {
            tracing::warn!(target: "galfenold::reference", "{w}");
        }
        refusals.extend(check.refusal());
    }
    if refusals.is_empty() { Ok(()) } else { Err(DaemonError::Reference(refusals.join("; "))) }
}

/// Every run's control law, built (and allocated) before the loop starts.
fn build_laws(config: &Config, live: &LiveConfig, runs: &[u32]) -> Result<Vec<(u32, ControlLaw)>, DaemonError> {
    runs.iter()
        .map(|&run_id| {
            let scenario = &config.scenarios[run_id as usize];
            ControlLaw::new(scenario.law_params(live.config.controller), scenario.reference.clone()).map(|law| (run_id, law))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(DaemonError::Law)
}

/// What the machine offers (the same checks as `galfenol doctor`), logged before anything is
/// touched.
fn log_machine(config: &Config) {
    let checks = galfenol_rt::doctor::run_checks(config.daemon.cpu, config.daemon.priority);
    for line in galfenol_rt::doctor::report_lines(&checks) {
        tracing::info!(target: "galfenold::doctor", "{line}");
    }
    tracing::info!(target: "galfenold::doctor", "verdict: {:?}", galfenol_rt::doctor::Verdict::of(&checks));
    if let Some(l) = config.controller.lookahead {
        let timeout_ticks = config.plant_sim.actuation_timeout_ns.div_ceil(config.sample_period_ns()).max(1);
        tracing::info!(
            horizon_ticks = l.horizon_ticks,
            refresh_ticks = l.refresh_ticks,
            "look-ahead on: each real-time actuation carries the commands predicted for the next {} ticks (made every {} ticks on the lookahead helper); the I/O process plays them if the loop stalls",
            l.horizon_ticks.min(timeout_ticks.saturating_sub(1) as u32),
            l.refresh_ticks
        );
    }
    if galfenol_rt::system::euid() == 0 {
        tracing::warn!(
            "running as root: it works, but the daemon needs only CAP_SYS_NICE and CAP_IPC_LOCK; run it as the service user (scripts/install creates `galfenol`; config/systemd/galfenold.service grants just those two)"
        );
    }
}

/// Memory locking, pinning and SCHED_FIFO on this thread (the loop's), refused if
/// `daemon.require_rt` and it degraded; the status goes to the snapshots and the log.
fn real_time(config: &Config, no_rt: bool, mode: TimingMode, rt_shared: &RtShared) -> Result<RtStatus, DaemonError> {
    let rt = setup_realtime(&config.daemon, no_rt);
    if rt.degraded() && config.daemon.require_rt {
        return Err(DaemonError::RealTimeRequired(rt.problems.join("\n  ")));
    }
    if rt.memory_locked {
        tracing::info!(step = "stack", "{}", galfenol_rt::setup::prefault_stack(LOOP_STACK_PREFAULT_BYTES));
    }
    rt_shared.flags.store(rt.status_flags(mode == TimingMode::Lockstep), Ordering::Relaxed);
    rt_shared.priority.store(rt.fifo_priority.unwrap_or(0) as u32, Ordering::Relaxed);
    rt_shared.cpu.store(rt.cpu.map_or(-1, |c| c as i32), Ordering::Relaxed);
    let status = rt.summary();
    if rt.degraded() {
        tracing::warn!("running degraded: {status}");
    } else {
        tracing::info!("real time: {status}");
    }
    Ok(rt)
}

/// Open `runs.csv` to append to it, logging what was found (appended to, moved aside, a torn
/// last row cut).
fn open_runs_csv(path: &Path) -> Result<RunsCsv, RunsCsvError> {
    let (w, opened) = RunsCsv::open(path)?;
    match opened {
        RunsCsvOpened::New => tracing::info!(file = %path.display(), "runs.csv: a new file"),
        RunsCsvOpened::Appending { rows, torn_bytes: 0 } => {
            tracing::info!(file = %path.display(), rows, "runs.csv: appending to the existing file")
        }
        RunsCsvOpened::Appending { rows, torn_bytes } => tracing::warn!(
            file = %path.display(),
            rows,
            "runs.csv: its last row was torn (a crash in a write): {torn_bytes} bytes cut, appending after the last whole row"
        ),
        RunsCsvOpened::Rotated { old } => tracing::warn!(
            file = %path.display(),
            "runs.csv had other columns (another version): moved to {}, a new runs.csv starts",
            old.display()
        ),
    }
    Ok(w)
}

/// Stack pre-faulted on the loop thread once memory is locked (the loop's deepest call chain,
/// a control-law step inside an iceoryx2 send, uses far less).
pub const LOOP_STACK_PREFAULT_BYTES: usize = 256 * 1024;

/// How long each consumer may fall behind before it loses data, for the start-up log.
pub fn buffer_depths(config: &Config) -> String {
    let period_s = config.sample_period_s();
    let trace_s = galfenol_bus::ports::TRACE_BUFFER as f64 * galfenol_bus::telemetry::TRACE_BATCH as f64 * period_s;
    format!(
        "buffers: a telemetry client may stop for {trace_s:.2} s (trace: {} batches) and {:.1} s (status: {} snapshots) without a gap; the telemetry thread may lag the loop {:.2} s ({} records)",
        galfenol_bus::ports::TRACE_BUFFER,
        galfenol_bus::ports::STATUS_BUFFER as f64 * 0.1,
        galfenol_bus::ports::STATUS_BUFFER,
        record::RECORD_QUEUE_DEPTH as f64 * period_s,
        record::RECORD_QUEUE_DEPTH
    )
}
