//! The digital twin as a [`Device`] of the I/O contract: what a DAQ card would be for hardware.
//!
//! Wall clock: the twin is integrated from one sample instant to the next, the command switching
//! at each command's arrival plus the twin's transport delay (several switches in one span if the
//! simulator ran late and caught up). Simulated time (lockstep): whole periods, `Twin::advance`
//! per actuation, bit for bit the in-process experiment. Allocates only when a run starts (a new
//! twin); never reads a clock, never touches the bus.

use galfenol_bus::SampleFlags;
use galfenol_io::{Device, DeviceError, HardwareWatchdog, Reading, RunClock};
use galfenol_settings::Config;
use galfenol_twin::{PeriodRecord, Switch, Twin, TwinParams};

/// Most commands waiting to take effect at once (more than a period's worth never happens: a
/// command takes effect a transport delay after it arrives, and arrives at most once a tick).
const PENDING: usize = 16;

/// The twin of each run's scenario, behind the contract.
pub struct TwinDevice {
    config: Config,
    seed: Option<u64>,
    noise_free: bool,
    period_ns: u64,
    run: Option<TwinRun>,
}

struct TwinRun {
    twin: Twin,
    clock: RunClock,
    /// The twin's transport delay, in ns (wall clock: added to each command's arrival).
    delay_ns: u64,
    /// The instant the twin's state is at.
    at_ns: u64,
    /// Wall clock: commands not yet in effect, (instant, V), in time order.
    pending: [(u64, f64); PENDING],
    pending_len: usize,
    /// Lockstep: the command of the period starting at `at_ns`, if one came.
    next_command_v: Option<f64>,
    /// What the last span applied, and for how long.
    last_record: PeriodRecord,
    /// Wall clock: the twin has been integrated once. Before that it is at rest in the safe
    /// state, and its clock starts one period before the first sample after the ARM answer (as
    /// in lockstep, where tick 0 is the first release: the disturbance starts there too).
    started: bool,
}

impl TwinDevice {
    /// `seed` replaces every twin's noise seed; `noise_free` removes the sensor noise.
    pub fn new(config: Config, seed: Option<u64>, noise_free: bool) -> Self {
        let period_ns = (config.sample_period_s() * 1e9).round() as u64;
        Self { config, seed, noise_free, period_ns, run: None }
    }

    /// How long each DAC output was applied over the last span between two samples (wall clock).
    pub fn last_record(&self) -> Option<&PeriodRecord> {
        self.run.as_ref().map(|r| &r.last_record)
    }

    fn twin_for(&self, run_id: u32) -> Result<Twin, DeviceError> {
        let scenario = self.config.scenarios.get(run_id as usize).ok_or_else(|| DeviceError::UnknownRun {
            run_id,
            reason: format!(
                "the configuration has only {} scenario(s): are the daemon and the simulator using the same file?",
                self.config.scenarios.len()
            ),
        })?;
        let mut p: TwinParams = scenario.twin.clone();
        if let Some(seed) = self.seed {
            p.seed = seed;
        }
        if self.noise_free {
            p.sensor_noise_rms_m = 0.0;
        }
        Twin::new(p).map_err(|e| DeviceError::UnknownRun { run_id, reason: format!("cannot build the twin of {}: {e}", scenario.name) })
    }
}

impl TwinRun {
    fn reading(&self) -> Reading {
        let m = self.twin.measurement();
        Reading {
            displacement_m: m.displacement_m,
            current_a: m.current_a,
            true_displacement_m: m.true_displacement_m,
            applied_command_v: self.twin.held_output_v(),
        }
    }

    /// Lockstep: whole periods up to `until_ns`, the first with the command that came for it.
    fn advance_periods(&mut self, until_ns: u64, period_ns: u64) {
        while self.at_ns + period_ns <= until_ns {
            let u = self.next_command_v.take().unwrap_or(self.twin.held_output_v());
            self.twin.advance(u);
            self.at_ns += period_ns;
        }
    }

    /// Wall clock: integrate to `until_ns` with the commands that take effect by then.
    fn advance_span(&mut self, until_ns: u64, period_ns: u64) {
        if !self.started {
            self.at_ns = self.at_ns.max(until_ns.saturating_sub(period_ns));
            self.started = true;
        }
        if until_ns <= self.at_ns {
            return;
        }
        let mut switches = [Switch { offset_s: 0.0, command_v: 0.0 }; PENDING];
        let due = self.pending[..self.pending_len].iter().take_while(|p| p.0 <= until_ns).count();
        for (w, &(at_ns, command_v)) in switches.iter_mut().zip(&self.pending[..due]) {
            *w = Switch { offset_s: at_ns.saturating_sub(self.at_ns) as f64 * 1e-9, command_v };
        }
        self.pending.copy_within(due..self.pending_len, 0);
        self.pending_len -= due;
        self.last_record = self.twin.advance_span((until_ns - self.at_ns) as f64 * 1e-9, &switches[..due]);
        self.at_ns = until_ns;
    }

    /// Wall clock: `command_v` from `at_ns` on (after any command already waiting).
    fn push(&mut self, at_ns: u64, command_v: f64) {
        let at_ns = at_ns.max(self.at_ns).max(self.pending[..self.pending_len].last().map_or(0, |p| p.0));
        if self.pending_len == PENDING {
            // Cannot happen at one command a tick; keep the newest command rather than lose it.
            self.pending[PENDING - 1] = (at_ns, command_v);
        } else {
            self.pending[self.pending_len] = (at_ns, command_v);
            self.pending_len += 1;
        }
    }
}

impl Device for TwinDevice {
    fn sample_flags(&self) -> u32 {
        SampleFlags::HAS_CURRENT | SampleFlags::HAS_TRUE_DISPLACEMENT | SampleFlags::HAS_APPLIED_COMMAND
    }

    fn is_hardware(&self) -> bool {
        false
    }

    /// A model: it drives no amplifier, so nothing stays energised when the process stops.
    fn hardware_watchdog(&self) -> HardwareWatchdog {
        HardwareWatchdog::NoHardware
    }

    /// The twin's commands act its transport delay after they are published: its reading at an
    /// instant is final once the commands that act before it are known.
    fn sample_ahead_ns(&self) -> Option<u64> {
        Some(self.run.as_ref().map_or(0, |r| r.delay_ns))
    }

    fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError> {
        let twin = self.twin_for(run_id)?;
        let delay_ns = (twin.params().transport_delay_s * 1e9).round() as u64;
        self.run = Some(TwinRun {
            twin,
            clock,
            delay_ns,
            at_ns,
            pending: [(0, 0.0); PENDING],
            pending_len: 0,
            next_command_v: None,
            last_record: PeriodRecord::default(),
            started: false,
        });
        Ok(())
    }

    fn sample_at(&mut self, at_ns: u64) -> Reading {
        let period_ns = self.period_ns;
        let Some(r) = self.run.as_mut() else {
            return Reading { displacement_m: 0.0, current_a: 0.0, true_displacement_m: 0.0, applied_command_v: 0.0 };
        };
        match r.clock {
            RunClock::Simulated => r.advance_periods(at_ns, period_ns),
            RunClock::Wall => r.advance_span(at_ns, period_ns),
        }
        r.reading()
    }

    fn apply_at(&mut self, at_ns: u64, command_v: f64) {
        let period_ns = self.period_ns;
        let Some(r) = self.run.as_mut() else { return };
        match r.clock {
            RunClock::Simulated => {
                // Periods without an actuation (a gap) hold the last output.
                r.advance_periods(at_ns, period_ns);
                r.next_command_v = Some(command_v);
            }
            RunClock::Wall => {
                let delay_ns = r.delay_ns;
                r.push(at_ns + delay_ns, command_v);
            }
        }
    }

    fn apply_safe_state(&mut self, at_ns: u64) {
        let Some(r) = self.run.as_mut() else { return };
        match r.clock {
            RunClock::Simulated => {
                r.twin.apply_safe_state();
                r.next_command_v = None;
            }
            RunClock::Wall => {
                // The safe state wins over commands still on their way.
                let keep = r.pending[..r.pending_len].iter().take_while(|p| p.0 <= at_ns).count();
                r.pending_len = keep;
                r.push(at_ns, 0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> TwinDevice {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/default.toml");
        TwinDevice::new(galfenol_settings::load(std::path::Path::new(path)).unwrap(), None, true)
    }

    const T: u64 = 100_000;

    #[test]
    fn lockstep_is_the_twin_advanced_per_actuation() {
        let mut d = device();
        let mut twin = d.twin_for(0).unwrap();
        d.start_run(0, RunClock::Simulated, 0).unwrap();
        for k in 0..500u64 {
            let u = (k as f64 * 0.03).sin();
            d.apply_at(k * T, u);
            let r = d.sample_at((k + 1) * T);
            twin.advance(u);
            assert_eq!(r.displacement_m, twin.measurement().displacement_m, "tick {k}");
            assert_eq!(r.applied_command_v, u);
        }
    }

    #[test]
    fn a_wall_clock_command_on_time_is_the_lockstep_twin() {
        // Commands published exactly at their release and samples on the release grid: the
        // wall-clock path gives the lockstep twin (same switch instant, same substeps).
        let (mut wall, mut lock) = (device(), device());
        let t0 = 5_000_000;
        wall.start_run(0, RunClock::Wall, t0).unwrap();
        lock.start_run(0, RunClock::Simulated, 0).unwrap();
        for k in 0..300u64 {
            let u = 2.0 * (k as f64 * 0.05).sin();
            wall.apply_at(t0 + k * T, u);
            lock.apply_at(k * T, u);
            let (a, b) = (wall.sample_at(t0 + (k + 1) * T), lock.sample_at((k + 1) * T));
            assert!((a.displacement_m - b.displacement_m).abs() <= 1e-9 * b.displacement_m.abs().max(1e-12), "tick {k}: {a:?} {b:?}");
        }
        let rec = wall.last_record().unwrap();
        assert!((rec.outputs().iter().map(|o| o.1).sum::<f64>() - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn a_late_command_holds_the_old_one_longer() {
        let mut d = device();
        d.start_run(0, RunClock::Wall, 0).unwrap();
        d.apply_at(0, 1.0);
        d.sample_at(T);
        // Command 2 V published 50 µs into the period: 1 V for 50 + 20 µs, 2 V for 30 µs.
        d.apply_at(T + 50_000, 2.0);
        d.sample_at(2 * T);
        let rec = *d.last_record().unwrap();
        assert!((rec.applied_s(1.0) - 70e-6).abs() < 1e-12 && (rec.applied_s(2.0) - 30e-6).abs() < 1e-12, "{rec:?}");
        // Published after the next sample instant: it acts only from its arrival.
        d.apply_at(3 * T + 10_000, 3.0);
        d.sample_at(3 * T);
        assert_eq!(d.last_record().unwrap().outputs(), &[(2.0, 1e-4)]);
        d.sample_at(4 * T);
        let rec = *d.last_record().unwrap();
        assert!((rec.applied_s(3.0) - 70e-6).abs() < 1e-12, "{rec:?}");
        // The safe state drops commands still on their way.
        d.apply_at(4 * T + 10_000, 4.0);
        d.apply_safe_state(4 * T + 15_000);
        let r = d.sample_at(5 * T);
        assert_eq!(r.applied_command_v, 0.0);
        assert!(d.last_record().unwrap().outputs().iter().all(|o| o.0 != 4.0));
    }
}
