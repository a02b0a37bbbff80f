//! The device behind an I/O process: what a DAQ driver (or the digital twin) implements.
//!
//! Three duties, each at an instant on CLOCK_MONOTONIC (simulated k·T in lockstep): take a
//! sample, start outputting a command, output the safe state. The contract state machine decides
//! when; a device never reads the bus, never decides a timing rule, and never sees a non-finite
//! command (the contract has already made it 0 V).

pub use galfenol_bus::HardwareWatchdog;

/// One reading of the stage at a sample instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// y_meas in m.
    pub displacement_m: f64,
    /// The actuator current in A (NaN if the device does not measure it).
    pub current_a: f64,
    /// The noise-free position in m (simulators only; NaN otherwise).
    pub true_displacement_m: f64,
    /// The output the DAC held at the instant, in V (a read-back; NaN if the device has none).
    pub applied_command_v: f64,
}

/// How a run keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunClock {
    /// Wall clock: samples on the release grid, commands from their arrival (real time).
    Wall,
    /// Simulated time (an ARM with LOCKSTEP): instants are k·T, every actuation is answered at
    /// once. Only a simulator can do this; the contract refuses it for hardware.
    Simulated,
}

/// Why a device cannot start a run.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The run id names nothing this device can run (e.g. a scenario the simulator lacks).
    #[error("run {run_id}: {reason}")]
    UnknownRun { run_id: u32, reason: String },
    /// The hardware failed; the message says what.
    #[error("device: {0}")]
    Failed(String),
}

/// A stage behind the I/O contract. Calls come in time order: `sample_at` and `apply_at`
/// instants never go backwards within a run (an instant earlier than one already passed means
/// "now").
pub trait Device {
    /// `SampleFlags` bits this device's samples always carry (HAS_CURRENT, HAS_TRUE_DISPLACEMENT,
    /// HAS_APPLIED_COMMAND).
    fn sample_flags(&self) -> u32;

    /// True for real hardware: simulated-time (LOCKSTEP) runs are refused.
    fn is_hardware(&self) -> bool;

    /// What the output does by itself if this process stops (SIGKILL, a stall, a crash, a
    /// wedged driver call), as every sample declares it and `galfenol io-check` reports it:
    /// the time the hardware takes to reach its safe state unattended
    /// ([`HardwareWatchdog::SafeWithinMs`]: a DAQ card's output watchdog, an amplifier's enable
    /// line on a timer), [`HardwareWatchdog::HoldsLastOutput`] if it has none, or
    /// [`HardwareWatchdog::NoHardware`] for a model. Neither the contract's actuation timeout nor
    /// the daemon can help once this process no longer runs: without a hardware watchdog a
    /// stopped process leaves the last voltage on the amplifier. The default assumes the worst
    /// (none), which `io-check --hardware` warns about: declare what your hardware does.
    fn hardware_watchdog(&self) -> HardwareWatchdog {
        HardwareWatchdog::HoldsLastOutput
    }

    /// For a model (a simulator): Some(d) if every command acts at least d ns after it was
    /// published (its transport delay). Its reading at an instant I is then final, and may be
    /// taken and published for I, as soon as the actuation of the release before I has arrived,
    /// or at I − d whatever arrives (nothing published later can act before I). The value is
    /// exactly the instant's; only the publish comes earlier, so a software model need not wake
    /// at each instant precisely. A DAQ card converts at the instant: None (the default).
    fn sample_ahead_ns(&self) -> Option<u64> {
        None
    }

    /// A run starts at `at_ns` (an ARM, or joining a daemon in fault): reset what a run resets
    /// and output the safe state (0 V).
    fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError>;

    /// Take the sample at `at_ns`.
    fn sample_at(&mut self, at_ns: u64) -> Reading;

    /// Output `command_v` (finite, within the DAC range as the daemon sent it) from `at_ns` on,
    /// until the next command.
    fn apply_at(&mut self, at_ns: u64, command_v: f64);

    /// Output the safe state (0 V) from `at_ns` on: the daemon went silent or the run ended.
    fn apply_safe_state(&mut self, at_ns: u64);
}
