//! Message layouts of the I/O contract (docs/io-contract.md).
//!
//! Layouts only: no behaviour beyond constructors and flag helpers.

use iceoryx2::prelude::*;

/// Version of the message layouts and of the I/O contract. A receiver ignores (and counts) messages
/// of another version.
pub const PROTOCOL_VERSION: u32 = 4;

/// The most commands an actuation predicts ahead (DESIGN §13): 100 ticks, the default actuation
/// timeout of 10 ms at 10 kHz.
pub const MAX_PREDICTED: usize = 100;

/// Bits of [`Actuation::flags`].
pub struct ActuationFlags;

impl ActuationFlags {
    /// Start run `run_id`: reset, take the first sample (sequence 0) and publish it; `command_v`
    /// is the safe state and must be applied.
    pub const ARM: u32 = 1 << 0;
    /// The command is the safe state (the daemon is stopping or in fault). An I/O process that has
    /// no run (it was restarted) joins the run named here: it applies the safe state and answers
    /// with sample `sequence + 1`, so that a daemon in fault sees its I/O process come back.
    pub const SAFE_STATE: u32 = 1 << 1;
    /// The daemon had no fresh sample for this tick and reused the previous one.
    pub const STALE_INPUT: u32 = 1 << 2;
    /// The controller clamped the command to the DAC range.
    pub const CLAMPED: u32 = 1 << 3;
    /// The run is over: apply the safe state, publish nothing more for this run.
    pub const END_OF_RUN: u32 = 1 << 4;
    /// (With ARM) the run is in simulated time: no wall-clock duties (the simulator disables its
    /// actuation timeout, which would otherwise make the run depend on scheduling); a hardware I/O
    /// process must refuse such a run.
    pub const LOCKSTEP: u32 = 1 << 5;
}

/// Bits of [`SensorSample::flags`].
pub struct SampleFlags;

impl SampleFlags {
    /// `current_a` holds a measured current.
    pub const HAS_CURRENT: u32 = 1 << 0;
    /// `true_displacement_m` holds the noise-free position (simulators only).
    pub const HAS_TRUE_DISPLACEMENT: u32 = 1 << 1;
    /// The I/O process is applying its safe state (it lost the actuation stream).
    pub const SAFE_STATE_APPLIED: u32 = 1 << 2;
    /// The I/O process runs on its own clock (a timer on the release grid, or a DAQ card's sample
    /// clock) and does not wait on the actuation event: the daemon skips the event notification
    /// (a syscall in its tick) while the samples it receives carry this bit. ARM, END_OF_RUN and
    /// safe-state actuations are always notified. An I/O process that leaves it clear is notified
    /// after every actuation, as before (the bit is a compatible extension of protocol 2).
    pub const CLOCKED: u32 = 1 << 3;
    /// `applied_command_v` holds the command the DAC was outputting at the sample instant (a
    /// read-back): `galfenol io-check` needs it to see which command the I/O process applied.
    pub const HAS_APPLIED_COMMAND: u32 = 1 << 4;
    /// The command output at the sample instant is a prediction (DESIGN §13) its actuation
    /// carried, not the actuation's own command; its age in ticks is in bits 8–15
    /// ([`SampleFlags::applied_age_ticks`]).
    pub const APPLIED_PREDICTED: u32 = 1 << 5;
    /// The command output at the sample instant is held: nothing (neither an actuation nor a
    /// prediction) came for the tick before the sample's.
    pub const APPLIED_HELD: u32 = 1 << 6;
    /// The I/O process plays the predictions actuations carry (an I/O process built on
    /// `galfenol-io` does). Without it a late controller's ticks are held, as before protocol 4.
    pub const PLAYS_PREDICTIONS: u32 = 1 << 7;
    /// Bits 8–15: with `APPLIED_PREDICTED`, how many ticks before it the prediction was made.
    pub const APPLIED_AGE_MASK: u32 = 0xFF << 8;
    /// Bits 16–31: the I/O process's declared [`HardwareWatchdog`] (what its output does if the
    /// process stops), encoded by [`HardwareWatchdog::to_flags`]; 0 there: nothing declared (an
    /// I/O process not built on `galfenol-io`). A compatible extension of protocol 3, like CLOCKED.
    pub const HARDWARE_WATCHDOG_MASK: u32 = 0xFFFF << 16;
}

/// What an I/O process's output does by itself if the process stops (SIGKILL, a stall, a crash),
/// as the process declares it in every sample's flags (bits 16–31). `galfenol io-check` reports
/// it; the daemon cannot help here: a stopped I/O process no longer reads its actuations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HardwareWatchdog {
    /// The hardware reaches its safe state (0 V at the amplifier) by itself within this many ms
    /// (1 to [`HardwareWatchdog::MAX_MS`]) after the process stops writing to it: a DAQ card's
    /// output watchdog, an amplifier's enable timeout.
    SafeWithinMs(u16),
    /// None: the output holds the last value written until something writes another, so a
    /// stopped process leaves the last voltage on the amplifier.
    HoldsLastOutput,
    /// A model (a simulator): no hardware is driven, nothing stays energised.
    NoHardware,
}

impl HardwareWatchdog {
    /// The longest declarable time to the safe state, ms (65.5 s; a watchdog that slow protects
    /// nothing).
    pub const MAX_MS: u16 = 0xFFFD;
    const HOLDS: u32 = 0xFFFF;
    const NO_HARDWARE: u32 = 0xFFFE;

    /// The bits of [`SampleFlags::HARDWARE_WATCHDOG_MASK`] that declare it.
    pub fn to_flags(self) -> u32 {
        let field = match self {
            HardwareWatchdog::SafeWithinMs(ms) => u32::from(ms.clamp(1, Self::MAX_MS)),
            HardwareWatchdog::HoldsLastOutput => Self::HOLDS,
            HardwareWatchdog::NoHardware => Self::NO_HARDWARE,
        };
        field << 16
    }

    /// The declaration in a sample's flags (None: the sample declares nothing).
    pub fn from_flags(flags: u32) -> Option<Self> {
        match (flags & SampleFlags::HARDWARE_WATCHDOG_MASK) >> 16 {
            0 => None,
            Self::HOLDS => Some(HardwareWatchdog::HoldsLastOutput),
            Self::NO_HARDWARE => Some(HardwareWatchdog::NoHardware),
            ms => Some(HardwareWatchdog::SafeWithinMs(ms as u16)),
        }
    }
}

/// Daemon → I/O process, once per tick: the command u_c[k] to hold from t_k (zero-order hold).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::Actuation::v4")]
pub struct Actuation {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// [`ActuationFlags`] bits.
    pub flags: u32,
    /// The run (scenario) this belongs to; a new run starts with an ARM message.
    pub run_id: u32,
    /// How many of `predicted_v` hold predictions (0 to [`MAX_PREDICTED`]; 0: none, as every
    /// safe-state actuation).
    pub predicted_count: u32,
    /// k, the tick; 0 for ARM, then 0, 1, 2, … within a run.
    pub sequence: u64,
    /// Scheduled release time of tick k, CLOCK_MONOTONIC in ns (simulated k·T in lockstep).
    pub release_time_ns: u64,
    /// u_c[k] in V, inside the DAC range.
    pub command_v: f64,
    /// When the daemon published this actuation, CLOCK_MONOTONIC ns: a wall-clock I/O process
    /// applies the command from this instant on (plus its own delays). Lockstep runs ignore it.
    pub published_ns: u64,
    /// The commands the controller predicts for ticks k+1, k+2, … (DESIGN §13), V: a wall-clock I/O
    /// process applies the one for tick j from t_j while no actuation j has come, never at or past
    /// its actuation timeout.
    pub predicted_v: [f64; MAX_PREDICTED],
}

/// I/O process → daemon: the measurement y[k] taken at t_k, before u[k] acts.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("galfenol::bus::SensorSample::v4")]
pub struct SensorSample {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// [`SampleFlags`] bits.
    pub flags: u32,
    /// The run this sample belongs to (copied from the actuation that caused it).
    pub run_id: u32,
    /// Process id of the I/O process (0: unknown, e.g. another PID namespace): the daemon watches
    /// it to notice the process's death within a tick instead of waiting for missing samples.
    pub io_pid: u32,
    /// k: sample 0 answers ARM, sample k+1 answers actuation k.
    pub sequence: u64,
    /// t_k, CLOCK_MONOTONIC in ns (simulated k·T in lockstep).
    pub sample_time_ns: u64,
    /// y_meas[k] in m.
    pub displacement_m: f64,
    /// Galfenol current in A, if `HAS_CURRENT`.
    pub current_a: f64,
    /// Noise-free y(t_k) in m, if `HAS_TRUE_DISPLACEMENT` (simulators only).
    pub true_displacement_m: f64,
    /// When the I/O process published this sample, CLOCK_MONOTONIC ns (0 if unknown): the daemon
    /// measures the I/O round trip from its own actuation to this.
    pub io_published_ns: u64,
    /// The command the DAC was outputting at `sample_time_ns` in V, if `HAS_APPLIED_COMMAND`.
    pub applied_command_v: f64,
}

impl Actuation {
    pub fn new(run_id: u32, sequence: u64, release_time_ns: u64, command_v: f64, flags: u32) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            flags,
            run_id,
            predicted_count: 0,
            sequence,
            release_time_ns,
            command_v,
            published_ns: 0,
            predicted_v: [0.0; MAX_PREDICTED],
        }
    }

    /// This actuation carrying `predicted_v` for the ticks after its own (beyond
    /// [`MAX_PREDICTED`] ignored).
    #[inline]
    pub fn with_predictions(mut self, predicted_v: &[f64]) -> Self {
        let n = predicted_v.len().min(MAX_PREDICTED);
        self.predicted_v[..n].copy_from_slice(&predicted_v[..n]);
        self.predicted_count = n as u32;
        self
    }

    /// The predictions it carries (at most [`MAX_PREDICTED`], whatever `predicted_count` says).
    pub fn predicted(&self) -> &[f64] {
        &self.predicted_v[..(self.predicted_count as usize).min(MAX_PREDICTED)]
    }

    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

impl SampleFlags {
    /// The age of a predicted command, ticks, from a sample's flags (0 unless `APPLIED_PREDICTED`).
    pub fn applied_age_ticks(flags: u32) -> u32 {
        if flags & Self::APPLIED_PREDICTED != 0 { (flags & Self::APPLIED_AGE_MASK) >> 8 } else { 0 }
    }

    /// The bits that report a predicted command of `age_ticks` (255 at most).
    pub fn predicted(age_ticks: u64) -> u32 {
        Self::APPLIED_PREDICTED | (age_ticks.min(255) as u32) << 8
    }
}

impl SensorSample {
    pub fn new(run_id: u32, sequence: u64, sample_time_ns: u64, displacement_m: f64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            flags: 0,
            run_id,
            io_pid: 0,
            sequence,
            sample_time_ns,
            displacement_m,
            current_a: f64::NAN,
            true_displacement_m: f64::NAN,
            io_published_ns: 0,
            applied_command_v: f64::NAN,
        }
    }

    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        // The wire layout is the contract with other I/O processes: it must not drift silently.
        assert_eq!(std::mem::size_of::<Actuation>(), 48 + 8 * MAX_PREDICTED);
        assert_eq!(std::mem::size_of::<SensorSample>(), 72);
        assert_eq!(std::mem::align_of::<SensorSample>(), 8);
        // The type names carry the protocol version: a process of another version is refused
        // when it opens the service, instead of reading a layout it does not know.
        assert_eq!(unsafe { <Actuation as ZeroCopySend>::type_name() }, "galfenol::bus::Actuation::v4");
        assert_eq!(unsafe { <SensorSample as ZeroCopySend>::type_name() }, "galfenol::bus::SensorSample::v4");
    }

    #[test]
    fn a_hardware_watchdog_declaration_survives_the_flags_and_leaves_the_other_bits_alone() {
        for w in [
            HardwareWatchdog::SafeWithinMs(1),
            HardwareWatchdog::SafeWithinMs(50),
            HardwareWatchdog::SafeWithinMs(HardwareWatchdog::MAX_MS),
            HardwareWatchdog::HoldsLastOutput,
            HardwareWatchdog::NoHardware,
        ] {
            let flags = SampleFlags::HAS_APPLIED_COMMAND | SampleFlags::CLOCKED | w.to_flags();
            assert_eq!(HardwareWatchdog::from_flags(flags), Some(w));
            assert_eq!(flags & !SampleFlags::HARDWARE_WATCHDOG_MASK, SampleFlags::HAS_APPLIED_COMMAND | SampleFlags::CLOCKED);
        }
        assert_eq!(HardwareWatchdog::from_flags(SampleFlags::HAS_CURRENT), None, "no declaration");
        // 0 ms would read as "nothing declared": it is declared as the shortest, 1 ms.
        assert_eq!(HardwareWatchdog::from_flags(HardwareWatchdog::SafeWithinMs(0).to_flags()), Some(HardwareWatchdog::SafeWithinMs(1)));
    }

    #[test]
    fn flags() {
        let a = Actuation::new(1, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE);
        assert!(a.has(ActuationFlags::ARM) && a.has(ActuationFlags::SAFE_STATE) && !a.has(ActuationFlags::CLAMPED));
        assert_eq!(a.protocol_version, PROTOCOL_VERSION);
    }
}
