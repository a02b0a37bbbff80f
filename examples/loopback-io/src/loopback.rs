//! An analog loopback "stage": the DAC output through a first-order RC low-pass, read by the ADC
//! as a displacement (1 µm per V). What a lab wires up to check its DAQ before connecting a stage.
//!
//! A [`Device`]: it integrates the filter exactly between instants, with the output switching at
//! each command's instant. No clock, no bus, no allocation.

use galfenol_bus::SampleFlags;
use galfenol_io::{Device, DeviceError, HardwareWatchdog, Reading, RunClock};

/// Commands waiting for their instant (more than one per period never happens).
const PENDING: usize = 8;

/// The loopback: y' = (k·u − y)/τ.
pub struct Loopback {
    /// τ in s.
    pub time_constant_s: f64,
    /// k in m per V.
    pub gain_m_per_v: f64,
    /// The DAC output in V.
    output_v: f64,
    /// The filter's output in m.
    displacement_m: f64,
    /// The instant the state is at (None before the first sample of a run).
    at_ns: Option<u64>,
    pending: [(u64, f64); PENDING],
    pending_len: usize,
}

impl Loopback {
    pub fn new(time_constant_s: f64, gain_m_per_v: f64) -> Self {
        Self {
            time_constant_s,
            gain_m_per_v,
            output_v: 0.0,
            displacement_m: 0.0,
            at_ns: None,
            pending: [(0, 0.0); PENDING],
            pending_len: 0,
        }
    }

    /// Exact step response over `dt_s` with the output held.
    fn hold_for(&mut self, dt_s: f64) {
        let target_m = self.gain_m_per_v * self.output_v;
        self.displacement_m = target_m + (self.displacement_m - target_m) * (-dt_s / self.time_constant_s).exp();
    }

    fn advance_to(&mut self, until_ns: u64) {
        let Some(mut at_ns) = self.at_ns else {
            self.at_ns = Some(until_ns);
            return;
        };
        let due = self.pending[..self.pending_len].iter().take_while(|p| p.0 <= until_ns).count();
        for i in 0..due {
            let (switch_ns, command_v) = self.pending[i];
            let switch_ns = switch_ns.max(at_ns);
            self.hold_for((switch_ns - at_ns) as f64 * 1e-9);
            self.output_v = command_v;
            at_ns = switch_ns;
        }
        self.pending.copy_within(due..self.pending_len, 0);
        self.pending_len -= due;
        if until_ns > at_ns {
            self.hold_for((until_ns - at_ns) as f64 * 1e-9);
            at_ns = until_ns;
        }
        self.at_ns = Some(at_ns);
    }
}

impl Device for Loopback {
    fn sample_flags(&self) -> u32 {
        SampleFlags::HAS_APPLIED_COMMAND
    }

    /// A DAQ with real wires: it cannot run in simulated time.
    fn is_hardware(&self) -> bool {
        true
    }

    /// The loopback's "DAC" is this process's own model, which has no watchdog: declared as
    /// such (`io-check --hardware` warns about it). A real card's driver declares what the card
    /// does when nothing writes it, e.g. `HardwareWatchdog::SafeWithinMs(20)` for an output
    /// watchdog that goes to 0 V 20 ms after the last write (docs/writing-an-io-process.md, "A real DAQ
    /// needs a hardware watchdog").
    fn hardware_watchdog(&self) -> HardwareWatchdog {
        HardwareWatchdog::HoldsLastOutput
    }

    /// A model of the wires, so its reading is final once the commands are known (a real card
    /// converts at the instant: leave this at its default, None). Commands act on arrival.
    fn sample_ahead_ns(&self) -> Option<u64> {
        Some(0)
    }

    fn start_run(&mut self, _run_id: u32, _clock: RunClock, _at_ns: u64) -> Result<(), DeviceError> {
        // The wires do not reset; the DAC goes to 0 V and the filter discharges from there.
        self.output_v = 0.0;
        self.pending_len = 0;
        self.at_ns = None;
        Ok(())
    }

    fn sample_at(&mut self, at_ns: u64) -> Reading {
        self.advance_to(at_ns);
        Reading {
            displacement_m: self.displacement_m,
            current_a: f64::NAN,
            true_displacement_m: f64::NAN,
            applied_command_v: self.output_v,
        }
    }

    fn apply_at(&mut self, at_ns: u64, command_v: f64) {
        let at_ns = at_ns.max(self.pending[..self.pending_len].last().map_or(0, |p| p.0));
        let slot = self.pending_len.min(PENDING - 1);
        self.pending[slot] = (at_ns, command_v);
        self.pending_len = slot + 1;
    }

    fn apply_safe_state(&mut self, at_ns: u64) {
        self.pending_len = self.pending[..self.pending_len].iter().take_while(|p| p.0 <= at_ns).count();
        self.apply_at(at_ns, 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_settles_to_the_gain_with_the_time_constant() {
        let mut d = Loopback::new(1e-3, 1e-6);
        d.start_run(0, RunClock::Wall, 0).unwrap();
        d.sample_at(0);
        d.apply_at(0, 2.0);
        let one_tau = d.sample_at(1_000_000);
        assert!((one_tau.displacement_m / 2e-6 - (1.0 - (-1.0f64).exp())).abs() < 1e-12, "{one_tau:?}");
        assert_eq!(one_tau.applied_command_v, 2.0);
        let settled = d.sample_at(20_000_000);
        assert!((settled.displacement_m - 2e-6).abs() < 1e-12);
    }

    #[test]
    fn a_command_acts_only_from_its_instant_and_the_safe_state_wins() {
        let mut d = Loopback::new(1e-3, 1e-6);
        d.start_run(0, RunClock::Wall, 0).unwrap();
        d.sample_at(0);
        d.apply_at(500_000, 1.0);
        let before = d.sample_at(400_000);
        assert_eq!((before.displacement_m, before.applied_command_v), (0.0, 0.0));
        d.apply_at(900_000, 3.0);
        d.apply_safe_state(800_000);
        let after = d.sample_at(1_000_000);
        assert_eq!(after.applied_command_v, 0.0, "the 3 V on its way was dropped by the safe state");
        assert!(after.displacement_m > 0.0, "the 1 V acted from 0.5 to 0.8 ms");
    }
}
