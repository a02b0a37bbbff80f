//! The configuration file exactly as written: serde structs, one doc line per key with its unit.
//!
//! Unknown keys are errors everywhere (`deny_unknown_fields`). Nothing here checks a value's
//! range; [`crate::validate`] does. `config/README.md` documents every key and its default.

use serde::Deserialize;
use std::collections::BTreeMap;

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// Name of the scenario family, shown in tables and `summary.csv` (e.g. "lab", "paper").
    pub family: String,
    pub controller: RawController,
    /// The nominal model the controller believes (DESIGN §3).
    pub model: RawModel,
    /// Named digital twins (DESIGN §5); scenarios pick one by name.
    #[serde(default)]
    pub twin: BTreeMap<String, RawTwin>,
    /// Named voltage disturbances added after the DAC; scenarios pick one by name.
    #[serde(default)]
    pub disturbance: BTreeMap<String, RawDisturbance>,
    /// The scenarios, run in file order (DESIGN §6).
    #[serde(default)]
    pub scenario: Vec<RawScenario>,
    /// `[bus]`: where the processes meet.
    #[serde(default)]
    pub bus: RawBus,
    /// `[daemon]`: the real-time daemon's timing and placement.
    #[serde(default)]
    pub daemon: RawDaemon,
    /// `[plant_sim]`: the plant simulator's placement and duties (required: its command ceiling
    /// has no default).
    pub plant_sim: RawPlantSim,
}

/// `[bus]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBus {
    /// Instance prefix of every service name (default "galfenol").
    #[serde(default = "default_instance")]
    pub instance: String,
}

impl Default for RawBus {
    fn default() -> Self {
        Self { instance: default_instance() }
    }
}

/// `[daemon]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDaemon {
    /// "realtime" (the daemon is the clock) or "lockstep" (simulated time) (default "realtime").
    #[serde(default = "default_mode")]
    pub mode: String,
    /// CPU of the loop thread (default 1).
    #[serde(default = "default_rt_cpu")]
    pub cpu: usize,
    /// CPUs of the helper threads (default `[0]`).
    #[serde(default = "default_helper_cpus")]
    pub helper_cpus: Vec<usize>,
    /// SCHED_FIFO priority of the loop thread, 1..99 (default 80).
    #[serde(default = "default_daemon_priority")]
    pub priority: u8,
    /// Refuse to run without SCHED_FIFO, mlockall and the CPU (default false: run degraded, warn).
    #[serde(default)]
    pub require_rt: bool,
    /// "skip" (skip missed releases, re-phase) or "catch_up" (run missed ticks at once) (default "skip").
    #[serde(default = "default_overrun_policy")]
    pub overrun_policy: String,
    /// Consecutive ticks without a fresh sample before the daemon faults with "I/O lost" (default 20).
    #[serde(default = "default_max_misses")]
    pub max_consecutive_misses: u32,
    /// Consecutive rejected samples before the daemon faults with "bad samples" (default 10).
    #[serde(default = "default_max_bad")]
    pub max_consecutive_bad_samples: u32,
    /// A measured |displacement| above this, in µm, is rejected (default 100).
    #[serde(default = "default_max_abs_displacement_um")]
    pub max_abs_displacement_um: f64,
    /// A following error |x_d − y| of a good sample above this, in µm, faults at once with
    /// "following error" (default 1; not judged for `excite`, which tracks no reference, nor while
    /// the limit ramps back up after a fault). Not live.
    #[serde(default = "default_max_tracking_error_um")]
    pub max_tracking_error_um: f64,
    /// Commands in a row at the command limit before the daemon faults with "clamped" (default
    /// 100: 10 ms at 10 kHz). Not live.
    #[serde(default = "default_max_clamped_ticks")]
    pub max_clamped_ticks: u32,
    /// Watch the I/O process's PID (from its samples) and fault as soon as it exits (default true).
    #[serde(default = "yes")]
    pub watch_io_pid: bool,
    /// After a fault: "resume" once the I/O is healthy again, or "hold" until `galfenol clear-fault`
    /// (default "resume").
    #[serde(default = "default_on_recovery")]
    pub on_recovery: String,
    /// Consecutive good samples that make the I/O healthy again (default 100).
    #[serde(default = "default_recovery_ticks")]
    pub recovery_ticks: u32,
    /// After resuming, the command limit ramps from 0 V to the full range over this many ms
    /// (default 50; 0: no ramp).
    #[serde(default = "default_resume_ramp_ms")]
    pub resume_ramp_ms: f64,
    /// Time between start-up and the first release, in ms (default 20).
    #[serde(default = "default_start_delay_ms")]
    pub start_delay_ms: u32,
    /// How the daemon waits for a sample in lockstep: "event" or "spin" (default "event").
    #[serde(default = "default_wait")]
    pub sample_wait: String,
    /// How long to wait for the I/O process before giving up, in ms: the start handshake (ARM)
    /// of every run, and every sample in lockstep (default 2000).
    #[serde(default = "default_sample_timeout_ms")]
    pub sample_timeout_ms: u32,
    /// Hold /dev/cpu_dma_latency at 0 µs while running (default true).
    #[serde(default = "yes")]
    pub cpu_dma_latency: bool,
    /// Real time: yield the CPU once after publishing each actuation, so that an I/O process at
    /// the daemon's priority on its CPU answers before the loop sleeps (default false: the
    /// shipped simulator runs below the daemon).
    #[serde(default)]
    pub yield_to_io: bool,
    /// Where live tuning keeps the parameter set in effect (written atomically at each change,
    /// loaded at start on top of this file); relative to this file's directory. Default none:
    /// tuning lasts until the daemon stops.
    #[serde(default)]
    pub parameter_file: Option<String>,
}

impl Default for RawDaemon {
    fn default() -> Self {
        toml::from_str("").expect("all keys have defaults")
    }
}

/// `[plant_sim]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlantSim {
    /// CPU of the simulator (default 1, the daemon's real-time CPU: load on the other CPU cannot
    /// delay it).
    #[serde(default = "default_rt_cpu")]
    pub cpu: usize,
    /// SCHED_FIFO priority 1..99 (at most the daemon's on a shared CPU, equal only when clocked);
    /// 0 for the normal scheduler (default 70, below the daemon's 80: the daemon preempts it).
    #[serde(default = "default_sim_priority")]
    pub priority: u8,
    /// How it waits for actuation: "clock" (sleep on the release grid; events between runs and
    /// in lockstep), "event" (sleep until notified) or "spin" (busy-poll while actuation flows,
    /// bounded by `spin_budget_us`) (default "clock").
    #[serde(default = "default_sim_wait")]
    pub wait: String,
    /// With wait = "spin": keep spinning this long after the last actuation, then poll every
    /// 50 µs, in µs (default 1000).
    #[serde(default = "default_spin_budget_us")]
    pub spin_budget_us: u32,
    /// Apply the safe state after this long without actuation during a run, in ms (default 10).
    #[serde(default = "default_actuation_timeout_ms")]
    pub actuation_timeout_ms: u32,
    /// When the ADC samples relative to the daemon's release t_k, in µs: 0 to −T/2 (default
    /// −20: the sample is taken 20 µs before the release, so that it is published by the time
    /// the daemon wakes; it is that much older when the controller uses it).
    #[serde(default = "default_adc_offset_us")]
    pub adc_offset_us: f64,
    /// The I/O side's own hard ceiling ±V: every command beyond it is clamped to it (and
    /// counted) before the DAC, whatever the daemon sends; at least `controller.command_limit_v`
    /// (required, no default: the stage's hardware limit).
    pub command_ceiling_v: Option<f64>,
}

/// `[controller]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    /// f_s in Hz (default 10000).
    #[serde(default = "default_sample_rate_hz")]
    pub sample_rate_hz: f64,
    /// The controller the daemon runs: "nocomp", "pid", "hob" or "hobdob" (default "hobdob").
    #[serde(default = "default_kind")]
    pub kind: String,
    /// ±U_lim in V: the DAC range the controller clamps to.
    pub command_limit_v: f64,
    /// DESIGN §4.7 observer anti-windup (default true).
    #[serde(default = "yes")]
    pub observer_anti_windup: bool,
    /// RK4 substeps of the hysteresis observer per sample (default 2).
    #[serde(default = "default_substeps")]
    pub hob_substeps: u32,
    /// Floor of K_l + K_h·f as a fraction of K_l (default 0.05).
    #[serde(default = "default_slope_floor")]
    pub slope_floor_fraction: f64,
    pub dob: RawDob,
    #[serde(default)]
    pub pid: RawPid,
    /// What the `excite` kind plays (default: the standard identification program).
    pub excitation: Option<RawExcitation>,
    /// The live FRF's probe (`galfenol frf`; default: none).
    pub probe: Option<RawProbe>,
    /// Learning control for periodic references (DESIGN §9; default: off).
    pub learning: Option<RawLearning>,
    /// Commands predicted ahead of each actuation, for a stall of the controller (DESIGN §13;
    /// default: on).
    pub lookahead: Option<RawLookahead>,
}

/// `[controller.lookahead]`: riding through a stall of the controller (docs/stall.md). Every key
/// optional; on unless `enabled = false`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLookahead {
    /// Predict (default true).
    pub enabled: Option<bool>,
    /// Predicted commands per actuation, ticks (default 100, at most 100).
    pub horizon_ticks: Option<u32>,
    /// A new prediction every this many ticks (default 10).
    pub refresh_ticks: Option<u32>,
}

/// `[controller.learning]`: learning the repeating error of a periodic reference
/// (docs/learning.md). Every key optional; off unless `enabled = true`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLearning {
    /// Learn (default false).
    pub enabled: Option<bool>,
    /// γ, the learning gain (default 0.3).
    pub gain: Option<f64>,
    /// f_c of the zero-phase Q filter in Hz (default 350).
    pub cutoff_hz: Option<f64>,
    /// The DOB's bandwidth while learning, Hz (default 200; `hobdob` only).
    pub dob_bandwidth_hz: Option<f64>,
    /// Learning starts at the first period boundary after this time and the fade-in, s (default 0).
    pub start_s: Option<f64>,
    /// The bound on |Δ| in µm (default 0.2).
    pub limit_um: Option<f64>,
    /// Growing periods in a row that freeze learning (default 4).
    pub divergence_periods: Option<u32>,
}

/// `[controller.probe]`: a multisine added to a closed-loop controller's command once, for the
/// live FRF (docs/identification.md, "5. Measure the running loop"). Every key optional; `amplitude_v = 0` (the
/// default) is no probe.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawProbe {
    /// Peak of the multisine in V (default 0: off).
    pub amplitude_v: Option<f64>,
    /// Excited band [lo, hi] in Hz (default [5, 500]).
    pub band_hz: Option<[f64; 2]>,
    /// One period in s (default 0.1: lines every 10 Hz).
    pub period_s: Option<f64>,
    /// Measured periods (default 8, at least 4), after one fading-in period and before one fading out.
    pub periods: Option<usize>,
    /// Amplitude falling as f^-slope (default 0: flat).
    pub spectrum_slope: Option<f64>,
    /// Seed of the random phases (default 1).
    pub seed: Option<u64>,
}

/// `[controller.excitation]`: the identification program of the `excite` kind
/// (docs/identification.md); every key optional, defaults as `galfenol identify`'s.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawExcitation {
    /// The multisine's band [lo, hi] in Hz (default [5, 500]).
    pub band_hz: Option<[f64; 2]>,
    /// The multisine's peak in V (default 60 % of command_limit_v; 0: no multisine).
    pub peak_v: Option<f64>,
    /// One period in s (default 0.4).
    pub period_s: Option<f64>,
    /// Periods before the measured ones (default 1).
    pub transient_periods: Option<usize>,
    /// Measured periods (default 8, at least 4).
    pub measured_periods: Option<usize>,
    /// Amplitude falling as f^-slope (default 0: flat).
    pub spectrum_slope: Option<f64>,
    /// Seed of the random phases (default 1).
    pub phase_seed: Option<u64>,
    /// First loop peak in V (default 95 % of command_limit_v; 0: no loops).
    pub loops_first_peak_v: Option<f64>,
    /// Last loop peak in V (default 20 % of command_limit_v).
    pub loops_last_peak_v: Option<f64>,
    /// Loop frequency in Hz (default 1).
    pub loops_frequency_hz: Option<f64>,
    /// Loop cycles (default 6).
    pub loops_cycles: Option<usize>,
    /// Append the held-out validation segment (default true).
    pub validation: Option<bool>,
}

/// `[controller.dob]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDob {
    /// "fourth_order" (default) or "paper_second_order".
    #[serde(default = "default_q_filter")]
    pub q_filter: String,
    /// f_b (4th order) or ω_Q/2π (2nd order) in Hz.
    pub bandwidth_hz: f64,
    /// ζ of Q (default 0.8).
    #[serde(default = "default_damping")]
    pub damping: f64,
    /// Cut-off of the filtered differentiator, paper_second_order only, in Hz (default 2000).
    pub derivative_cutoff_hz: Option<f64>,
    /// DESIGN §4.7 DOB back-calculation d_app = F_app − F_ff (default false).
    #[serde(default)]
    pub back_calculation: bool,
}

/// `[controller.pid]`, the PID baseline (defaults: DESIGN §4.8).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPid {
    /// K_c in V/m.
    pub gain_v_per_m: f64,
    /// First zero in rad/s.
    pub zero1_rad_s: f64,
    /// Second zero in rad/s.
    pub zero2_rad_s: f64,
    /// Roll-off pole in Hz.
    pub rolloff_hz: f64,
}

impl Default for RawPid {
    fn default() -> Self {
        let d = galfenol_control::PidParams::DESIGN;
        Self { gain_v_per_m: d.gain_v_per_m, zero1_rad_s: d.zero1_rad_s, zero2_rad_s: d.zero2_rad_s, rolloff_hz: d.rolloff_hz }
    }
}

/// `[model]`: amplifier, hysteresis and mechanics, all required.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawModel {
    pub amplifier: RawAmplifier,
    pub hysteresis: RawHysteresis,
    pub mechanics: RawMechanics,
}

/// Eq. (2) amplifier.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAmplifier {
    /// K1 in A/V.
    pub gain_a_per_v: f64,
    /// τ in s.
    pub time_constant_s: f64,
}

/// Eq. (5) Bouc-Wen hysteresis.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawHysteresis {
    /// K_l in N/A.
    pub k_l_n_per_a: f64,
    /// K_h in N/A.
    pub k_h_n_per_a: f64,
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
    pub n: f64,
}

/// Eq. (13) mechanics b0/(s² + a1 s + a0).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMechanics {
    pub b0: f64,
    pub a1: f64,
    pub a0: f64,
}

/// `[twin.NAME]`. Omitted physics tables equal the nominal model; omitted effects are absent.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTwin {
    pub amplifier: Option<RawAmplifier>,
    pub hysteresis: Option<RawHysteresis>,
    pub mechanics: Option<RawMechanics>,
    pub structural_mode: Option<RawStructuralMode>,
    /// How long u[k−1] still acts after t_k, in s (default 0).
    #[serde(default)]
    pub transport_delay_s: f64,
    /// Longest RK4 substep in s (default 25e-6).
    #[serde(default = "default_max_substep")]
    pub max_substep_s: f64,
    /// DAC range in V (default: controller.command_limit_v).
    pub dac_limit_v: Option<f64>,
    /// Vibrometer noise rms in m (default 0).
    #[serde(default)]
    pub sensor_noise_rms_m: f64,
    /// Noise seed (default 1).
    #[serde(default = "default_seed")]
    pub seed: u64,
}

/// The structural mode ω_r²/(s² + 2ζ_r ω_r s + ω_r²).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawStructuralMode {
    /// f_r in Hz.
    pub frequency_hz: f64,
    /// ζ_r.
    pub damping: f64,
}

/// `[disturbance.NAME]`: a sum of voltage sines added after the DAC.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDisturbance {
    pub sine: Vec<RawVoltageSine>,
}

/// One disturbance sine.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawVoltageSine {
    /// Amplitude in V.
    pub amplitude_v: f64,
    /// Frequency in Hz.
    pub frequency_hz: f64,
    /// Phase in rad (default 0).
    #[serde(default)]
    pub phase_rad: f64,
}

/// `[[scenario]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    /// Unique name within the file.
    pub name: String,
    /// The twin this scenario runs against (a key of `[twin]`).
    pub twin: String,
    /// A key of `[disturbance]`, or absent for none.
    pub disturbance: Option<String>,
    /// T_r, the fade-in time in s.
    pub fade_in_s: f64,
    /// Run length in s.
    pub duration_s: f64,
    /// [start, end] of the error window in s.
    pub error_window_s: [f64; 2],
    /// The `sines` reference's components (absent when `[scenario.reference]` gives another kind).
    #[serde(default)]
    pub sine: Vec<RawPositionSine>,
    /// Any other kind of reference: `triangle`, `moves` or `file`.
    pub reference: Option<RawReference>,
    /// Run even when the model predicts a command beyond the limit (the check warns instead of
    /// refusing): for experiments about saturation.
    #[serde(default)]
    pub allow_clamping: bool,
    /// This scenario's learning gain and filter, over `[controller.learning]`'s (used only when
    /// learning is enabled).
    pub learning: Option<RawScenarioLearning>,
}

/// `[scenario.reference]`: a reference that is not a sum of sines. Which keys apply depends on
/// `kind`; the validator refuses the others by name.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawReference {
    /// `triangle`, `moves` or `file` (`sines` are the scenario's own `sine` array).
    pub kind: String,
    // --- triangle ---
    /// Amplitude in µm (peaks at offset ± amplitude).
    pub amplitude_um: Option<f64>,
    pub frequency_hz: Option<f64>,
    /// Offset in µm (default 0).
    pub offset_um: Option<f64>,
    /// Fraction of each half-period spent in the C³ turnaround, in (0, 1].
    pub turnaround_fraction: Option<f64>,
    // --- moves ---
    /// When the first move starts, s (default 0).
    pub start_s: Option<f64>,
    pub velocity_um_per_s: Option<f64>,
    pub acceleration_um_per_s2: Option<f64>,
    /// Absent: no jerk limit (the acceleration limit alone shapes the ramps).
    pub jerk_um_per_s3: Option<f64>,
    /// `[[scenario.reference.move]]`: the targets in order.
    #[serde(default, rename = "move")]
    pub moves: Vec<RawMove>,
    // --- file ---
    /// The CSV file, relative to the configuration file's directory.
    pub path: Option<String>,
    /// Header of the time column in s (default `t_s`).
    pub time_column: Option<String>,
    /// Header of the position column (default `x_m`; a recorder's CSV: `x_d_m`).
    pub column: Option<String>,
    /// Unit of the position column: `m` (default), `um` or `nm`.
    pub position_unit: Option<String>,
    /// Largest step between two rows' times, s (default 0.01).
    pub max_gap_s: Option<f64>,
}

/// `[[scenario.reference.move]]`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMove {
    /// Where to go, µm (from rest at 0 before the first move).
    pub target_um: f64,
    /// How long to hold it once there, s.
    pub dwell_s: f64,
}

/// `learning = { gain = …, cutoff_hz = … }` of a `[[scenario]]`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenarioLearning {
    pub gain: Option<f64>,
    pub cutoff_hz: Option<f64>,
}

/// One reference sine.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPositionSine {
    /// Amplitude in µm.
    pub amplitude_um: f64,
    /// Frequency in Hz.
    pub frequency_hz: f64,
    /// Phase in rad (default 0).
    #[serde(default)]
    pub phase_rad: f64,
    /// Envelope: the component starts at `start_s` (default 0) and ends at `end_s` (default: never),
    /// rising and falling along S over `ramp_s` (required with either).
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub ramp_s: Option<f64>,
}

fn default_instance() -> String {
    "galfenol".into()
}
fn default_mode() -> String {
    "realtime".into()
}
fn default_rt_cpu() -> usize {
    1
}
fn default_helper_cpus() -> Vec<usize> {
    vec![0]
}
fn default_daemon_priority() -> u8 {
    80
}
fn default_sim_wait() -> String {
    "clock".into()
}
fn default_sim_priority() -> u8 {
    70
}
fn default_spin_budget_us() -> u32 {
    1000
}
fn default_overrun_policy() -> String {
    "skip".into()
}
fn default_max_misses() -> u32 {
    20
}
fn default_max_bad() -> u32 {
    10
}
fn default_max_abs_displacement_um() -> f64 {
    100.0
}
fn default_max_tracking_error_um() -> f64 {
    1.0
}
fn default_max_clamped_ticks() -> u32 {
    100
}
fn default_on_recovery() -> String {
    "resume".into()
}
fn default_recovery_ticks() -> u32 {
    100
}
fn default_resume_ramp_ms() -> f64 {
    50.0
}
fn default_start_delay_ms() -> u32 {
    20
}
fn default_wait() -> String {
    "event".into()
}
fn default_sample_timeout_ms() -> u32 {
    2000
}
fn default_actuation_timeout_ms() -> u32 {
    10
}
fn default_adc_offset_us() -> f64 {
    -20.0
}
fn default_sample_rate_hz() -> f64 {
    10_000.0
}
fn default_kind() -> String {
    "hobdob".into()
}
fn yes() -> bool {
    true
}
fn default_substeps() -> u32 {
    2
}
fn default_slope_floor() -> f64 {
    0.05
}
fn default_q_filter() -> String {
    "fourth_order".into()
}
fn default_damping() -> f64 {
    0.8
}
fn default_max_substep() -> f64 {
    25e-6
}
fn default_seed() -> u64 {
    1
}
