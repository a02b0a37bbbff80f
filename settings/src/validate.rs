//! Validation: every value of a [`RawConfig`] checked against its physical range and the others,
//! producing the [`Config`] the rest of the stack runs on.
//!
//! All problems are collected, not just the first, each with its key path. Nothing here reads
//! files, and a `Config` that exists is a config that can run.

use crate::error::Problem;
use crate::location::KeyPath;
use crate::raw::*;
use galfenol_control::reference::MAX_SINES;
use galfenol_control::{
    AmplifierParams, BoucWenParams, ControlLaw, ControlLawParams, ControllerKind, DobParams, MechanicsParams, NominalModel, PidParams,
    QFilterKind, Reference, Sine,
};
use galfenol_twin::{StructuralMode, Twin, TwinParams};
use std::collections::BTreeSet;

/// A validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The scenario family ("lab", "paper", …).
    pub family: String,
    /// The control law; `kind` is the configured controller, experiments may override it.
    pub controller: ControlLawParams,
    /// Scenarios in file order, at least one.
    pub scenarios: Vec<Scenario>,
    /// Instance prefix of the bus services.
    pub instance: String,
    pub daemon: DaemonConfig,
    pub plant_sim: PlantSimConfig,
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

/// A simulator placement that cannot work beside the daemon on its CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlacementProblem {
    /// A SCHED_FIFO spinner on the daemon's CPU (a problem of `plant_sim.wait`).
    FifoSpinner { cpu: usize },
    /// Above the daemon's priority on its CPU (a problem of `plant_sim.priority`).
    AboveDaemon { daemon_priority: u8, cpu: usize },
    /// At the daemon's priority without the clocked wait (a problem of `plant_sim.priority`).
    EqualNotClocked { daemon_priority: u8, cpu: usize, wait: WaitMode },
}

impl std::fmt::Display for PlacementProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            PlacementProblem::FifoSpinner { cpu } => write!(
                f,
                "a SCHED_FIFO spinner on the daemon's CPU {cpu} starves or livelocks it; use wait = \"clock\" or \"event\", another CPU, or priority = 0"
            ),
            PlacementProblem::AboveDaemon { daemon_priority, cpu } => write!(
                f,
                "must not be above the daemon's priority ({daemon_priority}) when both share CPU {cpu}: the daemon must run first"
            ),
            PlacementProblem::EqualNotClocked { daemon_priority, cpu, wait } => write!(
                f,
                "equal to the daemon's priority ({daemon_priority}) on its CPU {cpu} works only with wait = \"clock\" (the daemon hands the CPU over after each actuation); use a lower priority for \"{}\"",
                wait.name()
            ),
        }
    }
}

/// What is wrong with running the simulator (`sim_priority` 0: the normal scheduler) by `wait`
/// beside a daemon at `daemon_priority`, on the CPUs given. The configuration and the
/// simulator's `--wait` override both ask this.
pub fn placement_problems(
    wait: WaitMode,
    sim_cpu: usize,
    sim_priority: u8,
    daemon_cpu: usize,
    daemon_priority: u8,
) -> Vec<PlacementProblem> {
    let mut problems = Vec::new();
    if sim_cpu != daemon_cpu || sim_priority == 0 {
        return problems;
    }
    // The worst first: a spinner livelocks the daemon at any priority.
    if wait == WaitMode::Spin {
        problems.push(PlacementProblem::FifoSpinner { cpu: daemon_cpu });
    }
    if (1..=99).contains(&daemon_priority) && sim_priority > daemon_priority {
        problems.push(PlacementProblem::AboveDaemon { daemon_priority, cpu: daemon_cpu });
    } else if sim_priority == daemon_priority && wait != WaitMode::Clock {
        problems.push(PlacementProblem::EqualNotClocked { daemon_priority, cpu: daemon_cpu, wait });
    }
    problems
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
}

/// A validated scenario (DESIGN §6).
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub twin_name: String,
    pub disturbance_name: Option<String>,
    /// x_d(t) in m.
    pub reference: Reference,
    pub duration_s: f64,
    /// Number of control ticks: round(duration · f_s).
    pub ticks: u64,
    /// [start, end] in s.
    pub error_window_s: [f64; 2],
    /// The twin, with this scenario's disturbance.
    pub twin: TwinParams,
}

impl Config {
    pub fn sample_period_s(&self) -> f64 {
        self.controller.sample_period_s
    }

    pub fn scenario(&self, name: &str) -> Option<&Scenario> {
        self.scenarios.iter().find(|s| s.name == name)
    }
}

struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    fn fail(&mut self, key: KeyPath, message: impl Into<String>) {
        self.problems.push(Problem { key, message: message.into() });
    }

    /// The option named `value` (the first one if none is: the problem is recorded as
    /// "unknown `what` "value"; expected "a", "b" or "c"").
    fn choice<T: Copy>(&mut self, key: KeyPath, what: &str, value: &str, options: &[(&str, T)]) -> T {
        if let Some(&(_, v)) = options.iter().find(|(name, _)| *name == value) {
            return v;
        }
        let names: Vec<String> = options.iter().map(|(name, _)| format!("\"{name}\"")).collect();
        let expected = match names.split_last() {
            Some((last, [])) => last.clone(),
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        };
        self.fail(key, format!("unknown {what} \"{value}\"; expected {expected}"));
        options[0].1
    }

    /// Finite and > 0.
    fn positive(&mut self, key: KeyPath, v: f64) {
        if !(v.is_finite() && v > 0.0) {
            self.fail(key, format!("must be a finite number > 0, got {v}"));
        }
    }

    /// Finite and >= 0.
    fn non_negative(&mut self, key: KeyPath, v: f64) {
        if !(v.is_finite() && v >= 0.0) {
            self.fail(key, format!("must be a finite number >= 0, got {v}"));
        }
    }

    fn finite(&mut self, key: KeyPath, v: f64) {
        if !v.is_finite() {
            self.fail(key, format!("must be a finite number, got {v}"));
        }
    }

    fn amplifier(&mut self, key: &KeyPath, a: &RawAmplifier) -> AmplifierParams {
        self.positive(key.key("gain_a_per_v"), a.gain_a_per_v);
        self.positive(key.key("time_constant_s"), a.time_constant_s);
        AmplifierParams { gain_a_per_v: a.gain_a_per_v, time_constant_s: a.time_constant_s }
    }

    fn hysteresis(&mut self, key: &KeyPath, h: &RawHysteresis) -> BoucWenParams {
        self.positive(key.key("k_l_n_per_a"), h.k_l_n_per_a);
        self.finite(key.key("k_h_n_per_a"), h.k_h_n_per_a);
        self.finite(key.key("alpha"), h.alpha);
        self.finite(key.key("beta"), h.beta);
        self.finite(key.key("gamma"), h.gamma);
        self.positive(key.key("n"), h.n);
        // A bounded loop needs β − γ > 0 for α < 0 (DESIGN §2), β + γ > 0 for α > 0 (the mirror).
        let margin = if h.alpha < 0.0 { h.beta - h.gamma } else { h.beta + h.gamma };
        if h.alpha != 0.0 && margin.is_finite() && margin <= 0.0 {
            self.fail(
                key.key("beta"),
                format!(
                    "the Bouc-Wen loop is unbounded: with alpha = {} need beta {} gamma > 0, got {}",
                    h.alpha,
                    if h.alpha < 0.0 { "-" } else { "+" },
                    margin
                ),
            );
        }
        BoucWenParams { k_l_n_per_a: h.k_l_n_per_a, k_h_n_per_a: h.k_h_n_per_a, alpha: h.alpha, beta: h.beta, gamma: h.gamma, n: h.n }
    }

    fn mechanics(&mut self, key: &KeyPath, m: &RawMechanics) -> MechanicsParams {
        self.positive(key.key("b0"), m.b0);
        self.positive(key.key("a1"), m.a1);
        self.positive(key.key("a0"), m.a0);
        MechanicsParams { b0: m.b0, a1: m.a1, a0: m.a0 }
    }

    fn frequency_below_nyquist(&mut self, key: KeyPath, f_hz: f64, fs_hz: f64, what: &str) {
        if f_hz.is_finite() && fs_hz.is_finite() && fs_hz > 0.0 && f_hz >= fs_hz / 2.0 {
            self.fail(key, format!("{what} {f_hz} Hz must be below half the sample rate ({} Hz): f_s must exceed 2·f", fs_hz / 2.0));
        }
    }
}

/// Validate a parsed file.
pub fn validate(raw: &RawConfig) -> Result<Config, Vec<Problem>> {
    let mut c = Checker { problems: Vec::new() };
    let root = KeyPath::root();
    if raw.family.trim().is_empty() {
        c.fail(root.key("family"), "must not be empty");
    }

    // --- controller ---
    let ck = root.key("controller");
    let rc = &raw.controller;
    c.positive(ck.key("sample_rate_hz"), rc.sample_rate_hz);
    let fs = rc.sample_rate_hz;
    let sample_period_s = 1.0 / fs;
    let kind = ControllerKind::from_name(&rc.kind).unwrap_or_else(|| {
        c.fail(ck.key("kind"), format!("unknown controller \"{}\"; expected one of nocomp, pid, hob, hobdob", rc.kind));
        ControllerKind::HobDob
    });
    c.positive(ck.key("command_limit_v"), rc.command_limit_v);
    if !(1..=64).contains(&rc.hob_substeps) {
        c.fail(ck.key("hob_substeps"), format!("must be between 1 and 64, got {}", rc.hob_substeps));
    }
    if !(rc.slope_floor_fraction.is_finite() && rc.slope_floor_fraction > 0.0 && rc.slope_floor_fraction <= 1.0) {
        c.fail(ck.key("slope_floor_fraction"), format!("must be in (0, 1], got {}", rc.slope_floor_fraction));
    }

    let dk = ck.key("dob");
    let d = &rc.dob;
    c.positive(dk.key("bandwidth_hz"), d.bandwidth_hz);
    c.positive(dk.key("damping"), d.damping);
    c.frequency_below_nyquist(dk.key("bandwidth_hz"), d.bandwidth_hz, fs, "the Q bandwidth");
    let q = match d.q_filter.as_str() {
        "fourth_order" => {
            if d.derivative_cutoff_hz.is_some() {
                c.fail(
                    dk.key("derivative_cutoff_hz"),
                    "only applies to q_filter = \"paper_second_order\" (the 4th-order Q has an exact derivative)",
                );
            }
            QFilterKind::FourthOrder { bandwidth_hz: d.bandwidth_hz, damping: d.damping }
        }
        "paper_second_order" => {
            let cutoff = d.derivative_cutoff_hz.unwrap_or(2000.0);
            c.positive(dk.key("derivative_cutoff_hz"), cutoff);
            c.frequency_below_nyquist(dk.key("derivative_cutoff_hz"), cutoff, fs, "the derivative cut-off");
            QFilterKind::PaperSecondOrder { cutoff_hz: d.bandwidth_hz, damping: d.damping, derivative_cutoff_hz: cutoff }
        }
        other => {
            c.fail(dk.key("q_filter"), format!("unknown Q filter \"{other}\"; expected \"fourth_order\" or \"paper_second_order\""));
            QFilterKind::FourthOrder { bandwidth_hz: d.bandwidth_hz, damping: d.damping }
        }
    };

    let pk = ck.key("pid");
    let p = &rc.pid;
    c.positive(pk.key("gain_v_per_m"), p.gain_v_per_m);
    c.non_negative(pk.key("zero1_rad_s"), p.zero1_rad_s);
    c.non_negative(pk.key("zero2_rad_s"), p.zero2_rad_s);
    c.positive(pk.key("rolloff_hz"), p.rolloff_hz);
    c.frequency_below_nyquist(pk.key("rolloff_hz"), p.rolloff_hz, fs, "the PID roll-off");

    // --- nominal model ---
    let mk = root.key("model");
    let model = NominalModel {
        amplifier: c.amplifier(&mk.key("amplifier"), &raw.model.amplifier),
        hysteresis: c.hysteresis(&mk.key("hysteresis"), &raw.model.hysteresis),
        mechanics: c.mechanics(&mk.key("mechanics"), &raw.model.mechanics),
    };

    let controller = ControlLawParams {
        kind,
        sample_period_s,
        model,
        command_limit_v: rc.command_limit_v,
        dob: DobParams { q, back_calculation: d.back_calculation },
        pid: PidParams { gain_v_per_m: p.gain_v_per_m, zero1_rad_s: p.zero1_rad_s, zero2_rad_s: p.zero2_rad_s, rolloff_hz: p.rolloff_hz },
        observer_anti_windup: rc.observer_anti_windup,
        hob_substeps: rc.hob_substeps,
        slope_floor_fraction: rc.slope_floor_fraction,
    };

    // --- disturbances ---
    let mut disturbances = std::collections::BTreeMap::new();
    for (name, dist) in &raw.disturbance {
        let key = root.key("disturbance").key(name);
        if dist.sine.len() > MAX_SINES {
            c.fail(key.key("sine"), format!("{} sines given, at most {MAX_SINES} are supported", dist.sine.len()));
        }
        let mut sines = Vec::new();
        for (i, s) in dist.sine.iter().enumerate().take(MAX_SINES) {
            let sk = key.key("sine").index(i);
            c.finite(sk.key("amplitude_v"), s.amplitude_v);
            c.non_negative(sk.key("frequency_hz"), s.frequency_hz);
            c.finite(sk.key("phase_rad"), s.phase_rad);
            sines.push(Sine { amplitude: s.amplitude_v, frequency_hz: s.frequency_hz, phase_rad: s.phase_rad });
        }
        disturbances.insert(name.clone(), Reference::new(&sines, 0.0).unwrap_or_else(|_| Reference::zero()));
    }

    // --- twins ---
    let mut twins = std::collections::BTreeMap::new();
    for (name, t) in &raw.twin {
        let key = root.key("twin").key(name);
        let amplifier = t.amplifier.as_ref().map_or(model.amplifier, |a| c.amplifier(&key.key("amplifier"), a));
        let hysteresis = t.hysteresis.as_ref().map_or(model.hysteresis, |h| c.hysteresis(&key.key("hysteresis"), h));
        let mechanics = t.mechanics.as_ref().map_or(model.mechanics, |m| c.mechanics(&key.key("mechanics"), m));
        let structural_mode = t.structural_mode.map(|m| {
            let mk = key.key("structural_mode");
            c.positive(mk.key("frequency_hz"), m.frequency_hz);
            c.non_negative(mk.key("damping"), m.damping);
            StructuralMode { frequency_hz: m.frequency_hz, damping: m.damping }
        });
        c.non_negative(key.key("transport_delay_s"), t.transport_delay_s);
        if t.transport_delay_s.is_finite() && t.transport_delay_s >= sample_period_s {
            c.fail(
                key.key("transport_delay_s"),
                format!("must be shorter than the sample period ({sample_period_s} s), got {}", t.transport_delay_s),
            );
        }
        c.positive(key.key("max_substep_s"), t.max_substep_s);
        if t.max_substep_s.is_finite() && t.max_substep_s > sample_period_s {
            c.fail(key.key("max_substep_s"), format!("must not exceed the sample period ({sample_period_s} s), got {}", t.max_substep_s));
        }
        if t.max_substep_s.is_finite() && t.max_substep_s > 0.0 && t.max_substep_s < sample_period_s / 1000.0 {
            c.fail(key.key("max_substep_s"), format!("more than 1000 substeps per sample ({} s) is not supported", t.max_substep_s));
        }
        let dac_limit_v = t.dac_limit_v.unwrap_or(rc.command_limit_v);
        if t.dac_limit_v.is_some() {
            c.positive(key.key("dac_limit_v"), dac_limit_v);
        }
        c.non_negative(key.key("sensor_noise_rms_m"), t.sensor_noise_rms_m);
        twins.insert(
            name.clone(),
            TwinParams {
                sample_period_s,
                amplifier,
                hysteresis,
                mechanics,
                structural_mode,
                transport_delay_s: t.transport_delay_s,
                max_substep_s: t.max_substep_s,
                dac_limit_v,
                disturbance_v: Reference::zero(),
                sensor_noise_rms_m: t.sensor_noise_rms_m,
                seed: t.seed,
            },
        );
    }

    // --- scenarios ---
    let sk = root.key("scenario");
    if raw.scenario.is_empty() {
        c.fail(sk.clone(), "the file defines no [[scenario]]; at least one is needed");
    }
    let mut names = BTreeSet::new();
    let mut scenarios = Vec::new();
    for (i, s) in raw.scenario.iter().enumerate() {
        let key = sk.index(i);
        if s.name.trim().is_empty() {
            c.fail(key.key("name"), "must not be empty");
        } else if !s.name.chars().all(|ch| ch.is_ascii_alphanumeric() || "-_+.".contains(ch)) {
            c.fail(key.key("name"), format!("\"{}\" may only use letters, digits and - _ + . (it names output files)", s.name));
        } else if !names.insert(s.name.clone()) {
            c.fail(key.key("name"), format!("duplicate scenario name \"{}\"", s.name));
        }
        c.positive(key.key("duration_s"), s.duration_s);
        c.non_negative(key.key("fade_in_s"), s.fade_in_s);
        if s.fade_in_s.is_finite() && s.duration_s.is_finite() && s.fade_in_s > s.duration_s {
            c.fail(key.key("fade_in_s"), format!("fade-in {} s is longer than the scenario ({} s)", s.fade_in_s, s.duration_s));
        }
        let [w0, w1] = s.error_window_s;
        if !(w0.is_finite() && w1.is_finite() && 0.0 <= w0 && w0 < w1 && w1 <= s.duration_s) {
            c.fail(
                key.key("error_window_s"),
                format!("window [{w0}, {w1}] s must satisfy 0 <= start < end <= duration_s ({} s)", s.duration_s),
            );
        }
        if s.sine.is_empty() {
            c.fail(key.key("sine"), "a reference needs at least one [[scenario.sine]]");
        }
        if s.sine.len() > MAX_SINES {
            c.fail(key.key("sine"), format!("{} sines given, at most {MAX_SINES} are supported", s.sine.len()));
        }
        let mut sines = Vec::new();
        for (j, sine) in s.sine.iter().enumerate().take(MAX_SINES) {
            let k = key.key("sine").index(j);
            c.finite(k.key("amplitude_um"), sine.amplitude_um);
            c.non_negative(k.key("frequency_hz"), sine.frequency_hz);
            c.frequency_below_nyquist(k.key("frequency_hz"), sine.frequency_hz, fs, "a reference frequency");
            c.finite(k.key("phase_rad"), sine.phase_rad);
            sines.push(Sine { amplitude: sine.amplitude_um * 1e-6, frequency_hz: sine.frequency_hz, phase_rad: sine.phase_rad });
        }
        let reference =
            Reference::new(&sines, if s.fade_in_s.is_finite() { s.fade_in_s.max(0.0) } else { 0.0 }).unwrap_or_else(|_| Reference::zero());
        let mut twin = match twins.get(&s.twin) {
            Some(t) => t.clone(),
            None => {
                let known: Vec<&str> = raw.twin.keys().map(String::as_str).collect();
                c.fail(
                    key.key("twin"),
                    format!(
                        "no [twin.{}] in this file (defined: {})",
                        s.twin,
                        if known.is_empty() { "none".into() } else { known.join(", ") }
                    ),
                );
                continue;
            }
        };
        if let Some(dn) = &s.disturbance {
            match disturbances.get(dn) {
                Some(d) => twin.disturbance_v = *d,
                None => {
                    let known: Vec<&str> = raw.disturbance.keys().map(String::as_str).collect();
                    c.fail(
                        key.key("disturbance"),
                        format!(
                            "no [disturbance.{dn}] in this file (defined: {})",
                            if known.is_empty() { "none".into() } else { known.join(", ") }
                        ),
                    );
                }
            }
        }
        let ticks = (s.duration_s * fs).round();
        scenarios.push(Scenario {
            name: s.name.clone(),
            twin_name: s.twin.clone(),
            disturbance_name: s.disturbance.clone(),
            reference,
            duration_s: s.duration_s,
            ticks: if ticks.is_finite() && ticks > 0.0 { ticks as u64 } else { 0 },
            error_window_s: s.error_window_s,
            twin,
        });
    }

    // --- bus, daemon, plant simulator ---
    if galfenol_bus_name_ok(&raw.bus.instance).is_err() {
        c.fail(
            root.key("bus").key("instance"),
            format!("\"{}\" must be 1 to 64 characters of letters, digits, '-', '_' or '.'", raw.bus.instance),
        );
    }
    let dk = root.key("daemon");
    let rd = &raw.daemon;
    let mode = c.choice(dk.key("mode"), "mode", &rd.mode, &[("realtime", TimingMode::Realtime), ("lockstep", TimingMode::Lockstep)]);
    let overrun_policy = c.choice(
        dk.key("overrun_policy"),
        "policy",
        &rd.overrun_policy,
        &[("skip", OverrunPolicy::Skip), ("catch_up", OverrunPolicy::CatchUp)],
    );
    let waits = [WaitMode::Event, WaitMode::Spin, WaitMode::Clock].map(|w| (w.name(), w));
    // The daemon has no clock to wait on: only the I/O process may be clocked.
    let sample_wait = c.choice(dk.key("sample_wait"), "wait mode", &rd.sample_wait, &waits[..2]);
    if !(1..=99).contains(&rd.priority) {
        c.fail(dk.key("priority"), format!("SCHED_FIFO priority must be 1 to 99, got {}", rd.priority));
    }
    if rd.cpu >= MAX_CPUS {
        c.fail(dk.key("cpu"), format!("CPU {} is beyond the {MAX_CPUS} supported", rd.cpu));
    }
    if rd.helper_cpus.is_empty() {
        c.fail(dk.key("helper_cpus"), "needs at least one CPU for the helper threads");
    }
    for (i, &cpu) in rd.helper_cpus.iter().enumerate() {
        if cpu >= MAX_CPUS {
            c.fail(dk.key("helper_cpus").index(i), format!("CPU {cpu} is beyond the {MAX_CPUS} supported"));
        }
    }
    if rd.max_consecutive_misses == 0 {
        c.fail(dk.key("max_consecutive_misses"), "must be at least 1");
    }
    if rd.max_consecutive_bad_samples == 0 {
        c.fail(dk.key("max_consecutive_bad_samples"), "must be at least 1");
    }
    if !(rd.max_abs_displacement_um.is_finite() && rd.max_abs_displacement_um > 0.0) {
        c.fail(dk.key("max_abs_displacement_um"), format!("must be a positive number of µm, got {}", rd.max_abs_displacement_um));
    }
    let on_recovery =
        c.choice(dk.key("on_recovery"), "policy", &rd.on_recovery, &[("resume", RecoveryPolicy::Resume), ("hold", RecoveryPolicy::Hold)]);
    if rd.recovery_ticks == 0 {
        c.fail(dk.key("recovery_ticks"), "must be at least 1");
    }
    if !(rd.resume_ramp_ms.is_finite() && (0.0..=60_000.0).contains(&rd.resume_ramp_ms)) {
        c.fail(dk.key("resume_ramp_ms"), format!("must be 0 to 60000 ms, got {}", rd.resume_ramp_ms));
    }
    if rd.sample_timeout_ms == 0 {
        c.fail(dk.key("sample_timeout_ms"), "must be at least 1 ms");
    }
    let sk2 = root.key("plant_sim");
    let rp = &raw.plant_sim;
    let sim_wait = c.choice(sk2.key("wait"), "wait mode", &rp.wait, &waits);
    if rp.priority > 99 {
        c.fail(sk2.key("priority"), format!("must be 0 (normal scheduler) or a SCHED_FIFO priority 1 to 99, got {}", rp.priority));
    } else {
        for problem in placement_problems(sim_wait, rp.cpu, rp.priority, rd.cpu, rd.priority) {
            let key = if let PlacementProblem::FifoSpinner { .. } = problem { "wait" } else { "priority" };
            c.fail(sk2.key(key), problem.to_string());
        }
    }
    if rp.cpu >= MAX_CPUS {
        c.fail(sk2.key("cpu"), format!("CPU {} is beyond the {MAX_CPUS} supported", rp.cpu));
    }
    if rp.actuation_timeout_ms == 0 {
        c.fail(sk2.key("actuation_timeout_ms"), "must be at least 1 ms");
    }
    let half_period_us = controller.sample_period_s * 0.5e6;
    if !(rp.adc_offset_us.is_finite() && (-half_period_us..=0.0).contains(&rp.adc_offset_us)) {
        c.fail(
            sk2.key("adc_offset_us"),
            format!("must be between -{half_period_us} µs (half a period before the release) and 0, got {}", rp.adc_offset_us),
        );
    }
    let daemon = DaemonConfig {
        mode,
        cpu: rd.cpu,
        helper_cpus: rd.helper_cpus.clone(),
        priority: rd.priority,
        require_rt: rd.require_rt,
        overrun_policy,
        max_consecutive_misses: rd.max_consecutive_misses,
        max_consecutive_bad_samples: rd.max_consecutive_bad_samples,
        max_abs_displacement_m: rd.max_abs_displacement_um * 1e-6,
        watch_io_pid: rd.watch_io_pid,
        on_recovery,
        recovery_ticks: rd.recovery_ticks,
        resume_ramp_ns: (rd.resume_ramp_ms * 1e6).round() as u64,
        start_delay_ns: rd.start_delay_ms as u64 * 1_000_000,
        sample_wait,
        sample_timeout_ns: rd.sample_timeout_ms as u64 * 1_000_000,
        cpu_dma_latency: rd.cpu_dma_latency,
        yield_to_io: rd.yield_to_io,
    };
    let plant_sim = PlantSimConfig {
        cpu: rp.cpu,
        priority: rp.priority,
        wait: sim_wait,
        spin_budget_ns: rp.spin_budget_us as u64 * 1000,
        actuation_timeout_ns: rp.actuation_timeout_ms as u64 * 1_000_000,
        adc_offset_ns: (rp.adc_offset_us * 1e3).round() as i64,
    };

    if !c.problems.is_empty() {
        return Err(c.problems);
    }
    // Last line of defence: everything validated must also construct (a filter that cannot be
    // discretized, a twin the simulator refuses).
    for kind in ControllerKind::ALL {
        if let Err(e) = ControlLaw::new(ControlLawParams { kind, ..controller }, Reference::zero()) {
            c.fail(ck.clone(), format!("the {kind} controller cannot be built: {e}"));
        }
    }
    for (i, s) in scenarios.iter().enumerate() {
        if let Err(e) = Twin::new(s.twin.clone()) {
            c.fail(sk.index(i).key("twin"), e.to_string());
        }
    }
    if !c.problems.is_empty() {
        return Err(c.problems);
    }
    Ok(Config { family: raw.family.clone(), controller, scenarios, instance: raw.bus.instance.clone(), daemon, plant_sim })
}

/// Highest CPU number accepted in a file (machine checks come later, see [`crate::load_with`]).
pub const MAX_CPUS: usize = 1024;

/// The same rule as `galfenol_bus::ServiceNames::new` (kept here so settings need not depend on
/// the bus).
fn galfenol_bus_name_ok(instance: &str) -> Result<(), ()> {
    let ok = !instance.is_empty() && instance.len() <= 64 && instance.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
    if ok { Ok(()) } else { Err(()) }
}
