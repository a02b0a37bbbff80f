//! The I/O process's loop over the bus: take actuations, let the contract decide, wait for the
//! next sample instant (a periodic timer on the release grid, an event, or a bounded spin),
//! publish samples.
//!
//! Ports are created on the calling thread (iceoryx2 ports are not Send). The loop allocates
//! only in iceoryx2's loan; it never does file I/O, and never blocks longer than until the next
//! sample instant while a run is on the grid. With a [`Health`] (a supervisor thread spawned
//! before the real-time set-up) it beats once per pass and reports the device's output, with
//! relaxed atomic stores only; every sample declares the device's hardware watchdog.

use crate::contract::{CeilingError, CommandCeiling, Contract, ContractError, Summary, Timing};
use crate::device::{Device, DeviceError, HardwareWatchdog, Reading, RunClock};
use crate::notify::Health;
use crate::rules::Rule;
use galfenol_bus::ports::{BusError, IoServices, node, port_error, transfer_error};
use galfenol_bus::{Actuation, SampleFlags, SensorSample, ServiceNames};
use galfenol_rt::clock::{GridTimer, monotonic_ns};
use galfenol_settings::{Config, WaitMode};
use iceoryx2::port::listener::ListenerWaitError;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Who this is, for the bus's error messages ("plant simulator", "DAQ I/O process").
    pub role: &'static str,
    /// The systemd supervisor's [`Health`] (`notify::Supervisor::spawn`), or None.
    pub health: Option<Arc<Health>>,
    pub timing: Timing,
    pub wait: WaitMode,
    /// With `WaitMode::Spin`: keep spinning this long after the last activity, then poll every
    /// 50 µs (between runs).
    pub spin_budget_ns: u64,
    /// Exit after this many runs have ended (None: serve until stopped).
    pub max_runs: Option<u32>,
    /// Deliberate violations (negative controls of `galfenol io-check`); empty in operation.
    pub breaks: Vec<Rule>,
    /// The I/O process's own hard ceiling, ±V: every command beyond it is clamped to it before it
    /// reaches the device, and counted (`Summary::clamped_to_ceiling`), whatever the daemon sends.
    /// Required, no default: the stage's hardware limit (e.g. the amplifier's input range);
    /// [`serve`] refuses a non-finite or non-positive one before it opens a port.
    pub command_ceiling_v: f64,
}

impl ServeOptions {
    /// The options a configuration file gives (`[plant_sim]` and the sample rate), for `role`,
    /// with the process's hard ceiling `command_ceiling_v` (±V; the simulator passes
    /// `plant_sim.command_ceiling_v`, a hardware I/O process its own amplifier's limit).
    pub fn from_config(config: &Config, role: &'static str, command_ceiling_v: f64) -> Result<Self, CeilingError> {
        let command_ceiling_v = CommandCeiling::new(command_ceiling_v)?.volts();
        let period_ns = (config.sample_period_s() * 1e9).round() as u64;
        let sim = &config.plant_sim;
        Ok(Self {
            role,
            health: None,
            timing: Timing {
                period_ns,
                aperture_offset_ns: sim.adc_offset_ns,
                actuation_timeout_ns: sim.actuation_timeout_ns,
                clocked: sim.wait != WaitMode::Event,
            },
            wait: sim.wait,
            spin_budget_ns: sim.spin_budget_ns,
            max_runs: None,
            breaks: Vec::new(),
            command_ceiling_v,
        })
    }
}

/// Why serving stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Contract(#[from] ContractError),
    /// The sample-grid timer (`wait = "clock"`) failed.
    #[error("the sample-grid timer (timerfd): {0}")]
    Timer(#[from] std::io::Error),
}

/// Serve the I/O contract for `names` with `device` until `stop` is set (or `max_runs` runs have
/// ended). `on_ready` is called once the ports exist (launchers wait for it). `rewrite` sees
/// every sample before it is published and returns how many copies to publish (1 in operation;
/// the simulator's fault injection corrupts, repeats or drops samples there).
pub fn serve(
    device: &mut impl Device,
    opts: &ServeOptions,
    names: &ServiceNames,
    stop: &AtomicBool,
    on_ready: impl FnOnce(),
    mut rewrite: impl FnMut(&mut SensorSample) -> u32,
) -> Result<Summary, ServeError> {
    let ceiling = CommandCeiling::new(opts.command_ceiling_v).map_err(ContractError::from)?;
    let health = opts.health.as_deref();
    let device = &mut Watched { inner: device, health };
    let node = node("galfenol-io")?;
    let io = IoServices::open(&node, names)?;
    let publisher = io.sensor.publisher_builder().create().map_err(|e| io.publisher_error(opts.role, &names.sensor(), e))?;
    let subscriber = io.actuation.subscriber_builder().create().map_err(|e| port_error(&names.actuation(), e))?;
    let notifier = io.sensor_event.notifier_builder().create().map_err(|e| port_error(&names.sensor_event(), e))?;
    // Events wake it between runs, in lockstep, and (wait = "event") during wall-clock runs.
    let listener = match opts.wait {
        WaitMode::Event | WaitMode::Clock => {
            Some(io.actuation_event.listener_builder().create().map_err(|e| port_error(&names.actuation_event(), e))?)
        }
        WaitMode::Spin => None,
    };
    on_ready();

    // CLOCKED follows from the wait: only a process that waits on the actuation event needs it.
    let mut contract = Contract::new(Timing { clocked: opts.wait != WaitMode::Event, ..opts.timing }, ceiling, &opts.breaks);
    let mut timer = if opts.wait == WaitMode::Clock { Some(GridTimer::new()?) } else { None };
    // The grid the timer is armed on, to re-arm when a new run brings another.
    let mut timer_grid: Option<(u64, u64)> = None;
    let mut last_activity_ns = monotonic_ns();
    // The first failed send; the loop returns it after the contract's call (no allocation).
    let failure: std::cell::RefCell<Option<BusError>> = std::cell::RefCell::new(None);
    let io_pid = std::process::id();
    let mut publish = |mut sample: SensorSample| {
        if failure.borrow().is_some() {
            return;
        }
        // The daemon watches this process through it (a pidfd) and faults as soon as it exits.
        sample.io_pid = io_pid;
        let copies = rewrite(&mut sample);
        let mut send = || -> Result<(), BusError> {
            for _ in 0..copies {
                sample.io_published_ns = monotonic_ns();
                let loan = publisher.loan_uninit().map_err(|e| transfer_error(&names.sensor(), "loan a sample", e))?;
                loan.write_payload(sample).send().map_err(|e| transfer_error(&names.sensor(), "send", e))?;
            }
            if copies > 0 {
                notifier.notify().map_err(|e| transfer_error(&names.sensor_event(), "notify", e))?;
            }
            Ok(())
        };
        if let Err(e) = send() {
            *failure.borrow_mut() = Some(e);
        }
    };

    // Serving ends (stop, max_runs or an error): the supervisor's pings stop for good.
    let _ended = EndOnDrop(health);
    while !stop.load(Ordering::Relaxed) {
        if let Some(h) = health {
            h.beat();
            h.set_counts(u64::from(contract.summary().runs), contract.summary().safe_state_timeouts);
        }
        if opts.max_runs.is_some_and(|m| contract.summary().runs >= m) {
            break;
        }
        // The time is read before the actuations are: every actuation published before it is
        // in the drain below, so the samples taken up to it see the whole history (read after
        // the drain, a stall between the two would let samples miss commands published meanwhile).
        let looked_ns = monotonic_ns();
        let mut received_any = false;
        while let Some(sample) = subscriber.receive().map_err(|e| transfer_error(&names.actuation(), "receive", e))? {
            received_any = true;
            let a: Actuation = *sample;
            drop(sample);
            contract.on_actuation(&a, monotonic_ns(), device, &mut publish)?;
            if contract.is_simulated() {
                // Simulated time at the daemon's priority: its wake-up does not preempt us, so
                // hand it the CPU now; its next actuation is there when we look again.
                std::thread::yield_now();
            }
        }
        contract.on_time(looked_ns, device, &mut publish);
        if let Some(e) = failure.borrow_mut().take() {
            return Err(e.into());
        }
        if received_any {
            last_activity_ns = looked_ns;
        }

        // Wait for the next sample, or for an actuation when there is no grid. A device that
        // samples on its instants is woken at them; one that can sample ahead (a simulator) is
        // woken at each release, by the same timer expiry as the daemon (on a VM each timer
        // interrupt is a trapped exit: one per period, not two), to take the actuation and
        // publish the next sample at once, and when the sample is due if the actuation is late.
        let ahead_ns = device.sample_ahead_ns();
        let timer_wanted = contract.release_grid_ns().map(|(t0_ns, period_ns)| {
            let first_ns = if ahead_ns.is_some() { t0_ns } else { t0_ns.saturating_add_signed(opts.timing.aperture_offset_ns) };
            (first_ns, period_ns)
        });
        if let Some(t) = timer.as_mut()
            && timer_wanted != timer_grid
        {
            match timer_wanted {
                Some((first_ns, period_ns)) => t.arm(first_ns, period_ns)?,
                None => t.disarm()?,
            }
            timer_grid = timer_wanted;
        }
        let now = monotonic_ns();
        match contract.next_sample_ns() {
            Some(at_ns) if at_ns <= now || contract.next_sample_final(device, now) => {}
            Some(at_ns) => {
                // The latest moment to take the sample: its instant, or, for a model, the
                // instant less its lead (then nothing that arrives later can change it).
                let due_ns = at_ns.saturating_sub(ahead_ns.unwrap_or(0));
                match opts.wait {
                    WaitMode::Clock => {
                        // The release before this sample, whose actuation a model waits for.
                        let release_ns = at_ns.saturating_add_signed(-opts.timing.aperture_offset_ns) - opts.timing.period_ns;
                        match timer.as_ref() {
                            Some(t) if ahead_ns.is_none() || now < release_ns => {
                                t.wait()?;
                            }
                            // Woken with the daemon and its actuation not in yet: once it is
                            // published the daemon (at or above our priority) runs on, so look
                            // again when the sample is due; no polling.
                            _ => galfenol_rt::clock::sleep_until_ns(due_ns),
                        }
                    }
                    WaitMode::Event => {
                        if let Some(l) = &listener {
                            // Polled with an ns timeout (`timed_wait` rounds up to milliseconds).
                            galfenol_bus::ports::wait_event(l, &names.actuation_event(), due_ns.saturating_sub(now))?;
                        }
                    }
                    // Spin (only on a CPU of its own, the configuration makes sure): yield, so
                    // any other runnable thread of this CPU runs at once.
                    WaitMode::Spin => std::thread::yield_now(),
                }
            }
            None => match &listener {
                Some(l) => match l.timed_wait(|_| {}, Duration::from_millis(5)) {
                    // A signal (SIGINT/SIGTERM) ends the wait; the loop condition sees `stop`.
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(transfer_error(&names.actuation_event(), "wait", e).into()),
                },
                None if now.saturating_sub(last_activity_ns) < opts.spin_budget_ns => std::thread::yield_now(),
                None => galfenol_rt::clock::sleep_until_ns(now + 50_000),
            },
        }
    }
    // Stopped (SIGTERM): leave the output at the safe state, whatever the daemon last sent.
    device.apply_safe_state(monotonic_ns());
    Ok(contract.summary().clone())
}

/// Ends the [`Health`] when serving returns, by any path.
struct EndOnDrop<'a>(Option<&'a Health>);

impl Drop for EndOnDrop<'_> {
    fn drop(&mut self) {
        if let Some(h) = self.0 {
            h.end();
        }
    }
}

/// The device as the loop drives it: every call passed on, what the output was told reported
/// to the [`Health`], and the hardware-watchdog declaration added to every sample's flags.
struct Watched<'a, D: Device> {
    inner: &'a mut D,
    health: Option<&'a Health>,
}

impl<D: Device> Device for Watched<'_, D> {
    fn sample_flags(&self) -> u32 {
        (self.inner.sample_flags() & !SampleFlags::HARDWARE_WATCHDOG_MASK) | self.inner.hardware_watchdog().to_flags()
    }

    fn is_hardware(&self) -> bool {
        self.inner.is_hardware()
    }

    fn hardware_watchdog(&self) -> HardwareWatchdog {
        self.inner.hardware_watchdog()
    }

    fn sample_ahead_ns(&self) -> Option<u64> {
        self.inner.sample_ahead_ns()
    }

    fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError> {
        // A run starts at the safe state (the trait's duty), whatever the device makes of it.
        if let Some(h) = self.health {
            h.safe_state();
        }
        self.inner.start_run(run_id, clock, at_ns)
    }

    fn sample_at(&mut self, at_ns: u64) -> Reading {
        self.inner.sample_at(at_ns)
    }

    fn apply_at(&mut self, at_ns: u64, command_v: f64) {
        if let Some(h) = self.health {
            h.output(command_v);
        }
        self.inner.apply_at(at_ns, command_v)
    }

    fn apply_safe_state(&mut self, at_ns: u64) {
        if let Some(h) = self.health {
            h.safe_state();
        }
        self.inner.apply_safe_state(at_ns)
    }
}
