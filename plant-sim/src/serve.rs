//! The simulator's loop: wait for actuation (event, spin, or the release grid), integrate, publish.
//!
//! One twin per run, built from the scenario the ARM message names (its index in the configuration
//! both processes load). Allocation happens only when a run starts (a new twin) and in iceoryx2's
//! loan; the loop never does file I/O.

use crate::inject::{self, Injection};
use galfenol_bus::ports::{BusError, IoServices, node, port_error};
use galfenol_bus::{Actuation, ActuationFlags, PROTOCOL_VERSION, SampleFlags, SensorSample, ServiceNames};
use galfenol_rt::clock::{GridTimer, monotonic_ns};
use galfenol_settings::{Config, WaitMode};
use galfenol_twin::{Twin, TwinParams};
use iceoryx2::port::listener::ListenerWaitError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A clocked simulator wakes this long after each release: at the daemon's priority (the hand-over
/// layout) the daemon, woken at the release itself, is then first in line, and one timer
/// interrupt still serves both.
const CLOCK_WAKE_AFTER_RELEASE_NS: u64 = 1_000;

/// How to run.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub config: Config,
    /// Overrides every twin's noise seed.
    pub seed: Option<u64>,
    /// No sensor noise.
    pub noise_free: bool,
    /// Wait mode (from the config unless overridden).
    pub wait: WaitMode,
    /// Exit after this many runs have ended (None: serve until stopped).
    pub max_runs: Option<u32>,
    /// Samples to corrupt on purpose (`--inject`); empty in normal operation.
    pub inject: Vec<Injection>,
}

/// What happened, for the log at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ServeSummary {
    pub runs: u32,
    pub periods: u64,
    /// Actuations repeated or out of order (ignored).
    pub duplicates: u64,
    /// Actuations missing in a sequence (the previous command was held over them).
    pub gaps: u64,
    /// Messages of another protocol version or run.
    pub foreign: u64,
    /// Times the safe state was applied because actuation stopped.
    pub safe_state_timeouts: u64,
    /// Runs joined mid-way (a restarted simulator picking up a daemon in fault).
    pub joins: u32,
}

/// Why the simulator stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    /// An ARM named a run the configuration does not have.
    #[error("ARM for run {run_id}, but the configuration has only {scenarios} scenario(s): are both processes using the same file?")]
    UnknownRun { run_id: u32, scenarios: usize },
    /// A twin could not be built.
    #[error("cannot build the twin of scenario {0}: {1}")]
    Twin(String, String),
    /// The release-grid timer (`wait = "clock"`) failed.
    #[error("the release-grid timer (timerfd): {0}")]
    Timer(#[from] std::io::Error),
}

/// A clocked run ended or was abandoned: its grid no longer applies.
fn leave_grid(timer: &mut Option<GridTimer>) -> Result<(), ServeError> {
    match timer {
        Some(t) if t.is_armed() => Ok(t.disarm()?),
        _ => Ok(()),
    }
}

struct Run {
    run_id: u32,
    twin: Twin,
    /// Sequence number of the twin's tick 0 (0, or the tick at which the run was joined).
    sequence_offset: u64,
    /// The sequence number of the next expected actuation.
    expected: u64,
    last_command_v: f64,
    /// When the last actuation arrived; None until the first one after ARM (the ARM state is
    /// already the safe state, and the daemon may wait before its first release).
    last_actuation_ns: Option<u64>,
    safe_state: bool,
    /// Simulated time (ARM with LOCKSTEP): no actuation timeout.
    lockstep: bool,
    /// Woken by the release grid, not by events (`wait = "clock"`, real time): samples carry
    /// `SampleFlags::CLOCKED` so that the daemon does not notify each actuation.
    clocked: bool,
    /// The release of the next expected actuation (the last one's release + T), CLOCK_MONOTONIC.
    next_release_ns: Option<u64>,
}

impl Run {
    /// A run whose twin's tick 0 is sequence `first_sequence`, in the safe state, no actuation yet.
    fn new(run_id: u32, twin: Twin, first_sequence: u64, lockstep: bool, wait: WaitMode) -> Self {
        Self {
            run_id,
            twin,
            sequence_offset: first_sequence,
            expected: first_sequence,
            last_command_v: 0.0,
            last_actuation_ns: None,
            safe_state: false,
            lockstep,
            clocked: wait == WaitMode::Clock && !lockstep,
            next_release_ns: None,
        }
    }
}

fn twin_for(opts: &ServeOptions, run_id: u32) -> Result<Twin, ServeError> {
    let scenario =
        opts.config.scenarios.get(run_id as usize).ok_or(ServeError::UnknownRun { run_id, scenarios: opts.config.scenarios.len() })?;
    let mut p: TwinParams = scenario.twin.clone();
    if let Some(seed) = opts.seed {
        p.seed = seed;
    }
    if opts.noise_free {
        p.sensor_noise_rms_m = 0.0;
    }
    Twin::new(p).map_err(|e| ServeError::Twin(scenario.name.clone(), e.to_string()))
}

fn sample_of(run: &Run, sample_time_ns: u64) -> SensorSample {
    let m = run.twin.measurement();
    let mut s = SensorSample::new(run.run_id, run.sequence_offset + m.tick, sample_time_ns, m.displacement_m);
    s.io_pid = std::process::id();
    s.current_a = m.current_a;
    s.true_displacement_m = m.true_displacement_m;
    s.flags = SampleFlags::HAS_CURRENT
        | SampleFlags::HAS_TRUE_DISPLACEMENT
        | if run.safe_state { SampleFlags::SAFE_STATE_APPLIED } else { 0 }
        // On the grid only once an actuation has told us a release (the ARM answer is not).
        | if run.clocked && run.next_release_ns.is_some() { SampleFlags::CLOCKED } else { 0 };
    s
}

/// Serve the I/O contract for `names` until `stop` is set (or `max_runs` runs have ended).
/// `on_ready` is called once the ports exist (launchers wait for it).
pub fn serve(opts: &ServeOptions, names: &ServiceNames, stop: &AtomicBool, on_ready: impl FnOnce()) -> Result<ServeSummary, ServeError> {
    let node = node("galfenol-plant-sim")?;
    let io = IoServices::open(&node, names)?;
    let publisher = io
        .sensor
        .publisher_builder()
        .create()
        .map_err(|e| io.publisher_error("I/O process (plant simulator or hardware)", &names.sensor(), e))?;
    let subscriber = io.actuation.subscriber_builder().create().map_err(|e| port_error(&names.actuation(), e))?;
    let notifier = io.sensor_event.notifier_builder().create().map_err(|e| port_error(&names.sensor_event(), e))?;
    // Clocked: events still wake it between runs (ARM) and in lockstep runs.
    let listener = match opts.wait {
        WaitMode::Event | WaitMode::Clock => {
            Some(io.actuation_event.listener_builder().create().map_err(|e| port_error(&names.actuation_event(), e))?)
        }
        WaitMode::Spin => None,
    };
    on_ready();

    let timeout_ns = opts.config.plant_sim.actuation_timeout_ns;
    let spin_budget_ns = opts.config.plant_sim.spin_budget_ns;
    let mut last_activity_ns = monotonic_ns();
    let mut summary = ServeSummary::default();
    let mut run: Option<Run> = None;
    let period_ns = (opts.config.sample_period_s() * 1e9).round() as u64;
    // Clocked: one periodic timer per run on the daemon's release grid. It re-arms itself in the
    // kernel, so waiting on it costs no timer write per period (a trapped one on a VM).
    let mut grid_timer = if opts.wait == WaitMode::Clock { Some(GridTimer::new()?) } else { None };
    let publish = |mut sample: SensorSample| -> Result<(), ServeError> {
        let copies = if opts.inject.is_empty() { 1 } else { inject::apply(&opts.inject, &mut sample, period_ns) };
        for _ in 0..copies {
            sample.io_published_ns = monotonic_ns();
            let loan = publisher.loan_uninit().map_err(|e| port_error(&names.sensor(), e))?;
            loan.write_payload(sample).send().map_err(|e| port_error(&names.sensor(), e))?;
        }
        if copies > 0 {
            notifier.notify().map_err(|e| port_error(&names.sensor_event(), e))?;
        }
        Ok(())
    };

    while !stop.load(Ordering::Relaxed) {
        if opts.max_runs.is_some_and(|m| summary.runs >= m) {
            break;
        }
        let mut received_any = false;
        while let Some(sample) = subscriber.receive().map_err(|e| port_error(&names.actuation(), e))? {
            received_any = true;
            let a: Actuation = *sample;
            drop(sample);
            if a.protocol_version != PROTOCOL_VERSION {
                summary.foreign += 1;
                continue;
            }
            if a.has(ActuationFlags::ARM) {
                let twin = twin_for(opts, a.run_id)?;
                let r = Run::new(a.run_id, twin, 0, a.has(ActuationFlags::LOCKSTEP), opts.wait);
                leave_grid(&mut grid_timer)?;
                publish(sample_of(&r, a.release_time_ns))?;
                run = Some(r);
                continue;
            }
            let joinable = a.has(ActuationFlags::SAFE_STATE) && !a.has(ActuationFlags::END_OF_RUN);
            if joinable && run.as_ref().is_none_or(|r| r.run_id != a.run_id) {
                // A daemon in fault (we were restarted, or it lost us): join its run at this tick
                // in the safe state, so that it sees us answer again.
                let mut twin = twin_for(opts, a.run_id)?;
                twin.apply_safe_state();
                run = Some(Run::new(a.run_id, twin, a.sequence, false, opts.wait));
                leave_grid(&mut grid_timer)?;
                summary.joins += 1;
                tracing::warn!(run = a.run_id, sequence = a.sequence, "joined a running daemon in the safe state");
            }
            let Some(r) = run.as_mut() else {
                summary.foreign += 1;
                continue;
            };
            if a.run_id != r.run_id {
                summary.foreign += 1;
                continue;
            }
            if a.has(ActuationFlags::END_OF_RUN) {
                r.twin.apply_safe_state();
                summary.runs += 1;
                run = None;
                leave_grid(&mut grid_timer)?;
                continue;
            }
            if a.sequence < r.expected {
                summary.duplicates += 1;
                continue;
            }
            // Zero-order hold over missing actuations: the DAC kept the last command.
            while r.expected < a.sequence {
                r.twin.advance(r.last_command_v);
                r.expected += 1;
                summary.gaps += 1;
                summary.periods += 1;
            }
            let command = if a.command_v.is_finite() { a.command_v } else { 0.0 };
            r.twin.advance(command);
            r.expected += 1;
            r.last_command_v = command;
            r.last_actuation_ns = Some(monotonic_ns());
            r.next_release_ns = Some(a.release_time_ns + period_ns);
            if let Some(t) = grid_timer.as_mut()
                && r.clocked
                && !t.is_armed()
            {
                // The daemon's releases stay on one grid for the run (skip and catch-up move by
                // whole periods): anchor it at the next release.
                t.arm(a.release_time_ns + period_ns + CLOCK_WAKE_AFTER_RELEASE_NS, period_ns)?;
            }
            r.safe_state = false;
            summary.periods += 1;
            publish(sample_of(r, a.release_time_ns + period_ns))?;
            if r.lockstep {
                // At the daemon's priority its wake-up does not preempt us: hand it the CPU now,
                // so that its next actuation is already there when we look again (no blocking
                // wait per tick, as when the daemon preempts from above).
                std::thread::yield_now();
            }
        }
        if !received_any {
            if let Some(r) = run.as_mut()
                && !r.safe_state
                && !r.lockstep
                && r.last_actuation_ns.is_some_and(|t| monotonic_ns().saturating_sub(t) > timeout_ns)
            {
                // The daemon went silent mid-run: the DAC must not keep a stale command.
                r.twin.apply_safe_state();
                r.last_command_v = 0.0;
                r.safe_state = true;
                summary.safe_state_timeouts += 1;
                leave_grid(&mut grid_timer)?;
                tracing::warn!(
                    run = r.run_id,
                    timeout_ms = timeout_ns / 1_000_000,
                    "no actuation within the timeout: safe state (0 V) applied"
                );
            }
            // Clocked and actuation flowing: sleep to just after the next release (the grid timer).
            // The daemon (at or above our priority on our CPU, woken first) publishes the actuation
            // before we run; at its priority it hands the CPU over right after. Past it, the daemon
            // is late or re-phased after an overrun: look again every T/10.
            let grid = run.as_ref().filter(|r| r.clocked && !r.safe_state).and_then(|r| r.next_release_ns);
            match (&listener, grid) {
                (_, Some(release_ns)) => {
                    let now = monotonic_ns();
                    match grid_timer.as_ref() {
                        Some(t) if t.is_armed() && now < release_ns + CLOCK_WAKE_AFTER_RELEASE_NS => {
                            t.wait()?;
                        }
                        _ => galfenol_rt::clock::sleep_until_ns(now + period_ns / 10),
                    }
                }
                (Some(l), None) => match l.timed_wait(|_| {}, Duration::from_millis(5)) {
                    // A signal (SIGINT/SIGTERM) ends the wait; the loop condition sees `stop`.
                    Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                    Err(e) => return Err(port_error(&names.actuation_event(), e).into()),
                },
                // Bounded spin: busy while actuation flows, then poll gently. The spin yields, so any
                // other runnable thread on this CPU (the daemon's telemetry) runs at once.
                (None, None) if monotonic_ns().saturating_sub(last_activity_ns) < spin_budget_ns => std::thread::yield_now(),
                (None, None) => galfenol_rt::clock::sleep_until_ns(monotonic_ns() + 50_000),
            }
        } else {
            last_activity_ns = monotonic_ns();
        }
    }
    Ok(summary)
}
