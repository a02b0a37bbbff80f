//! The command-line grammar (clap). Only parsing; no behaviour.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "galfenol", version, about = "Experiments, model checks and tools for the galfenol nanopositioning stack", long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run scenarios × controllers on the twin (paper's Table 2).
    ///
    /// Run scenarios × controllers in-process against the digital twin and print the results table
    /// (DESIGN §6–7, the paper's Table 2).
    Experiment(ExperimentArgs),
    /// Open-loop sines into the twin vs the nominal model (Fig. 6).
    ///
    /// The Fig. 6 analogue: a 10 V open-loop sine at 1 Hz and 100 Hz into the twin against the
    /// nominal model with and without amplifier dynamics.
    Model(ModelArgs),
    /// Identify a stage: excite it, fit the model, write model.toml.
    ///
    /// Identify a stage (DESIGN §10): play an excitation (multisine, decaying sine loops, a
    /// command CSV) open loop into the twin, in-process or through the processes (--ipc), estimate the FRFs of u → I and u → y, fit K1 and τ,
    /// then the Bouc-Wen and mechanics parameters, and write DIR/model.toml, the record, the FRF
    /// and the report figures (Bode with uncertainty, loops, residuals).
    Identify(IdentifyArgs),
    /// Measure the running loop's frequency response.
    ///
    /// The live frequency response of a running loop: add a multisine probe to the running
    /// controller's command for N periods (a live parameter set, removed again on every way out),
    /// capture the ticks it played on from the trace, and estimate the plant u → y, the input
    /// sensitivity r → u and the process sensitivity r → y with their uncertainty; write DIR/frf.csv,
    /// DIR/frf-record.csv and a Bode figure.
    Frf(FrfArgs),
    /// Check each scenario's command against the limit.
    ///
    /// The check before anything moves: for every scenario, the command the controller's model
    /// predicts over the whole reference (feedforward with perfect tracking) and where it peaks;
    /// refuses (exit 2) a scenario whose peak exceeds the command limit, warns when the reference
    /// has content above the DOB bandwidth. `run`, `experiment` and the daemon run it too.
    CheckReference(CheckReferenceArgs),
    /// Start the simulator and the daemon and run the scenarios.
    ///
    /// Start the plant simulator and the real-time daemon, run the scenarios one after the other and
    /// print each run's tracking error and latencies; Ctrl-C stops both cleanly. With
    /// --stall-at-s S|steepest --stall-ticks L the loop misses L releases in every run, and each
    /// run's report says how many ticks the I/O side held the last command or played a predicted
    /// one over.
    Run(RunArgs),
    /// Watch a running daemon: error, x_d and y, latency (TUI).
    ///
    /// Watch a running daemon: tracking error, x_d and y, latency percentiles, counters and
    /// real-time status (a TUI; --plain prints one line per second).
    Monitor(MonitorArgs),
    /// Record a running daemon's trace and latency histograms.
    ///
    /// Record a running daemon's trace to CSV and its latency histograms to an HdrHistogram
    /// interval log (.hlog), gapless or with every gap reported.
    Record(RecordArgs),
    /// Carry an instance's telemetry between hosts over zenoh.
    ///
    /// Carry an instance's telemetry between hosts over zenoh: `export` on the daemon's host,
    /// `import` on the watching host, where `galfenol monitor` and `galfenol record` then work as
    /// locally. Read-only unless both sides pass --allow-operator-requests; the I/O services are
    /// never carried.
    Bridge(BridgeArgs),
    /// Serve a running daemon's telemetry to Foxglove.
    ///
    /// Serve a running daemon's telemetry to Foxglove over the Foxglove WebSocket protocol: the
    /// per-tick trace, status counters, RT status and latency percentiles as JSON channels, and the
    /// live parameters (only with --allow-tuning). Every connection needs the token in the URL it
    /// prints; browser pages only from --allow-origin.
    Foxglove(FoxgloveArgs),
    /// Draw figures (PNG, SVG) from an experiment or a recording.
    ///
    /// Figures (PNG and SVG): tracking and hysteresis loops from an experiment's output directory,
    /// tracking and latency percentiles from a recording.
    Plot(PlotArgs),
    /// Report this host's real-time set-up and what to change.
    ///
    /// Report what is really in effect for real time (PREEMPT_RT, throttling, RT group scheduling,
    /// isolcpus, nohz_full, IRQ affinity, governor, cpu_dma_latency, limits, capabilities, whether
    /// SCHED_FIFO works) and what to change. Exit status: 0 ready, 1 degraded, 3 not ready.
    Doctor(DoctorArgs),
    /// Load-test jitter on the 2-core layout against cyclictest.
    ///
    /// Load-test the 2-core layout: galfenold (and cyclictest, same period, priority and CPU)
    /// under idle, CPU, memory/IO and scheduler-storm load. Per profile: wake lateness beside
    /// cyclictest's, overruns, late samples, and what the jitter costs in tracking: max |x_d −
    /// y_meas| ("measured") and max |x_d − y_true| ("true") over the 1hz error window, from the
    /// daemon's trace, with the look-ahead enabled and without (--lookahead both, the default: two
    /// daemon runs per profile) and the ticks the I/O side played a prediction or held the last
    /// command over. Writes loadtest.csv, the .hlog files, a lateness PNG and
    /// loadtest-error-vs-latency.png (per-tick |error| against end-to-end latency).
    Loadtest(LoadtestArgs),
    /// Acknowledge a latched fault so the daemon resumes.
    ///
    /// Acknowledge a latched fault (`daemon.on_recovery = "hold"`, or a following-error or clamp
    /// fault): accepted only while the daemon awaits it and its I/O is healthy, then it resumes
    /// (observers re-initialized, command ramped up); otherwise refused with the reason, never
    /// remembered for later.
    ClearFault(ClearFaultArgs),
    /// Show, save or compare the daemon's live parameter set.
    ///
    /// Show the daemon's live parameter set (TOML), its generation and who applied each one;
    /// or save it to a file, or compare it with one.
    Params(ParamsArgs),
    /// Change live parameters while the daemon runs (KEY=VALUE…).
    ///
    /// Change live parameters while the daemon runs: KEY=VALUE… (e.g. controller.dob.bandwidth_hz=450
    /// controller.kind=hob), all applied together at a tick boundary, bumplessly, or none (exit 2
    /// with the key and the reason). Exit 3: applied, but the daemon could not save it to its
    /// parameter file (the reason is printed): it will not survive a restart.
    Set(SetArgs),
    /// Apply a parameter-set file to the running daemon.
    ///
    /// Apply a parameter-set file ([controller] and/or [model] tables, the configuration's format).
    /// Exit 0 applied, 2 refused, 3 applied but not saved to the parameter file.
    Apply(ApplyArgs),
    /// Switch the running controller bumplessly.
    ///
    /// Switch the running controller (nocomp, pid, hob, hobdob) bumplessly. Exit 0 applied, 2
    /// refused, 3 applied but not saved to the parameter file.
    Switch(SwitchArgs),
    /// Check a running I/O process against the I/O contract.
    ///
    /// Play the daemon's side of the I/O contract against a running I/O process (the simulator
    /// or a lab's hardware I/O process) and check every rule, 14 rows from the ARM answer to the
    /// predicted commands (played, then held, then the safe state at the actuation timeout): a
    /// table of pass / fail with the evidence. Exit status: 0 every rule holds, 1 one fails, 2
    /// bad input.
    IoCheck(IoCheckArgs),
    /// Throw a seeded schedule of faults at a real-time daemon.
    ///
    /// The chaos soak: start a real-time daemon and simulator and throw a seeded schedule of faults
    /// at them (the I/O process killed and stopped, bad samples of every kind, clients killed and
    /// stopped, a tuning flood, valid and invalid parameter sets, a recorder on a full tmpfs, CPU
    /// hogs); judge each from the daemon's trace, log and runs.csv, and print the table per kind.
    /// Exit status: 0 every fault survived, 1 one was not, 2 bad input.
    Chaos(ChaosArgs),
}

#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("length").args(["duration_s", "faults"])))]
pub struct ChaosArgs {
    /// Run faults until their estimated time reaches this many seconds (each kind first once).
    #[arg(long, value_name = "S", value_parser = clap::value_parser!(u64).range(1..=86_400))]
    pub duration_s: Option<u64>,
    /// Run exactly this many faults, each kind at least once (at least 15) [default: 16].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub faults: Option<u64>,
    /// Seed of the schedule: the same seed (and the same configuration bounds) gives the same faults.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Configuration of the daemon and the simulator (the soak adds a long scenario to a copy).
    #[arg(long, value_name = "FILE", default_value = "config/default.toml")]
    pub config: PathBuf,
    /// Instance for the soak's own daemon (refused if a daemon already runs there).
    #[arg(long, value_name = "NAME", default_value = "chaos")]
    pub instance: String,
    /// Directory for the logs, runs.csv, chaos.csv and chaos-summary.csv.
    #[arg(long, value_name = "DIR", default_value = "out/chaos")]
    pub out: PathBuf,
    /// Keep the daemon's per-tick trace CSV (10 000 rows a second) in DIR/daemon.
    #[arg(long)]
    pub keep_trace: bool,
}

#[derive(Debug, Args)]
pub struct IoCheckArgs {
    /// Instance of the I/O process to check (no daemon may be running on it).
    #[arg(long, value_name = "NAME")]
    pub instance: String,
    /// Configuration: the sample rate (controller.sample_rate_hz), the actuation timeout
    /// (plant_sim.actuation_timeout_ms: rows 9 and 14), the command ceiling
    /// (plant_sim.command_ceiling_v) and the scenario count (run ids) are taken from it.
    #[arg(long, value_name = "FILE", default_value = "config/default.toml")]
    pub config: PathBuf,
    /// The process drives hardware: a LOCKSTEP (simulated-time) ARM must be refused.
    #[arg(long)]
    pub hardware: bool,
    /// The I/O process's hard command ceiling ±V, if not the file's plant_sim.command_ceiling_v
    /// (a hardware I/O process with its own): row 13 sends commands beyond it, so a correct
    /// process outputs full scale (the ceiling) for a few periods. At least 1 V.
    #[arg(long, value_name = "V")]
    pub command_ceiling_v: Option<f64>,
    /// SCHED_FIFO priority of io-check's session thread (0: the normal scheduler; refused
    /// privileges leave it on the normal scheduler, said in the output).
    #[arg(long, value_name = "N", default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub priority: u8,
}

#[derive(Debug, Args)]
pub struct LoadtestArgs {
    /// Configuration (placement, priority and the 1hz scenario are taken from it).
    #[arg(long, value_name = "FILE", default_value = "config/default.toml")]
    pub config: PathBuf,
    /// Seconds per profile and per tool (the daemon runs whole 3 s 1hz runs: rounded up; with
    /// --lookahead both it runs them twice, so a profile takes about 2 × daemon + cyclictest).
    #[arg(long, value_name = "S", default_value_t = 10)]
    pub duration_s: u64,
    /// Profiles, comma-separated: idle, cpu (stress-ng), memio (stress-ng), sched (hackbench).
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_value = "idle,cpu,memio,sched")]
    pub profiles: Vec<String>,
    /// Directory for the .hlog files and the PNG/SVG.
    #[arg(long, value_name = "DIR", default_value = "out/loadtest")]
    pub out: PathBuf,
    /// The daemon's [controller.lookahead] in each profile: both (one run with it enabled, one
    /// without, whatever the configuration says: what riding through the load's stalls buys;
    /// the daemon's share of the time doubles), on, or off.
    #[arg(long, value_enum, value_name = "WHICH", default_value = "both")]
    pub lookahead: LoadtestLookahead,
}

/// Which look-ahead `galfenol loadtest` runs the daemon with in each profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LoadtestLookahead {
    /// Twice: `[controller.lookahead] enabled = true`, then `false`.
    Both,
    /// Once, enabled.
    On,
    /// Once, disabled.
    Off,
}

impl LoadtestLookahead {
    /// The `enabled` value of each of the daemon's runs, in order.
    pub fn enabled(self) -> &'static [bool] {
        match self {
            Self::Both => &[true, false],
            Self::On => &[true],
            Self::Off => &[false],
        }
    }
}

#[derive(Debug, Args)]
pub struct DoctorArgs {
    /// Take the loop's CPU and priority from this configuration file.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The loop's CPU (without --config).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub cpu: usize,
    /// The loop's SCHED_FIFO priority (without --config).
    #[arg(long, value_name = "P", default_value_t = 80)]
    pub priority: u8,
}

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// An experiment's output directory (e.g. out/paper), or a recording's PREFIX (PREFIX.csv and
    /// PREFIX.hlog).
    #[arg(long, value_name = "PATH")]
    pub input: PathBuf,
    /// Directory for the figures.
    #[arg(long, value_name = "DIR", default_value = "out/figures")]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct ClearFaultArgs {
    #[command(flatten)]
    pub tune: TuneArgs,
}

#[derive(Debug, Args)]
pub struct MonitorArgs {
    #[command(flatten)]
    pub daemon: InstanceArg,
    /// One line per second on stdout instead of the TUI.
    #[arg(long)]
    pub plain: bool,
    /// Window of the error figures, charts and latency percentiles, in s.
    #[arg(long, value_name = "S", default_value_t = 2.0)]
    pub window_s: f64,
    /// With --plain: exit after this many lines.
    #[arg(long, value_name = "N")]
    pub lines: Option<u64>,
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub daemon: InstanceArg,
    /// Output prefix: writes PREFIX.csv and PREFIX.hlog, or PREFIX.mcap with --format mcap.
    #[arg(long, value_name = "PREFIX")]
    pub out: std::path::PathBuf,
    /// csv (the trace as CSV, the histograms as an HdrHistogram .hlog) or mcap (one MCAP file with
    /// the trace, status, RT, latency and histogram channels, for Foxglove and PlotJuggler).
    #[arg(long, value_enum, value_name = "FORMAT", default_value = "csv")]
    pub format: RecordFormat,
    /// Stop after this many seconds [default: until Ctrl-C, `stop` on stdin, or the trigger's window].
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Stop once this many ticks are written (a run of N ticks recorded whole, however long it takes).
    #[arg(long, value_name = "N")]
    pub ticks: Option<u64>,
    /// Start paused; type `start` / `stop` / `quit` on stdin to control the recording.
    #[arg(long)]
    pub paused: bool,
    /// Capture only around a trigger: `error-um=X` (|error| above X µm), `overrun`, `clamped` or `fault`.
    #[arg(long, value_name = "WHAT")]
    pub trigger: Option<String>,
    /// With --trigger: seconds kept before the trigger.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub pre_s: f64,
    /// With --trigger: seconds recorded after the trigger.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub post_s: f64,
    /// Wait for the daemon (up to this many seconds) instead of failing when none is running.
    #[arg(long, value_name = "S")]
    pub wait_s: Option<f64>,
}

#[derive(Debug, Args)]
pub struct BridgeArgs {
    /// export (on the daemon's host) or import (on the watching host).
    #[arg(value_enum)]
    pub side: BridgeSide,
    #[command(flatten)]
    pub link: LinkArgs,
    /// Print what each route carried every S seconds (on stderr).
    #[arg(long, value_name = "S")]
    pub report_s: Option<f64>,
}

/// What `galfenol record` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RecordFormat {
    /// PREFIX.csv and PREFIX.hlog.
    Csv,
    /// PREFIX.mcap.
    Mcap,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BridgeSide {
    Export,
    Import,
}

#[derive(Debug, Args)]
pub struct LinkArgs {
    #[command(flatten)]
    pub daemon: InstanceArg,
    /// zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh endpoint of the other side to connect to, e.g. tcp/192.168.1.20:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A zenoh configuration file (JSON5: TLS, access control); --listen/--connect replace its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Also carry operator requests (clear-fault, live tuning) from the watching host to the
    /// daemon and the replies back. Both sides must pass it. Secure the link first (docs/remote.md).
    #[arg(long)]
    pub allow_operator_requests: bool,
    /// Keep the bridge off this CPU (the loop's; "none": anywhere).
    #[arg(long, value_name = "CPU", default_value = "1")]
    pub avoid_cpu: String,
}

#[derive(Debug, Args)]
pub struct FoxgloveArgs {
    #[command(flatten)]
    pub daemon: InstanceArg,
    /// Address to listen on, HOST:PORT (port 0: any free port, printed at start). Only loopback
    /// by default: to serve another host, name its interface and mind who can reach it.
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:8765")]
    pub listen: String,
    /// Publish every n-th tick of the trace (1: all 10 000 per second).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub every: u64,
    /// Serve the live parameters to Foxglove clients and let them change the live keys (the
    /// daemon validates each set, all keys or none). Without it, parameters are not served. On
    /// an address other than loopback only with --tls-cert/--tls-key.
    #[arg(long)]
    pub allow_tuning: bool,
    /// Let a browser page from this Origin connect (exact match, e.g. https://app.foxglove.dev;
    /// repeatable). Pages from any other Origin are refused; programs that send no Origin are
    /// judged by the token alone.
    #[arg(long, value_name = "ORIGIN")]
    pub allow_origin: Vec<String>,
    /// Ask no token of connecting clients (loopback only). By default each connection must
    /// carry the token printed at start and written, readable by this user only, to
    /// <iceoryx2 root>/galfenol-foxglove-<instance>-<port>.token (/tmp/iceoryx2/ or
    /// $GALFENOL_IPC_ROOT).
    #[arg(long)]
    pub no_token: bool,
    /// Serve wss:// with this certificate chain (PEM); with --tls-key.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Instance prefix of the bus services [default: bus.instance of the file].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// "realtime" or "lockstep" [default: daemon.mode of the file].
    #[arg(long, value_name = "MODE")]
    pub mode: Option<String>,
    /// Run only these scenarios (repeatable) [default: all].
    #[arg(long = "scenario", value_name = "NAME", num_args = 1..)]
    pub scenarios: Vec<String>,
    /// Controller: nocomp, pid, hob or hobdob [default: controller.kind of the file].
    #[arg(long, value_name = "NAME")]
    pub controller: Option<String>,
    /// Write the daemon's traces (experiment CSV format) here.
    #[arg(long, value_name = "DIR")]
    pub trace_dir: Option<PathBuf>,
    /// Skip the real-time set-up in both processes (runs degraded, says so).
    #[arg(long)]
    pub no_rt: bool,
    /// Run without learning control even where [controller.learning] enables it.
    #[arg(long)]
    pub no_learning: bool,
    /// Stall the controller in every run from this time, s, or `steepest` (where the reference
    /// moves fastest in its error window; the same tick in every run, so one scenario or
    /// scenarios whose steepest points coincide): the loop misses --stall-ticks releases and
    /// the I/O side plays what it has (DESIGN §13). Real time only.
    #[arg(long, value_name = "S|steepest", requires = "stall_ticks", allow_negative_numbers = true)]
    pub stall_at_s: Option<String>,
    /// With --stall-at-s: the stall's length, releases missed (ticks).
    #[arg(long, value_name = "L", requires = "stall_at_s")]
    pub stall_ticks: Option<u64>,
}

#[derive(Debug, Args)]
pub struct CheckReferenceArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Check only these scenarios (repeatable) [default: all].
    #[arg(long = "scenario", value_name = "NAME", num_args = 1..)]
    pub scenarios: Vec<String>,
    /// Controller whose DOB bandwidth the reference is compared with: nocomp, pid, hob or hobdob
    /// [default: controller.kind of the file].
    #[arg(long, value_name = "NAME")]
    pub controller: Option<String>,
}

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Directory for the traces and summary.csv [default: out/<family>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run only these scenarios (repeatable; default: all, in file order).
    #[arg(long = "scenario", value_name = "NAME", num_args = 1..)]
    pub scenarios: Vec<String>,
    /// Controllers to run, comma-separated: nocomp, pid, hob, hobdob.
    #[arg(long = "controller", value_name = "LIST", value_delimiter = ',', default_value = "nocomp,pid,hob,hobdob")]
    pub controllers: Vec<String>,
    /// Seed of the sensor noise, replacing each twin's configured seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Run without sensor noise (deterministic twin; no command-noise figure).
    #[arg(long)]
    pub noise_free: bool,
    /// Worker threads [default: the number of CPUs].
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Use this model instead of the configuration's: a file of [model] tables, such as the
    /// model.toml that `galfenol identify` writes.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Run every scenario against this twin instead of its own (a [twin.NAME] of the configuration).
    #[arg(long, value_name = "NAME")]
    pub twin: Option<String>,
    /// Run through the real processes (galfenol-plant-sim and galfenold in lockstep over
    /// iceoryx2) instead of in-process; the results and files are the same.
    #[arg(long)]
    pub ipc: bool,
    /// With --ipc: skip the real-time set-up of the processes.
    #[arg(long, requires = "ipc")]
    pub no_rt: bool,
    /// Run without learning control even where [controller.learning] enables it (the DOB keeps
    /// its own bandwidth): the comparison run.
    #[arg(long)]
    pub no_learning: bool,
    /// Stall the controller in every run from this time, s, or `steepest` (where the reference
    /// moves fastest in the error window): the twin gets what the I/O side plays (DESIGN §13).
    #[arg(long, value_name = "S|steepest", requires = "stall_ticks", conflicts_with = "ipc")]
    pub stall_at_s: Option<String>,
    /// With --stall-at-s: the stall's length, ticks.
    #[arg(long, value_name = "L", requires = "stall_at_s")]
    pub stall_ticks: Option<u64>,
}

#[derive(Debug, Args)]
pub struct ModelArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Directory for the traces [default: out/<family>].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Twin to compare against [default: the first scenario's twin].
    #[arg(long, value_name = "NAME")]
    pub twin: Option<String>,
    /// Compare this model instead of the configuration's (a file of [model] tables, such as the
    /// model.toml that `galfenol identify` writes).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Amplitude of the open-loop sine in V (faded in and timed like the paper scenario of the same
    /// frequency, DESIGN §6).
    #[arg(long, value_name = "V", default_value_t = 10.0)]
    pub amplitude_v: f64,
}

#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Configuration file: its [model] is the start of the fit (b0 and alpha are held at its
    /// values) and controller.command_limit_v the limit no excitation may exceed.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Twin to identify, in-process or, with --ipc, served by galfenol-plant-sim [default: the
    /// first scenario's twin].
    #[arg(long, value_name = "NAME")]
    pub twin: Option<String>,
    /// Directory for model.toml, the record, the FRF and the report [default: out/<family>/identify].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Excited band of the multisine, LO..HI in Hz.
    #[arg(long, value_name = "LO..HI", default_value = "5..500")]
    pub band: String,
    /// Peak of the multisine, V [default: 60 % of the command limit].
    #[arg(long, value_name = "V")]
    pub amplitude_v: Option<f64>,
    /// Length of one multisine period, s (the frequency resolution is its inverse).
    #[arg(long, value_name = "S", default_value_t = 0.4)]
    pub period_s: f64,
    /// Measured multisine periods (after one transient period): the noise estimate comes from them.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub periods: usize,
    /// Multisine spectrum: flat, or the amplitude falling as f^-SLOPE (e.g. "power:1").
    #[arg(long, value_name = "SHAPE", default_value = "flat")]
    pub spectrum: String,
    /// Seed of the multisine's random phases.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub phase_seed: u64,
    /// First (largest) peak of the decaying sine loops, V [default: 95 % of the command limit];
    /// 0 leaves the loops out.
    #[arg(long, value_name = "V")]
    pub loops_v: Option<f64>,
    /// Frequency of the loops, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 1.0)]
    pub loops_hz: f64,
    /// Cycles of the loops (the amplitude falls geometrically to 20 % of the limit).
    #[arg(long, value_name = "N", default_value_t = 6)]
    pub loops_cycles: usize,
    /// Also play this command (CSV with a command_v column, one row per sample, optionally t_s)
    /// and fit on it.
    #[arg(long, value_name = "FILE")]
    pub command_csv: Option<PathBuf>,
    /// Seed of the twin's sensor noise, replacing the configured one.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Threads for the fit [default: the number of CPUs].
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Play the excitation through the real processes: galfenol-plant-sim (the twin behind the
    /// I/O contract) and galfenold running the `excite` controller, in lockstep; the record is the
    /// daemon's trace. The way it runs against a hardware I/O process.
    #[arg(long)]
    pub ipc: bool,
    /// With --ipc: in real time at the configured rate instead of lockstep.
    #[arg(long, requires = "ipc")]
    pub realtime: bool,
    /// With --ipc: skip the real-time set-up of the processes.
    #[arg(long, requires = "ipc")]
    pub no_rt: bool,
}

#[derive(Debug, Args)]
pub struct FrfArgs {
    #[command(flatten)]
    pub tune: TuneArgs,
    /// Peak of the probe multisine, V (the daemon refuses one beyond its command limit).
    #[arg(long, value_name = "V", allow_negative_numbers = true)]
    pub amplitude_v: f64,
    /// Excited band, LO..HI in Hz.
    #[arg(long, value_name = "LO..HI", default_value = "5..500")]
    pub band: String,
    /// Length of one period, s (the frequency resolution is its inverse).
    #[arg(long, value_name = "S", default_value_t = 0.1)]
    pub period_s: f64,
    /// Measured periods, after one fading-in period and before one fading out (at least 4: the
    /// noise estimate comes from their spread).
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub periods: usize,
    /// Spectrum: flat, or the amplitude falling as f^-SLOPE (e.g. "power:1").
    #[arg(long, value_name = "SHAPE", default_value = "flat")]
    pub spectrum: String,
    /// Seed of the random phases.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub seed: u64,
    /// Directory for frf.csv, frf-record.csv and the figure [default: out/frf].
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Set the probe only once the run in progress has run this long (past the reference's
    /// fade-in and the loop's start); the probe never plays from a run's start.
    #[arg(long, value_name = "S", default_value_t = 1.0, allow_negative_numbers = true)]
    pub settle_s: f64,
    /// Give up (and remove the probe) if it is not captured within this many seconds.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub timeout_s: f64,
}

/// The daemon a client talks to: every command that attaches to a running daemon (monitor,
/// record, the tuning commands, clear-fault, frf, bridge, foxglove) takes it.
#[derive(Debug, Clone, clap::Args)]
pub struct InstanceArg {
    /// Instance of the daemon (its configuration's bus.instance; a bridge uses the same name on
    /// both hosts).
    #[arg(long, value_name = "NAME", default_value = "galfenol")]
    pub instance: String,
}

/// The configuration file of a command that needs one (run, check-reference, experiment, model).
#[derive(Debug, Clone, clap::Args)]
pub struct ConfigArg {
    /// Configuration file (config/default.toml: the lab stage; config/paper.toml: the paper's).
    #[arg(long = "config", value_name = "FILE")]
    pub path: PathBuf,
}

/// What every tuning command shares.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    #[command(flatten)]
    pub daemon: InstanceArg,
    /// How long to wait for the daemon's reply.
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    pub wait_s: f64,
}

/// How a change takes effect (`set`, `apply`, `switch`).
#[derive(Debug, clap::Args)]
pub struct ChangeArgs {
    /// Fade of the switch in ms [default: the daemon's, 20].
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    pub fade_ms: Option<f64>,
    /// Take effect at this tick of the run in progress, not at once.
    #[arg(long, value_name = "TICK")]
    pub at_tick: Option<u64>,
}

#[derive(Debug, clap::Args)]
pub struct ParamsArgs {
    #[command(flatten)]
    pub tune: TuneArgs,
    /// Write the live parameter set to this file (`galfenol apply` takes it back).
    #[arg(long, value_name = "FILE", conflicts_with = "diff")]
    pub save: Option<std::path::PathBuf>,
    /// Show how this file differs from the live parameter set.
    #[arg(long, value_name = "FILE")]
    pub diff: Option<std::path::PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct SetArgs {
    #[command(flatten)]
    pub change: ChangeArgs,
    /// KEY=VALUE, one or more (keys of [controller] and [model]).
    #[arg(value_name = "KEY=VALUE")]
    pub assignments: Vec<String>,
    #[command(flatten)]
    pub tune: TuneArgs,
}

#[derive(Debug, clap::Args)]
pub struct ApplyArgs {
    #[command(flatten)]
    pub change: ChangeArgs,
    /// A TOML file with [controller] and/or [model] tables.
    #[arg(value_name = "FILE")]
    pub file: std::path::PathBuf,
    #[command(flatten)]
    pub tune: TuneArgs,
}

#[derive(Debug, clap::Args)]
pub struct SwitchArgs {
    #[command(flatten)]
    pub change: ChangeArgs,
    /// nocomp, pid, hob or hobdob.
    #[arg(value_name = "CONTROLLER")]
    pub controller: String,
    #[command(flatten)]
    pub tune: TuneArgs,
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// `galfenol --help` lists each command on one line of at most 80 characters, as cargo and
    /// git do; the paragraph is in the command's own `--help`.
    #[test]
    fn the_command_list_is_one_short_line_per_command() {
        let mut cli = Cli::command();
        let help = cli.render_help().to_string();
        for line in help.lines() {
            assert!(line.chars().count() <= 80, "longer than 80 characters: {line:?}");
        }
        let mut commands = 0;
        for sub in cli.get_subcommands().filter(|s| s.get_name() != "help") {
            commands += 1;
            let name = sub.get_name();
            let listed: Vec<&str> = help.lines().filter(|l| l.trim_start().starts_with(&format!("{name} "))).collect();
            assert_eq!(listed.len(), 1, "`{name}` is listed on {} lines of:\n{help}", listed.len());
            let about = sub.get_about().map(ToString::to_string).unwrap_or_default();
            assert!(!about.is_empty() && !about.contains('\n'), "`{name}` has no one-line summary: {about:?}");
            let long = sub.get_long_about().map(ToString::to_string).unwrap_or_default();
            assert!(long.len() > about.len(), "`{name}` has no paragraph for its own --help");
        }
        assert!(commands >= 20, "{commands} commands listed");
    }
}
