//! The real-time loop: one run (scenario) of the control law against the I/O process.
//!
//! Per tick: wake on the absolute release (real-time) or on the expected sample (lockstep), take
//! the sample and check it is the one expected, step the controller, publish the actuation, hand a
//! fixed-size record to the telemetry queue. This module must never allocate (beyond iceoryx2's
//! one allocation per loan), block on a client, take a lock or do I/O other than its bus ports.

use crate::io::{DaemonIo, WaitError};
use crate::record::{Record, RunCounters, RunEnd, TickFlags, TickRecord};
use crate::schedule::Schedule;
use galfenol_bus::ports::BusError;
use galfenol_bus::{Actuation, ActuationFlags, SampleFlags, SensorSample};
use galfenol_control::ControlLaw;
use galfenol_rt::clock::{monotonic_ns, sleep_until_ns};
use galfenol_settings::{OverrunPolicy, TimingMode};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Everything one run needs besides the law and the ports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopParams {
    pub run_id: u32,
    pub ticks: u64,
    pub period_ns: u64,
    pub mode: TimingMode,
    pub overrun_policy: OverrunPolicy,
    /// Real-time: delay from the handshake to the first release.
    pub start_delay_ns: u64,
    /// Abort after this many ticks in a row without a fresh sample.
    pub max_consecutive_misses: u32,
    /// How long to wait for the I/O process (handshake, and every sample in lockstep).
    pub sample_timeout_ns: u64,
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

/// Run one scenario. Sends ARM (safe state), waits for sample 0, runs `params.ticks` ticks, then
/// sends END_OF_RUN with the safe state (0 V), whatever ended the run.
/// `heartbeat` is bumped once per tick: the supervisor pings systemd's watchdog only while it moves.
pub fn run(
    law: &mut ControlLaw,
    io: &DaemonIo,
    params: &LoopParams,
    queue: &mut rtrb::Producer<Record>,
    stop: &AtomicBool,
    heartbeat: &AtomicU64,
) -> Result<(RunEnd, RunCounters), LoopError> {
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
    io.send(Actuation::new(run_id, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | lockstep_flag))?;
    c.loans += 1;
    let end = match io.wait_for(run_id, 0, params.sample_timeout_ns, params.mode == TimingMode::Realtime, stop) {
        Err(WaitError::Bus(e)) => return Err(e.into()),
        Err(WaitError::Timeout { .. }) => RunEnd::IoTimeout,
        Err(WaitError::Stopped) => RunEnd::Interrupted,
        Ok((first, discarded)) => {
            c.discarded_samples += discarded;
            let start = monotonic_ns();
            let end = match params.mode {
                TimingMode::Realtime => realtime(law, io, params, first, queue, Flags { stop, heartbeat }, &mut c)?,
                TimingMode::Lockstep => lockstep(law, io, params, first, queue, Flags { stop, heartbeat }, &mut c)?,
            };
            c.elapsed_ns = monotonic_ns() - start;
            end
        }
    };
    io.send(Actuation::new(run_id, c.ticks, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE))?;
    c.loans += 1;
    hand_over(queue, Record::RunEnded { run_id, end, counters: c }, lossless, stop, &mut c.records_dropped);
    Ok((end, c))
}

#[allow(clippy::too_many_arguments)]
#[inline]
fn step_and_send(
    law: &mut ControlLaw,
    io: &DaemonIo,
    run_id: u32,
    k: u64,
    release_ns: u64,
    measured_m: f64,
    stale: bool,
    c: &mut RunCounters,
) -> Result<(galfenol_control::StepOutput, u64), BusError> {
    let out = law.step(k, measured_m);
    let mut flags = if stale { ActuationFlags::STALE_INPUT } else { 0 };
    if out.clamped {
        flags |= ActuationFlags::CLAMPED;
        c.clamped += 1;
    }
    io.send(Actuation::new(run_id, k, release_ns, out.command_v, flags))?;
    c.loans += 1;
    Ok((out, monotonic_ns()))
}

/// The loop's two shared atomics: the stop request it reads, the heartbeat it bumps.
#[derive(Clone, Copy)]
struct Flags<'a> {
    stop: &'a AtomicBool,
    heartbeat: &'a AtomicU64,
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
fn tick_record(k: u64, at: Stamps, out: &galfenol_control::StepOutput, measured_m: f64, true_m: f64, flags: u32) -> TickRecord {
    TickRecord {
        sequence: k,
        release_ns: at.release_ns,
        wake_ns: at.wake_ns,
        sample_ns: at.sample_ns,
        sent_ns: at.sent_ns,
        skipped: 0,
        io_round_trip_ns: 0,
        flags: flags | if out.clamped { TickFlags::CLAMPED } else { 0 } | if true_m.is_nan() { 0 } else { TickFlags::HAS_TRUE },
        reference_m: out.reference_m,
        measured_m,
        true_m,
        command_v: out.command_v,
        disturbance_estimate_n: out.disturbance_estimate_n,
        hysteresis_state_a: out.hysteresis_state_a,
        current_estimate_a: out.current_estimate_a,
    }
}

fn realtime(
    law: &mut ControlLaw,
    io: &DaemonIo,
    p: &LoopParams,
    first: SensorSample,
    queue: &mut rtrb::Producer<Record>,
    Flags { stop, heartbeat }: Flags<'_>,
    c: &mut RunCounters,
) -> Result<RunEnd, LoopError> {
    let mut schedule = Schedule::new(monotonic_ns() + p.start_delay_ns, p.period_ns, p.overrun_policy);
    let mut last = first;
    let mut have_first = true;
    let mut misses = 0u32;
    let mut previous_sent_ns = 0u64;
    c.first_release_ns = schedule.release_ns();
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let release_ns = schedule.release_ns();
        c.last_release_ns = release_ns;
        sleep_until_ns(release_ns);
        let wake_ns = monotonic_ns();
        let (sample, stale) = if have_first {
            have_first = false;
            (first, false)
        } else {
            let take = io.take(p.run_id, k)?;
            c.discarded_samples += take.discarded;
            match take.fresh {
                Some(s) => (s, false),
                None => {
                    if let Some(newer) = take.newest_other.filter(|o| o.sequence > last.sequence) {
                        last = newer;
                    }
                    (last, true)
                }
            }
        };
        if stale {
            c.stale_samples += 1;
            misses += 1;
            if misses >= p.max_consecutive_misses {
                return Ok(RunEnd::LostSamples);
            }
        } else {
            misses = 0;
            last = sample;
        }
        let sample_ns = monotonic_ns();
        let true_m = if stale { f64::NAN } else { true_position(&sample) };
        let (out, sent_ns) = step_and_send(law, io, p.run_id, k, release_ns, sample.displacement_m, stale, c)?;
        let advance = schedule.advance(sent_ns);
        let late = wake_ns.saturating_sub(release_ns) > p.period_ns / 2;
        let mut flags = if stale { TickFlags::STALE_SAMPLE } else { 0 };
        c.ticks += 1;
        heartbeat.fetch_add(1, Ordering::Relaxed);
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
        let mut rec = tick_record(k, Stamps { release_ns, wake_ns, sample_ns, sent_ns }, &out, sample.displacement_m, true_m, flags);
        rec.skipped = advance.skipped;
        if !stale && previous_sent_ns > 0 {
            rec.io_round_trip_ns = sample.io_published_ns.saturating_sub(previous_sent_ns);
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
    Flags { stop, heartbeat }: Flags<'_>,
    c: &mut RunCounters,
) -> Result<RunEnd, LoopError> {
    let mut next = Some(first);
    let mut previous_sent_ns = 0u64;
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let wake_ns = monotonic_ns();
        let sample = match next.take() {
            Some(s) => s,
            None => match io.wait_for(p.run_id, k, p.sample_timeout_ns, false, stop) {
                Ok((s, discarded)) => {
                    c.discarded_samples += discarded;
                    s
                }
                Err(WaitError::Timeout { .. }) => return Ok(RunEnd::IoTimeout),
                Err(WaitError::Stopped) => return Ok(RunEnd::Interrupted),
                Err(WaitError::Bus(e)) => return Err(e.into()),
            },
        };
        let sample_ns = monotonic_ns();
        let release_ns = k * p.period_ns;
        let (out, sent_ns) = step_and_send(law, io, p.run_id, k, release_ns, sample.displacement_m, false, c)?;
        c.ticks += 1;
        c.on_time += 1;
        heartbeat.fetch_add(1, Ordering::Relaxed);
        let mut rec =
            tick_record(k, Stamps { release_ns, wake_ns, sample_ns, sent_ns }, &out, sample.displacement_m, true_position(&sample), 0);
        if previous_sent_ns > 0 {
            rec.io_round_trip_ns = sample.io_published_ns.saturating_sub(previous_sent_ns);
        }
        previous_sent_ns = sent_ns;
        hand_over(queue, Record::Tick(rec), true, stop, &mut c.records_dropped);
    }
    Ok(RunEnd::Completed)
}
