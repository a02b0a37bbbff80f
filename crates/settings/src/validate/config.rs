//! The validated configuration: the types [`validate`](super::validate) builds, the only ones
//! the rest of the stack accepts.
//!
//! Plain data with the units in the names; nothing here checks, reads or starts anything (the
//! rules are in the section modules beside this one).

use galfenol_control::{ControlLawParams, Reference};
use galfenol_twin::TwinParams;

/// A validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The scenario family ("lab", "paper", …).
    pub family: String,
    /// The control law; `kind` is the configured controller, experiments may override it.
    pub controller: ControlLawParams,
    /// Scenarios in file order, at least one.
    pub scenarios: Vec<Scenario>,
    /// Every `[twin.NAME]` by name, without a disturbance (a scenario adds its own).
    pub twins: std::collections::BTreeMap<String, galfenol_twin::TwinParams>,
    /// Instance prefix of the bus services.
    pub instance: String,
    pub daemon: DaemonConfig,
    pub plant_sim: PlantSimConfig,
    /// The directory the file was in: `file` references are relative to it (a live parameter
    /// set re-validates the text from here).
    pub source_dir: std::path::PathBuf,
}

/// Timing mode of the daemon.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimingMode {
    /// The daemon is the clock: it wakes on absolute deadlines.
    Realtime,
    /// Simulated time: the daemon steps as soon as the expected sample arrives.
    Lockstep,
}

/// What the loop does after missing a release.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverrunPolicy {
    /// Drop the missed releases and re-phase the schedule from now.
    Skip,
    /// Keep the schedule: run the missed ticks back to back.
    CatchUp,
}

/// What the daemon does when the I/O is healthy again after a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecoveryPolicy {
    /// Re-initialize the observers and resume, the command limit ramping up from 0 V.
    Resume,
    /// Stay in fault (safe state) until an operator clears it (`galfenol clear-fault`).
    Hold,
}

/// How a process waits for its peer's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Sleep on an iceoryx2 event until notified.
    Event,
    /// Busy-poll the subscriber.
    Spin,
    /// (I/O process only) Sleep on a periodic timer on the release grid (carried in each
    /// actuation): a simulator wakes at each release and publishes the next sample once the
    /// actuation is in; a DAQ device wakes at each sample instant. No event per tick; events
    /// still wake it between runs and in lockstep (simulated time has no grid).
    Clock,
}

impl WaitMode {
    /// The name used in configuration files and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            WaitMode::Event => "event",
            WaitMode::Spin => "spin",
            WaitMode::Clock => "clock",
        }
    }
}

/// Every wait mode by its name, in the order error messages list them: the daemon accepts the
/// first two, an I/O process all three.
pub(super) fn wait_options() -> [(&'static str, WaitMode); 3] {
    [WaitMode::Event, WaitMode::Spin, WaitMode::Clock].map(|w| (w.name(), w))
}

/// `[daemon]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonConfig {
    pub mode: TimingMode,
    pub cpu: usize,
    pub helper_cpus: Vec<usize>,
    pub priority: u8,
    pub require_rt: bool,
    pub overrun_policy: OverrunPolicy,
    pub max_consecutive_misses: u32,
    pub max_consecutive_bad_samples: u32,
    pub max_abs_displacement_m: f64,
    /// Fault when |x_d − y| of a good sample exceeds this, m.
    pub max_tracking_error_m: f64,
    /// Fault after this many commands in a row at the limit.
    pub max_clamped_ticks: u32,
    pub watch_io_pid: bool,
    pub on_recovery: RecoveryPolicy,
    pub recovery_ticks: u32,
    pub resume_ramp_ns: u64,
    pub start_delay_ns: u64,
    pub sample_wait: WaitMode,
    pub sample_timeout_ns: u64,
    pub cpu_dma_latency: bool,
    /// Yield once after each actuation (real time), for an I/O process at the daemon's priority.
    pub yield_to_io: bool,
    /// Live tuning's parameter file, as written (relative paths are the loader's to resolve).
    pub parameter_file: Option<std::path::PathBuf>,
}

/// `[plant_sim]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantSimConfig {
    pub cpu: usize,
    /// 0: the normal scheduler.
    pub priority: u8,
    pub wait: WaitMode,
    pub spin_budget_ns: u64,
    pub actuation_timeout_ns: u64,
    /// When sample k is taken relative to the release t_k, in ns (≤ 0).
    pub adc_offset_ns: i64,
    /// The I/O side's hard ceiling, ±V (finite, > 0, ≥ `controller.command_limit_v`).
    pub command_ceiling_v: f64,
}

/// A validated scenario (DESIGN §6).
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub twin_name: String,
    pub disturbance_name: Option<String>,
    /// x_d(t) in m.
    pub reference: Reference,
    /// Run even when the model predicts a command beyond the limit (the check warns).
    pub allow_clamping: bool,
    pub duration_s: f64,
    /// Number of control ticks: round(duration · f_s).
    pub ticks: u64,
    /// [start, end] in s.
    pub error_window_s: [f64; 2],
    /// The twin, with this scenario's disturbance.
    pub twin: TwinParams,
    /// This scenario's learning gain and cut-off (γ, f_c), where it sets them: they replace
    /// `[controller.learning]`'s when learning is enabled.
    pub learning_gain: Option<f64>,
    pub learning_cutoff_hz: Option<f64>,
}

impl Scenario {
    /// The control law's parameters for this scenario: `controller` with this scenario's learning
    /// gain and cut-off when it learns. Every place that builds a law for a scenario goes through
    /// here.
    pub fn law_params(&self, controller: ControlLawParams) -> ControlLawParams {
        let learning = controller.learning.map(|l| galfenol_control::learning::LearningParams {
            gain: self.learning_gain.unwrap_or(l.gain),
            cutoff_hz: self.learning_cutoff_hz.unwrap_or(l.cutoff_hz),
            ..l
        });
        ControlLawParams { learning, ..controller }
    }
}

impl Config {
    pub fn sample_period_s(&self) -> f64 {
        self.controller.sample_period_s
    }

    pub fn scenario(&self, name: &str) -> Option<&Scenario> {
        self.scenarios.iter().find(|s| s.name == name)
    }
}
