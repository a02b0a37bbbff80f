//! The daemon's side of the bus, for io-check: opens the controller's ports exactly as galfenold
//! does (both through `galfenol_bus::ports::ControllerPorts`), runs the scripted session of
//! [`crate::check::plan`] on an absolute release grid and records every actuation it sends and
//! every sample it receives.
//!
//! It never judges what it records (that is [`crate::check::evaluate`]), and never trusts another
//! process's bytes: a sample is copied out of the subscriber as plain data and only compared,
//! never used as an index, a length or a duration. Unlike the daemon it notifies the actuation
//! event after every actuation: it cannot know whether the process under test is clocked.

use crate::check::plan::{self, Action, Plan, RunIds};
use crate::check::session::{Purpose, Received, Sent, Session, Stage};
use galfenol_bus::ports::{BusError, ControllerPorts, Ipc, node, transfer_error};
use galfenol_bus::{Actuation, ActuationFlags, MAX_PREDICTED, PROTOCOL_VERSION, SensorSample, ServiceNames};
use galfenol_rt::clock::monotonic_ns;
use iceoryx2::port::listener::Listener;
use std::sync::atomic::{AtomicBool, Ordering};

/// What to run against which instance.
#[derive(Debug, Clone)]
pub struct DriverOptions {
    pub names: ServiceNames,
    pub plan: Plan,
    /// The process is hardware: its LOCKSTEP ARM must go unanswered.
    pub hardware: bool,
    /// SCHED_FIFO priority of io-check's thread (0: the normal scheduler).
    pub priority: u8,
    pub run_ids: RunIds,
}

/// Why a session could not be run at all (a process that does not answer is not an error: the
/// session records it and the evaluation fails its rows).
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// The bus could not be set up or used (another daemon holds the instance, shared memory).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// SIGINT/SIGTERM arrived: the current run was ended (END_OF_RUN sent) and the session dropped.
    #[error("stopped by a signal; the current run was ended with END_OF_RUN")]
    Stopped,
    /// The session's thread could not be started.
    #[error("cannot start the session's thread: {0}")]
    Thread(String),
    /// The session's thread panicked (a bug in io-check).
    #[error("the session's thread panicked (a bug in io-check)")]
    Panicked,
}

/// Samples recorded at most (a session normally has about 7 000): a process that floods the
/// bus cannot exhaust memory; the rest are only counted.
const MAX_RECORDED_SAMPLES: usize = 500_000;

/// Run the session on a thread of its own (its scheduling changes never reach the caller's).
pub fn run_session(opts: &DriverOptions, stop: &AtomicBool) -> Result<Session, DriverError> {
    std::thread::scope(|scope| {
        let handle = std::thread::Builder::new()
            .name("io-check".into())
            .spawn_scoped(scope, || drive(opts, stop))
            .map_err(|e| DriverError::Thread(e.to_string()))?;
        handle.join().map_err(|_| DriverError::Panicked)?
    })
}

/// The ports, created on the session's thread (iceoryx2 ports are not Send).
struct Ports {
    names: ServiceNames,
    bus: ControllerPorts,
    listener: Listener<Ipc>,
}

impl Ports {
    fn open(names: &ServiceNames) -> Result<(iceoryx2::prelude::Node<Ipc>, Self), BusError> {
        let node = node("galfenol-io-check")?;
        let (bus, listener) = ControllerPorts::open_listening(&node, names, "daemon (galfenold or galfenol io-check)")?;
        Ok((node, Self { names: names.clone(), bus, listener }))
    }
}

/// The session being recorded, with its ports.
struct Recorder<'a> {
    ports: Ports,
    session: Session,
    stage: Stage,
    /// The run an END_OF_RUN must close if the session is stopped.
    open_run: Option<(u32, u64)>,
    stop: &'a AtomicBool,
}

impl Recorder<'_> {
    /// Publish `a` stamped with its publish time, notify, and record it.
    fn send(&mut self, purpose: Purpose, mut a: Actuation) -> Result<u64, BusError> {
        let names = &self.ports.names;
        let loan = self.ports.bus.publisher.loan_uninit().map_err(|e| transfer_error(&names.actuation(), "loan a sample", e))?;
        a.published_ns = monotonic_ns();
        loan.write_payload(a).send().map_err(|e| transfer_error(&names.actuation(), "send", e))?;
        self.ports.bus.notifier.notify().map_err(|e| transfer_error(&names.actuation_event(), "notify", e))?;
        self.session.sent.push(Sent { stage: self.stage, purpose, actuation: a });
        Ok(a.published_ns)
    }

    /// Take every queued sample, stamping each with its receive time; returns whether one
    /// satisfied `wanted` (recorded or not).
    fn drain(&mut self, wanted: &impl Fn(&SensorSample) -> bool) -> Result<bool, BusError> {
        let mut found = false;
        while let Some(sample) =
            self.ports.bus.subscriber.receive().map_err(|e| transfer_error(&self.ports.names.sensor(), "receive", e))?
        {
            let received_ns = monotonic_ns();
            let s: SensorSample = *sample;
            drop(sample);
            found |= wanted(&s);
            if self.session.received.len() < MAX_RECORDED_SAMPLES {
                self.session.received.push(Received { stage: self.stage, received_ns, sample: s });
            } else {
                self.session.unrecorded_samples += 1;
            }
        }
        Ok(found)
    }

    /// Receive until `deadline_ns` (sleeping on the sample event, so that receive times are
    /// close to the publish), or until a sample received meanwhile satisfies `wanted`. Returns
    /// whether one did. Ends the open run and fails with `Stopped` on a signal.
    fn pump_until(&mut self, deadline_ns: u64, wanted: impl Fn(&SensorSample) -> bool) -> Result<bool, DriverError> {
        loop {
            if self.drain(&wanted)? {
                return Ok(true);
            }
            if self.stop.load(Ordering::Relaxed) {
                if let Some((run_id, sequence)) = self.open_run.take() {
                    self.end_run(run_id, sequence)?;
                }
                return Err(DriverError::Stopped);
            }
            let now = monotonic_ns();
            if now >= deadline_ns {
                return Ok(false);
            }
            // At most 50 ms per wait, so that a signal is seen soon.
            self.wait_for_event((deadline_ns - now).min(50_000_000))?;
        }
    }

    /// Sleep until the sample event fires or `timeout_ns` passes, then consume the event.
    fn wait_for_event(&self, timeout_ns: u64) -> Result<(), BusError> {
        galfenol_bus::ports::wait_event(&self.ports.listener, &self.ports.names.sensor_event(), timeout_ns)
    }

    /// Receive until `deadline_ns`.
    fn pump(&mut self, deadline_ns: u64) -> Result<(), DriverError> {
        self.pump_until(deadline_ns, |_| false).map(|_| ())
    }

    /// Wait at most `timeout_ns` for sample (`run_id`, `sequence`) of this protocol version.
    fn wait_for(&mut self, run_id: u32, sequence: u64, timeout_ns: u64) -> Result<bool, DriverError> {
        let deadline_ns = monotonic_ns().saturating_add(timeout_ns);
        self.pump_until(deadline_ns, |s| s.protocol_version == PROTOCOL_VERSION && s.run_id == run_id && s.sequence == sequence)
    }

    /// ARM `run_id` (with `extra_flags`) and wait for sample 0.
    fn arm(&mut self, purpose: Purpose, run_id: u32, extra_flags: u32, timeout_ns: u64) -> Result<bool, DriverError> {
        self.send(purpose, Actuation::new(run_id, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | extra_flags))?;
        self.open_run = Some((run_id, 0));
        self.wait_for(run_id, 0, timeout_ns)
    }

    /// END_OF_RUN | SAFE_STATE of `run_id` at `sequence` (release 0, as the daemon sends it).
    fn end_run(&mut self, run_id: u32, sequence: u64) -> Result<u64, BusError> {
        self.open_run = None;
        self.send(Purpose::EndOfRun, Actuation::new(run_id, sequence, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE))
    }

    /// END_OF_RUN, then watch [`plan::END_WATCH_PERIODS`] periods.
    fn end_and_watch(&mut self, run_id: u32, sequence: u64) -> Result<(), DriverError> {
        let period_ns = self.session.plan.period_ns;
        let end_ns = self.end_run(run_id, sequence)?;
        self.pump(end_ns + plan::END_WATCH_PERIODS * period_ns)
    }
}

fn drive(opts: &DriverOptions, stop: &AtomicBool) -> Result<Session, DriverError> {
    let mut session = Session::new(opts.plan.clone(), opts.hardware, opts.run_ids);
    session.scheduling = set_up_scheduling(opts.priority);
    let (_node, ports) = Ports::open(&opts.names)?;
    let mut r = Recorder { ports, session, stage: Stage::Main, open_run: None, stop };

    let ids = opts.run_ids;
    if !r.arm(Purpose::Arm, ids.main, 0, plan::ARM_TIMEOUT_NS)? {
        r.end_run(ids.main, 0)?;
        r.session.aborted = Some(format!(
            "no sample 0 of run {} within {} s: is an I/O process (galfenol-plant-sim or a hardware I/O process) running on instance \"{}\"?",
            ids.main,
            plan::ARM_TIMEOUT_NS / 1_000_000_000,
            opts.names.instance()
        ));
        return Ok(r.session);
    }
    main_run(&mut r, ids.main)?;

    r.stage = Stage::Join;
    join_run(&mut r, ids.join)?;

    r.stage = Stage::Rearm;
    r.arm(Purpose::Arm, ids.rearm, 0, plan::ARM_TIMEOUT_NS)?;
    r.end_and_watch(ids.rearm, 0)?;

    r.stage = Stage::Lockstep;
    if opts.hardware {
        r.send(
            Purpose::LockstepArm,
            Actuation::new(ids.lockstep, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | ActuationFlags::LOCKSTEP),
        )?;
        r.open_run = Some((ids.lockstep, 0));
        r.pump(monotonic_ns() + plan::REFUSAL_WINDOW_NS)?;
        r.end_and_watch(ids.lockstep, 0)?;
        r.stage = Stage::AfterLockstep;
        r.arm(Purpose::Arm, ids.after_lockstep, 0, plan::ARM_TIMEOUT_NS)?;
        r.end_and_watch(ids.after_lockstep, 0)?;
    } else {
        let ticks = lockstep_run(&mut r, ids.lockstep)?;
        r.end_and_watch(ids.lockstep, ticks)?;
    }
    Ok(r.session)
}

/// SCHED_FIFO at `priority` if asked (a refusal is noted, not an error), and a 1 µs timer slack
/// so that sleeps on the normal scheduler end close to their deadline.
fn set_up_scheduling(priority: u8) -> String {
    let slack = galfenol_rt::setup::set_timer_slack_ns(1_000).err().map(|e| format!("; {e}")).unwrap_or_default();
    let policy = match priority {
        0 => "normal scheduler".to_owned(),
        p => galfenol_rt::setup::set_fifo(p).unwrap_or_else(|e| format!("normal scheduler (DEGRADED: {e})")),
    };
    format!("{policy}{slack}")
}

/// The main run: paced ticks with the test events, the silence, END_OF_RUN, the watch.
fn main_run(r: &mut Recorder<'_>, run_id: u32) -> Result<(), DriverError> {
    let plan = r.session.plan.clone();
    let period_ns = plan.period_ns;
    let anchor_ns = monotonic_ns() + plan::START_DELAY_NS;
    r.session.main_anchor_ns = Some(anchor_ns);
    let foreign_run_id = r.session.run_ids.foreign();
    let mut last_sent_ns = anchor_ns;
    for k in 0..plan.main_ticks {
        let release_ns = anchor_ns + k * period_ns;
        r.pump(release_ns)?;
        if monotonic_ns() >= release_ns + period_ns {
            // Woke after the next release: leave this tick out (the process holds the last
            // command, a gap); the grid itself never moves.
            r.session.stalled_ticks.push(k);
            continue;
        }
        let command = |v: f64| Actuation::new(run_id, k, release_ns, v, 0);
        let (purpose, a) = match plan.action(k) {
            Action::Skip => continue,
            Action::NonFinite(v) => (Purpose::NonFinite, command(v)),
            Action::BeyondCeiling(v) => (Purpose::BeyondCeiling, command(v)),
            Action::CommandWithPredictions(n) => {
                let mut a = command(plan::command_v(k));
                a.predicted_count = n.min(MAX_PREDICTED as u32);
                for (age, p) in (1..).zip(a.predicted_v.iter_mut().take(a.predicted_count as usize)) {
                    *p = plan::predicted_v(age);
                }
                (Purpose::Predicting, a)
            }
            _ => (Purpose::Command, command(plan::command_v(k))),
        };
        last_sent_ns = r.send(purpose, a)?;
        r.open_run = Some((run_id, k + 1));
        match plan.action(k) {
            Action::CommandThenDuplicate if k > 0 => {
                let release = release_ns - period_ns;
                r.send(Purpose::Duplicate, Actuation::new(run_id, k - 1, release, plan::DUPLICATE_MARKER_V, 0))?;
            }
            Action::CommandThenForeignRun => {
                let a = Actuation::new(foreign_run_id, k + 1, release_ns + period_ns, plan::FOREIGN_RUN_MARKER_V, 0);
                r.send(Purpose::ForeignRun, a)?;
            }
            Action::CommandThenForeignVersion => {
                let mut a = Actuation::new(run_id, k + 1, release_ns + period_ns, plan::FOREIGN_VERSION_MARKER_V, 0);
                a.protocol_version = plan::FOREIGN_PROTOCOL_VERSION;
                r.send(Purpose::ForeignVersion, a)?;
            }
            _ => {}
        }
    }
    // The silence: the process must apply its safe state on its own, and keep sampling.
    r.pump(last_sent_ns + plan.silence_ns)?;
    r.end_and_watch(run_id, plan.main_ticks)
}

/// Safe-state actuations of a run the process was never armed for, as a daemon in fault sends
/// them every tick: it must join and answer from the next sequence on.
fn join_run(r: &mut Recorder<'_>, run_id: u32) -> Result<(), DriverError> {
    let period_ns = r.session.plan.period_ns;
    let first = plan::JOIN_FIRST_SEQUENCE;
    // t_first one start delay from now, on a grid of its own.
    let anchor_ns = (monotonic_ns() + plan::START_DELAY_NS).saturating_sub(first * period_ns);
    for k in first..first + plan::JOIN_TICKS {
        let release_ns = anchor_ns + k * period_ns;
        r.pump(release_ns)?;
        if monotonic_ns() >= release_ns + period_ns {
            continue;
        }
        r.send(Purpose::Join, Actuation::new(run_id, k, release_ns, 0.0, ActuationFlags::SAFE_STATE))?;
        r.open_run = Some((run_id, k + 1));
    }
    r.pump(anchor_ns + (first + plan::JOIN_TICKS) * period_ns)?;
    r.end_and_watch(run_id, first + plan::JOIN_TICKS)
}

/// The LOCKSTEP run: ARM, then each actuation k answered by sample k+1, as fast as it goes.
/// Returns the sequence its END_OF_RUN carries.
fn lockstep_run(r: &mut Recorder<'_>, run_id: u32) -> Result<u64, DriverError> {
    let period_ns = r.session.plan.period_ns;
    if !r.arm(Purpose::LockstepArm, run_id, ActuationFlags::LOCKSTEP, plan::ARM_TIMEOUT_NS)? {
        return Ok(0);
    }
    for k in 0..plan::LOCKSTEP_TICKS {
        r.send(Purpose::Lockstep, Actuation::new(run_id, k, k * period_ns, plan::command_v(k), 0))?;
        r.open_run = Some((run_id, k + 1));
        if !r.wait_for(run_id, k + 1, plan::LOCKSTEP_ANSWER_TIMEOUT_NS)? {
            return Ok(k + 1);
        }
    }
    Ok(plan::LOCKSTEP_TICKS)
}
