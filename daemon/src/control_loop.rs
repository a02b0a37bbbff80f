//! The real-time loop: one run (scenario) of the control law against the I/O process.
//!
//! Per tick: wake on the absolute release (real-time) or on the expected sample (lockstep), take
//! the sample and check it is the one expected, step the controller, publish the actuation, hand a
//! fixed-size record to the telemetry queue. This module must never allocate (beyond iceoryx2's
//! one allocation per loan), block on a client, take a lock or do I/O other than its bus ports.

use crate::io::{Accept, DaemonIo, Take, WaitError};
use crate::io_watch::IoWatch;
use crate::record::{Record, RunCounters, RunEnd, TickFlags, TickRecord};
use crate::sample_check::{FaultDetector, Input, Recovery, SampleCheck, SampleLimits};
use crate::schedule::Schedule;
use galfenol_bus::ports::BusError;
use galfenol_bus::telemetry::{FaultCause, RejectReason, pack_events};
use galfenol_bus::{Actuation, ActuationFlags, SampleFlags, SensorSample};
use galfenol_control::{ControlLaw, StepOutput};
use galfenol_rt::clock::{monotonic_ns, sleep_until_ns};
use galfenol_settings::{OverrunPolicy, RecoveryPolicy, TimingMode};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Everything one run needs besides the law and the ports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopParams {
    pub run_id: u32,
    pub ticks: u64,
    pub period_ns: u64,
    pub mode: TimingMode,
    pub overrun_policy: OverrunPolicy,
    /// Real-time: delay from the handshake to the first release.
    pub start_delay_ns: u64,
    /// Fault (I/O lost) after this many ticks in a row without a sample.
    pub max_consecutive_misses: u32,
    /// Fault (bad samples) after this many rejected samples in a row.
    pub max_consecutive_bad_samples: u32,
    pub limits: SampleLimits,
    /// Fault as soon as the watcher sees the I/O process's PID exit.
    pub watch_io_pid: bool,
    pub on_recovery: RecoveryPolicy,
    /// Good samples in a row that end a fault's I/O problem.
    pub recovery_ticks: u32,
    /// Ticks over which the command limit ramps back up after a fault (0: none).
    pub resume_ramp_ticks: u64,
    /// How long to wait for the I/O process (handshake, and every sample in lockstep).
    pub sample_timeout_ns: u64,
    /// Real time: yield the CPU once after each actuation is sent, so that an I/O process at this
    /// thread's priority on its CPU answers before the loop sleeps (a no-op for any other layout).
    pub yield_to_io: bool,
}

/// Why a run could not go on.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Bus(#[from] BusError),
}

fn true_position(s: &SensorSample) -> f64 {
    if s.has(SampleFlags::HAS_TRUE_DISPLACEMENT) { s.true_displacement_m } else { f64::NAN }
}

/// Hand a record to the telemetry thread. Lockstep is lossless (waits for room, the loop is not
/// real-time there); real-time never waits and counts what was dropped.
#[inline]
fn hand_over(queue: &mut rtrb::Producer<Record>, record: Record, lossless: bool, stop: &AtomicBool, dropped: &mut u64) {
    let mut record = record;
    loop {
        match queue.push(record) {
            Ok(()) => return,
            Err(rtrb::PushError::Full(r)) if lossless && !stop.load(Ordering::Relaxed) => {
                record = r;
                std::thread::yield_now();
            }
            Err(_) => {
                *dropped += 1;
                return;
            }
        }
    }
}

/// What the loop shares with other threads: atomics only.
#[derive(Clone, Copy)]
pub struct LoopShared<'a> {
    /// Set by SIGINT/SIGTERM.
    pub stop: &'a AtomicBool,
    /// Bumped once per tick: the supervisor pings systemd's watchdog only while it moves.
    pub heartbeat: &'a AtomicU64,
    /// The I/O watcher's view of the I/O process.
    pub watch: &'a IoWatch,
    /// Operator "clear fault" requests received so far (bumped by the telemetry thread).
    pub clear_requests: &'a AtomicU64,
}

/// Run one scenario. Sends ARM (safe state), waits for sample 0, runs `params.ticks` ticks, then
/// sends END_OF_RUN with the safe state (0 V), whatever ended the run.
pub fn run(
    law: &mut ControlLaw,
    io: &DaemonIo,
    params: &LoopParams,
    queue: &mut rtrb::Producer<Record>,
    shared: &LoopShared<'_>,
) -> Result<(RunEnd, RunCounters), LoopError> {
    let stop = shared.stop;
    let mut c = RunCounters::default();
    let lossless = params.mode == TimingMode::Lockstep;
    let run_id = params.run_id;
    hand_over(
        queue,
        Record::RunStarted { run_id, ticks: params.ticks, period_ns: params.period_ns },
        lossless,
        stop,
        &mut c.records_dropped,
    );

    let lockstep_flag = if lossless { ActuationFlags::LOCKSTEP } else { 0 };
    io.send(Actuation::new(run_id, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | lockstep_flag), true)?;
    c.loans += 1;
    c.notifications += 1;
    let end = match io.wait_for(run_id, 0, Accept::Exactly, params.sample_timeout_ns, params.mode == TimingMode::Realtime, stop) {
        Err(WaitError::Bus(e)) => return Err(e.into()),
        Err(WaitError::Timeout { .. }) => RunEnd::IoTimeout,
        Err(WaitError::Stopped) => RunEnd::Interrupted,
        Ok((first, discarded)) => {
            c.discarded_samples += discarded;
            let start = monotonic_ns();
            let end = match params.mode {
                TimingMode::Realtime => realtime(law, io, params, first, queue, shared, &mut c)?,
                TimingMode::Lockstep => lockstep(law, io, params, first, queue, shared, &mut c)?,
            };
            c.elapsed_ns = monotonic_ns() - start;
            end
        }
    };
    io.send(Actuation::new(run_id, c.ticks, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE), true)?;
    c.loans += 1;
    c.notifications += 1;
    // A run that ended mid-ramp leaves the full range for whatever uses the law next.
    law.set_command_ceiling_v(law.params().command_limit_v);
    hand_over(queue, Record::RunEnded { run_id, end, counters: c }, lossless, stop, &mut c.records_dropped);
    Ok((end, c))
}

/// Step the law at release `slot` (the release index: the tick count plus the releases skipped
/// so far, so that the reference follows the stage's time) and send the command as actuation
/// `slot`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn step_and_send(
    law: &mut ControlLaw,
    io: &DaemonIo,
    run_id: u32,
    slot: u64,
    release_ns: u64,
    measured_m: f64,
    stale: bool,
    notify: bool,
    c: &mut RunCounters,
) -> Result<(StepOutput, u64), BusError> {
    let out = law.step(slot, measured_m);
    let mut flags = if stale { ActuationFlags::STALE_INPUT } else { 0 };
    if out.clamped {
        flags |= ActuationFlags::CLAMPED;
        c.clamped += 1;
    }
    io.send(Actuation::new(run_id, slot, release_ns, out.command_v, flags), notify)?;
    c.loans += 1;
    c.notifications += u64::from(notify);
    Ok((out, monotonic_ns()))
}

/// In fault: the safe state goes out, the controller does not run. Always notified: an I/O
/// process coming back may wait by event whatever the last one did.
#[inline]
fn send_safe_state(
    law: &ControlLaw,
    io: &DaemonIo,
    run_id: u32,
    slot: u64,
    release_ns: u64,
    c: &mut RunCounters,
) -> Result<(StepOutput, u64), BusError> {
    io.send(Actuation::new(run_id, slot, release_ns, 0.0, ActuationFlags::SAFE_STATE), true)?;
    c.loans += 1;
    c.notifications += 1;
    let reference_m = law.reference_at_tick_m(slot);
    Ok((StepOutput { reference_m, command_v: 0.0, ..StepOutput::default() }, monotonic_ns()))
}

/// When a tick happened, CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy)]
struct Stamps {
    release_ns: u64,
    wake_ns: u64,
    sample_ns: u64,
    sent_ns: u64,
}

#[inline]
fn tick_record(k: u64, at: Stamps, out: &StepOutput, measured_m: f64, true_m: f64, flags: u32) -> TickRecord {
    TickRecord {
        sequence: k,
        release_ns: at.release_ns,
        wake_ns: at.wake_ns,
        sample_ns: at.sample_ns,
        sent_ns: at.sent_ns,
        skipped: 0,
        io_round_trip_ns: 0,
        flags: flags | if out.clamped { TickFlags::CLAMPED } else { 0 } | if true_m.is_nan() { 0 } else { TickFlags::HAS_TRUE },
        events: 0,
        duplicates: 0,
        reference_m: out.reference_m,
        measured_m,
        true_m,
        command_v: out.command_v,
        disturbance_estimate_n: out.disturbance_estimate_n,
        hysteresis_state_a: out.hysteresis_state_a,
        current_estimate_a: out.current_estimate_a,
    }
}

/// Where the real-time loop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// The controller runs.
    Normal,
    /// Resuming after a fault: the command limit ramps up; `since` is the first resumed tick.
    Ramp { since: u64 },
    /// Safe state every tick. `clears` is the operator clear count when it began.
    Fault { cause: FaultCause, clears: u64 },
}

/// Classify what `take` found for tick `k` and count it.
#[inline]
fn classify(take: &Take, check: &mut SampleCheck, k: u64, c: &mut RunCounters) -> (Input, Option<SensorSample>) {
    c.discarded_samples += take.discarded();
    c.duplicate_samples += take.duplicates;
    match take.candidate {
        None => {
            c.stale_samples += 1;
            (Input::Missing, None)
        }
        Some(s) => match check.check(&s, k) {
            Ok(()) => (Input::Good, Some(s)),
            Err(reason) => {
                c.rejected[reason as usize - 1] += 1;
                (Input::Rejected(reason), Some(s))
            }
        },
    }
}

fn realtime(
    law: &mut ControlLaw,
    io: &DaemonIo,
    p: &LoopParams,
    first: SensorSample,
    queue: &mut rtrb::Producer<Record>,
    shared: &LoopShared<'_>,
    c: &mut RunCounters,
) -> Result<RunEnd, LoopError> {
    let stop = shared.stop;
    let mut schedule = Schedule::new(monotonic_ns() + p.start_delay_ns, p.period_ns, p.overrun_policy);
    let mut check = SampleCheck::new(p.limits);
    let mut detector = FaultDetector::new(p.max_consecutive_misses, p.max_consecutive_bad_samples);
    let mut recovery = Recovery::new(p.recovery_ticks);
    let mut phase = Phase::Normal;
    // Sample 0 (the ARM answer) passes the same checks; a bad one leaves 0 m held.
    let mut held_m = 0.0;
    let mut pending_first = Some(first);
    let mut io_pid = 0u32;
    // Whether the I/O process runs on its own clock (no event per tick), as its last sample says.
    let mut io_clocked = first.has(SampleFlags::CLOCKED);
    let mut previous_sent_ns = 0u64;
    c.first_release_ns = schedule.release_ns();
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let release_ns = schedule.release_ns();
        // Samples and actuations are numbered by release (a skipped release is a gap to the
        // I/O process, whose sample clock kept running).
        let slot = schedule.release_index();
        c.last_release_ns = release_ns;
        sleep_until_ns(release_ns);
        let wake_ns = monotonic_ns();
        let take = match pending_first.take() {
            Some(s) => Take { candidate: Some(s), ..Take::default() },
            None => io.take(p.run_id, slot, |q| check.is_duplicate(q))?,
        };
        let (input, sample) = classify(&take, &mut check, slot, c);
        if let Some(s) = sample {
            io_pid = s.io_pid;
            io_clocked = s.has(SampleFlags::CLOCKED);
            shared.watch.hear_from(io_pid);
        }
        let io_exited = p.watch_io_pid && shared.watch.exited(io_pid);
        let sample_ns = monotonic_ns();
        let good = sample.filter(|_| input == Input::Good);
        if let Some(s) = good {
            held_m = s.displacement_m;
        }
        let true_m = good.map_or(f64::NAN, |s| true_position(&s));
        let mut flags = match input {
            Input::Good => 0,
            Input::Missing => TickFlags::STALE_SAMPLE,
            Input::Rejected(_) => TickFlags::REJECTED_SAMPLE,
        };
        flags |= if take.duplicates > 0 { TickFlags::DUPLICATE_SAMPLE } else { 0 };
        let reject = match input {
            Input::Rejected(r) => Some(r),
            _ => None,
        };

        // Fault transitions.
        if let Phase::Normal | Phase::Ramp { .. } = phase {
            let cause = if io_exited { Some(FaultCause::IoLost) } else { detector.observe(input) };
            if let Some(cause) = cause {
                phase = Phase::Fault { cause, clears: shared.clear_requests.load(Ordering::Acquire) };
                c.note_fault(cause, k);
                recovery.reset();
                // A returning I/O process starts its own clock and sequence history.
                check.restart();
            }
        } else if let Phase::Fault { clears, .. } = phase {
            let healthy = recovery.observe(input) && !io_exited;
            let cleared = p.on_recovery == RecoveryPolicy::Resume || shared.clear_requests.load(Ordering::Acquire) > clears;
            if healthy && cleared {
                // Bumpless: observers and DOB start afresh, the limit ramps up from 0 V.
                law.reset();
                detector.reset();
                c.recoveries += 1;
                phase = if p.resume_ramp_ticks > 0 { Phase::Ramp { since: k } } else { Phase::Normal };
            }
        }

        let (out, sent_ns, fault) = match phase {
            Phase::Fault { cause, .. } => {
                c.fault_ticks += 1;
                flags |= TickFlags::FAULT;
                let (out, sent) = send_safe_state(law, io, p.run_id, slot, release_ns, c)?;
                (out, sent, Some(cause))
            }
            Phase::Ramp { .. } | Phase::Normal => {
                if let Phase::Ramp { since } = phase {
                    let done = k - since + 1;
                    let limit = law.params().command_limit_v;
                    if done >= p.resume_ramp_ticks {
                        law.set_command_ceiling_v(limit);
                        phase = Phase::Normal;
                    } else {
                        law.set_command_ceiling_v(limit * done as f64 / p.resume_ramp_ticks as f64);
                        flags |= TickFlags::RAMP;
                    }
                }
                let (out, sent) = step_and_send(law, io, p.run_id, slot, release_ns, held_m, input != Input::Good, !io_clocked, c)?;
                (out, sent, None)
            }
        };
        if p.yield_to_io {
            // The hand-over: a clocked I/O process at our priority was woken by the same release
            // and runs now, before this thread sleeps. On a VM the sleep's timer write is where
            // the host tends to take the vCPU away, which would leave the sample for the next
            // release unanswered (README "Benchmarks").
            std::thread::yield_now();
        }
        let advance = schedule.advance(sent_ns);
        let late = wake_ns.saturating_sub(release_ns) > p.period_ns / 2;
        c.ticks += 1;
        shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        if advance.overran {
            c.overruns += 1;
            flags |= TickFlags::OVERRUN;
        } else if late {
            c.late += 1;
            flags |= TickFlags::LATE;
        } else {
            c.on_time += 1;
        }
        // Releases skipped after the last tick are outside the run.
        if k + 1 < p.ticks {
            c.skipped += advance.skipped;
        }
        let mut rec = tick_record(k, Stamps { release_ns, wake_ns, sample_ns, sent_ns }, &out, held_m, true_m, flags);
        rec.skipped = advance.skipped;
        rec.events = pack_events(reject, fault);
        rec.duplicates = take.duplicates;
        if let Some(s) = good
            && previous_sent_ns > 0
        {
            rec.io_round_trip_ns = s.io_published_ns.saturating_sub(previous_sent_ns);
        }
        previous_sent_ns = sent_ns;
        hand_over(queue, Record::Tick(rec), false, stop, &mut c.records_dropped);
    }
    Ok(RunEnd::Completed)
}

fn lockstep(
    law: &mut ControlLaw,
    io: &DaemonIo,
    p: &LoopParams,
    first: SensorSample,
    queue: &mut rtrb::Producer<Record>,
    shared: &LoopShared<'_>,
    c: &mut RunCounters,
) -> Result<RunEnd, LoopError> {
    let stop = shared.stop;
    let mut check = SampleCheck::new(p.limits);
    let mut detector = FaultDetector::new(p.max_consecutive_misses, p.max_consecutive_bad_samples);
    let mut next = Some(first);
    let mut held_m = 0.0;
    let mut previous_sent_ns = 0u64;
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let wake_ns = monotonic_ns();
        let sample = match next.take() {
            Some(s) => s,
            None => match io.wait_for(p.run_id, k, Accept::OrAhead, p.sample_timeout_ns, false, stop) {
                Ok((s, discarded)) => {
                    c.discarded_samples += discarded;
                    s
                }
                Err(WaitError::Timeout { .. }) => return Ok(RunEnd::IoTimeout),
                Err(WaitError::Stopped) => return Ok(RunEnd::Interrupted),
                Err(WaitError::Bus(e)) => return Err(e.into()),
            },
        };
        let (input, reject): (Input, Option<RejectReason>) = match check.check(&sample, k) {
            Ok(()) => {
                held_m = sample.displacement_m;
                (Input::Good, None)
            }
            Err(r) => {
                c.rejected[r as usize - 1] += 1;
                (Input::Rejected(r), Some(r))
            }
        };
        if let Some(cause) = detector.observe(input) {
            c.note_fault(cause, k);
            return Ok(RunEnd::Faulted);
        }
        let sample_ns = monotonic_ns();
        let release_ns = k * p.period_ns;
        // Simulated time has no release grid to be clocked by: always wake the I/O process.
        let (out, sent_ns) = step_and_send(law, io, p.run_id, k, release_ns, held_m, input != Input::Good, true, c)?;
        c.ticks += 1;
        c.on_time += 1;
        shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        let true_m = if input == Input::Good { true_position(&sample) } else { f64::NAN };
        let flags = if reject.is_some() { TickFlags::REJECTED_SAMPLE } else { 0 };
        let mut rec = tick_record(k, Stamps { release_ns, wake_ns, sample_ns, sent_ns }, &out, held_m, true_m, flags);
        rec.events = pack_events(reject, None);
        if previous_sent_ns > 0 {
            rec.io_round_trip_ns = sample.io_published_ns.saturating_sub(previous_sent_ns);
        }
        previous_sent_ns = sent_ns;
        hand_over(queue, Record::Tick(rec), true, stop, &mut c.records_dropped);
    }
    Ok(RunEnd::Completed)
}
