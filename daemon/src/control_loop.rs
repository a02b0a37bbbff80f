//! The real-time loop: one run (scenario) of the control law against the I/O process.
//!
//! Per tick: wake on the absolute release (real-time) or on the expected sample (lockstep), take
//! what arrived and classify it ([`intake`](crate::intake)), let the fault supervisor decide
//! ([`fault_state`](crate::fault_state)), step the controller or send the safe state, publish
//! the actuation, hand a fixed-size record to the telemetry queue. Both modes share the intake,
//! the supervisor and the end-of-tick bookkeeping. This module must never allocate (beyond
//! iceoryx2's one allocation per loan), block on a client, take a lock or do I/O other than its
//! bus ports.

use crate::clear_request::ClearMailbox;
use crate::fault_state::{Action, Decision, FaultRules, FaultSupervisor, TickInput};
use crate::feed::{Feed, learning_flags, learning_summary};
use crate::intake::{Arrivals, Input, SampleCheck, SampleLimits, classify};
use crate::io::{Accept, DaemonIo, WaitError};
use crate::io_watch::IoWatch;
use crate::lookahead_helper::LawKey;
use crate::record::{COUNTERS_EVERY_NS, Counters, Record, RunEnd, TickRecord, TraceFlags};
use crate::schedule::Schedule;
use galfenol_bus::ports::BusError;
use galfenol_bus::telemetry::{FaultCause, RejectReason, pack_events};
use galfenol_bus::{Actuation, ActuationFlags, SampleFlags, SensorSample};
use galfenol_control::{ControlLaw, ControllerKind, StepOutput};
use galfenol_rt::clock::{monotonic_ns, sleep_until_ns};
use galfenol_settings::{Config, OverrunPolicy, TimingMode};
use galfenol_trace::signals_of;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The most releases the loop steps its law through when it comes back from a stall: the
/// longest horizon (a longer stall ends in the safe state, and the ticks past the horizon were
/// held). About 30 µs of steps, once, on the tick that ends the stall.
const MAX_REPLAY_TICKS: u64 = galfenol_control::lookahead::MAX_HORIZON as u64;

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
    /// When to fault and how to come back.
    pub rules: FaultRules,
    pub limits: SampleLimits,
    /// Fault as soon as the watcher sees the I/O process's PID exit.
    pub watch_io_pid: bool,
    /// How long to wait for the I/O process (handshake, and every sample in lockstep).
    pub sample_timeout_ns: u64,
    /// Real time: yield the CPU once after each actuation is sent, so that an I/O process at this
    /// thread's priority on its CPU answers before the loop sleeps (a no-op for any other layout).
    pub yield_to_io: bool,
    /// The parameter generation the run's law was built with (0: the configuration's).
    pub parameter_generation: u64,
    /// Test only: (release, releases): at the first tick at or after that release (real time) the
    /// loop, after its actuation, sleeps past that many releases: an injected stall of the
    /// controller (DESIGN §13).
    pub test_stall: Option<(u64, u64)>,
    /// The I/O side's actuation timeout in ticks: how long it plays predictions and holds before
    /// the safe state (what the loop assumes it applied over releases it missed).
    pub actuation_timeout_ticks: u64,
}

impl LoopParams {
    /// The parameters of scenario `run_id` of `config`, run in `mode`.
    pub fn from_config(config: &Config, run_id: u32, mode: TimingMode) -> Self {
        let d = &config.daemon;
        let period_ns = config.sample_period_ns();
        Self {
            run_id,
            ticks: config.scenarios[run_id as usize].ticks,
            period_ns,
            mode,
            overrun_policy: d.overrun_policy,
            start_delay_ns: d.start_delay_ns,
            rules: FaultRules {
                max_consecutive_misses: d.max_consecutive_misses,
                max_consecutive_bad_samples: d.max_consecutive_bad_samples,
                recovery_ticks: d.recovery_ticks,
                on_recovery: d.on_recovery,
                resume_ramp_ticks: d.resume_ramp_ns.div_ceil(period_ns),
                max_tracking_error_m: d.max_tracking_error_m,
                max_clamped_ticks: d.max_clamped_ticks,
            },
            limits: SampleLimits { max_abs_displacement_m: d.max_abs_displacement_m },
            watch_io_pid: d.watch_io_pid,
            sample_timeout_ns: d.sample_timeout_ns,
            yield_to_io: d.yield_to_io,
            parameter_generation: 0,
            test_stall: None,
            actuation_timeout_ticks: config.plant_sim.actuation_timeout_ns.div_ceil(period_ns).max(1),
        }
    }
}

/// Why a run could not go on.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error(transparent)]
    Bus(#[from] BusError),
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
    /// Operator "clear fault" requests (posted by the tuning thread), answered by the loop.
    pub clear: &'a ClearMailbox,
}

/// One run: its counters, the ports it sends on, the queues it feeds, and what its ticks carry
/// from one to the next (the sample validator, the fault supervisor, the last good measurement,
/// the clear-fault requests seen).
struct Run<'a> {
    io: &'a DaemonIo,
    run_id: u32,
    feed: &'a mut Feed,
    shared: LoopShared<'a>,
    c: Counters,
    check: SampleCheck,
    supervisor: FaultSupervisor,
    /// The last good measurement, m (0 m until a good sample came).
    held_m: f64,
    clears_seen: u64,
    /// Lockstep: wait for room in the queues (lossless); real time never waits.
    lossless: bool,
    /// Ship the counters every this many ticks.
    counters_every: u64,
    previous_sent_ns: u64,
    /// Real time: the actuations carry the predictions of a law that has them (lockstep has no
    /// stall to ride through, and its actuations stay what the in-process run computes).
    lookahead: bool,
    actuation_timeout_ticks: u64,
}

/// How a tick's timing went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Timing {
    OnTime,
    Late,
    Overrun,
}

impl Run<'_> {
    /// Publish one actuation; returns when it was sent.
    #[inline]
    fn send(&mut self, slot: u64, release_ns: u64, command_v: f64, flags: u32, notify: bool) -> Result<u64, BusError> {
        self.feed.lookahead.sent_plain(slot, command_v);
        self.publish(Actuation::new(self.run_id, slot, release_ns, command_v, flags), notify)
    }

    #[inline]
    fn publish(&mut self, actuation: Actuation, notify: bool) -> Result<u64, BusError> {
        self.io.send(actuation, notify)?;
        self.c.loans += 1;
        self.c.notifications += u64::from(notify);
        Ok(monotonic_ns())
    }

    /// Publish a law's actuation, with the freshest predictions of the ticks after it when the
    /// law has a look-ahead (DESIGN §13).
    #[inline]
    fn send_command(
        &mut self,
        law: &ControlLaw,
        slot: u64,
        release_ns: u64,
        command_v: f64,
        flags: u32,
        notify: bool,
    ) -> Result<u64, BusError> {
        match law.params().lookahead.filter(|_| self.lookahead) {
            None => self.send(slot, release_ns, command_v, flags, notify),
            Some(l) => {
                // None reaches the timeout (the I/O side would not play it).
                let horizon = (l.horizon_ticks as usize).min(self.actuation_timeout_ticks.saturating_sub(1) as usize);
                let key = self.law_key();
                let actuation = Actuation::new(self.run_id, slot, release_ns, command_v, flags)
                    .with_predictions(self.feed.lookahead.for_actuation(key, slot, command_v, horizon));
                self.publish(actuation, notify)
            }
        }
    }

    /// The law the loop steps, as the prediction helper knows it.
    #[inline]
    fn law_key(&self) -> LawKey {
        LawKey { run_id: self.run_id, generation: self.c.parameter_generation }
    }

    /// Hand a tick's record to the telemetry thread (dropped and counted if the queue is full in
    /// real time).
    #[inline]
    fn push(&mut self, record: Record) {
        self.push_or_wait(record, self.lossless);
    }

    /// Hand a run's start or end to the telemetry thread: never dropped (the run's report waits
    /// for it, also after a signal), so the loop waits for room, outside the run's ticks, for as
    /// long as the telemetry thread lives.
    fn push_marker(&mut self, record: Record) {
        let mut record = record;
        while let Err(rtrb::PushError::Full(r)) = self.feed.records.push(record) {
            if self.feed.records.is_abandoned() {
                return;
            }
            record = r;
            std::thread::yield_now();
        }
    }

    #[inline]
    fn push_or_wait(&mut self, record: Record, wait: bool) {
        let mut record = record;
        loop {
            match self.feed.records.push(record) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(r)) if wait && !self.shared.stop.load(Ordering::Relaxed) => {
                    record = r;
                    std::thread::yield_now();
                }
                Err(_) => {
                    self.c.records_dropped += 1;
                    return;
                }
            }
        }
    }

    /// Ship the counters as they are; `wait`: make room if needed, for as long as the telemetry
    /// thread lives (the run's end: its report carries them).
    #[inline]
    fn ship_counters(&mut self, wait: bool) {
        while self.feed.counters.push(self.c).is_err() {
            if !wait || self.feed.counters.is_abandoned() {
                return;
            }
            std::thread::yield_now();
        }
    }

    /// Classify `arrivals` for the tick and derive its flags; a good sample's displacement is
    /// held. Returns the sample that came for the tick (good or not).
    #[inline]
    fn take_input(&mut self, arrivals: &Arrivals) -> (TickIn, Option<SensorSample>) {
        let (input, sample) = classify(arrivals, &mut self.check, &mut self.c);
        let good = sample.filter(|_| input == Input::Good);
        if let Some(s) = good {
            self.held_m = s.displacement_m;
        }
        let (flags, reject) = match input {
            Input::Good => (0, None),
            Input::Missing => (TraceFlags::STALE_SAMPLE, None),
            Input::Rejected(r) => (TraceFlags::REJECTED_SAMPLE, Some(r)),
        };
        let flags = flags
            | if arrivals.duplicates > 0 { TraceFlags::DUPLICATE_SAMPLE } else { 0 }
            | if arrivals.io_held > 0 { TraceFlags::IO_HELD } else { 0 }
            | if arrivals.io_predicted > 0 { TraceFlags::IO_PREDICTED } else { 0 };
        (TickIn { input, good, flags, reject, duplicates: arrivals.duplicates, io_lateness_ns: arrivals.io_lateness_ns }, sample)
    }

    /// The supervisor's decision for tick `k` (a clear-fault posted since the last tick is
    /// answered here, by the loop alone).
    #[inline]
    fn decide(&mut self, k: u64, input: Input, io_exited: bool) -> Decision {
        let clear = self.shared.clear.take(&mut self.clears_seen);
        let d = self.supervisor.on_tick(k, TickInput { input, io_exited, clear: clear.is_some() });
        if let (Some(seq), Some(answer)) = (clear, d.clear) {
            self.shared.clear.answer(seq, k, answer);
        }
        d
    }

    /// Apply a decision's transitions to the law, the validator and the counters.
    #[inline]
    fn transitions(&mut self, d: &Decision, k: u64, law: &mut ControlLaw) {
        if let Some(cause) = d.fault_began {
            self.c.note_fault(cause, k);
            // A returning I/O process starts its own clock and sequence history.
            self.check.restart();
        }
        if d.recovered {
            // Bumpless: observers and DOB start afresh, the limit ramps up from 0 V; a probe ends
            // (the live FRF it served is void).
            law.reset();
            self.c.recoveries += 1;
        }
    }

    /// Step the law at the tick's release index (or, in fault, send the safe state; always
    /// notified: an I/O process coming back may wait by event whatever the last one did).
    /// Returns the record of the tick, without its timing flags.
    #[inline]
    fn act(&mut self, law: &mut ControlLaw, d: &Decision, at: TickAt, tick: &TickIn, notify: bool) -> Result<TickRecord, BusError> {
        let TickAt { k, slot, release_ns, wake_ns, sample_ns } = at;
        let held_m = self.held_m;
        let mut flags = tick.flags;
        // The supervisor's events travel with the record: the fault log reads them, never
        // works them out again.
        if d.fault_began.is_some() {
            flags |= TraceFlags::FAULT_BEGAN;
        }
        if d.recovered {
            flags |= TraceFlags::RECOVERED;
        }
        let (out, sent_ns, fault): (StepOutput, u64, Option<FaultCause>) = match d.action {
            Action::SafeState { cause } => {
                // The loop alone knows it is in fault: a law waiting is declined or kept here.
                self.feed.laws.in_fault(self.run_id, cause);
                let sent = self.safe_state(slot, release_ns, &mut flags)?;
                (StepOutput { reference_m: law.reference_at_tick_m(slot), command_v: 0.0, ..StepOutput::default() }, sent, Some(cause))
            }
            Action::Control { ceiling, ramping } => {
                if let Some(fraction) = ceiling {
                    law.set_command_ceiling_v(law.params().command_limit_v * fraction);
                }
                if ramping {
                    flags |= TraceFlags::RAMP;
                }
                // Without a good sample the law gets the measurement that keeps its last error, not
                // the held position (`ControlLaw::predicted_measurement_m`).
                // Back from a stall: first through the releases missed, with what the stage got
                // (learning's events of those steps are this tick's to report).
                let replayed_events = if self.lookahead && !d.recovered {
                    let key = self.law_key();
                    self.feed.lookahead.resume(key, law, slot, self.actuation_timeout_ticks, MAX_REPLAY_TICKS).1
                } else {
                    0
                };
                let measured_m = if tick.input == Input::Good { held_m } else { law.predicted_measurement_m(slot) };
                // A new law waiting is switched to at the start of this tick's step (its tick
                // counted as the trace counts it, `k`; the law's time is the release, `slot`).
                let (out, switched) = self.feed.laws.step(self.run_id, law, k, slot, measured_m);
                if let Some(generation) = switched {
                    self.c.parameter_generation = generation;
                    self.c.parameter_changes += 1;
                    flags |= TraceFlags::PARAMS_APPLIED;
                }
                if self.lookahead {
                    let key = self.law_key();
                    self.feed.lookahead.after_step(key, law, slot, out.error_m);
                }
                let mut actuation_flags = if tick.input != Input::Good { ActuationFlags::STALE_INPUT } else { 0 };
                if out.clamped {
                    actuation_flags |= ActuationFlags::CLAMPED;
                    flags |= TraceFlags::CLAMPED;
                    self.c.clamped += 1;
                }
                let learning_events = out.learning_events | replayed_events;
                flags |= learning_flags(learning_events);
                if learning_events != 0 {
                    // Dropped if the telemetry thread is that far behind: the next one supersedes it.
                    let _ = self.feed.learning_status.push((k, learning_summary(law)));
                }
                // The step judged before its command leaves: a following error or a command held at
                // the clamp faults now, and the safe state goes out in place of the command.
                let error_m =
                    (tick.input == Input::Good && law.params().kind != ControllerKind::Excite).then_some(out.reference_m - held_m);
                match self.supervisor.after_step(k, error_m, out.clamped) {
                    Some(cause) => {
                        self.c.note_fault(cause, k);
                        flags |= TraceFlags::FAULT_BEGAN;
                        let sent = self.safe_state(slot, release_ns, &mut flags)?;
                        (StepOutput { command_v: 0.0, ..out }, sent, Some(cause))
                    }
                    None => (out, self.send_command(law, slot, release_ns, out.command_v, actuation_flags, notify)?, None),
                }
            }
        };
        let true_m =
            tick.good.map_or(f64::NAN, |s| if s.has(SampleFlags::HAS_TRUE_DISPLACEMENT) { s.true_displacement_m } else { f64::NAN });
        if !true_m.is_nan() {
            flags |= TraceFlags::HAS_TRUE;
        }
        let current_a = tick.good.map_or(f64::NAN, |s| if s.has(SampleFlags::HAS_CURRENT) { s.current_a } else { f64::NAN });
        Ok(TickRecord {
            sequence: k,
            release_ns,
            wake_ns,
            sample_ns,
            sent_ns,
            skipped: 0,
            io_round_trip_ns: 0,
            flags,
            events: pack_events(tick.reject, fault),
            duplicates: tick.duplicates,
            io_lateness_ns: tick.io_lateness_ns,
            generation: self.c.parameter_generation,
            controller: Some(law.params().kind),
            signals: signals_of(&out, held_m, true_m, current_a),
        })
    }

    /// Send the safe state (0 V) for this tick, always notified, and count the tick in fault.
    #[inline]
    fn safe_state(&mut self, slot: u64, release_ns: u64, flags: &mut u32) -> Result<u64, BusError> {
        self.c.fault_ticks += 1;
        *flags |= TraceFlags::FAULT;
        self.send(slot, release_ns, 0.0, ActuationFlags::SAFE_STATE, true)
    }

    /// The end of every tick, both modes: count it, beat, record it.
    #[inline]
    fn end_tick(&mut self, timing: Timing, mut rec: TickRecord, used: Option<&SensorSample>) {
        self.c.ticks += 1;
        self.shared.heartbeat.fetch_add(1, Ordering::Relaxed);
        match timing {
            Timing::OnTime => self.c.on_time += 1,
            Timing::Late => {
                self.c.late += 1;
                rec.flags |= TraceFlags::LATE;
            }
            Timing::Overrun => {
                self.c.overruns += 1;
                rec.flags |= TraceFlags::OVERRUN;
            }
        }
        if let Some(s) = used
            && self.previous_sent_ns > 0
        {
            rec.io_round_trip_ns = s.io_published_ns.saturating_sub(self.previous_sent_ns);
        }
        self.previous_sent_ns = rec.sent_ns;
        self.push(Record::Tick(rec));
        if self.c.ticks.is_multiple_of(self.counters_every) {
            self.ship_counters(false);
        }
    }
}

/// Run one scenario. Sends ARM (safe state), waits for sample 0, runs `params.ticks` ticks, then
/// sends END_OF_RUN with the safe state (0 V), whatever ended the run. The final counters go to
/// the counter queue before `RunEnded` goes to the record queue.
pub fn run(
    law: &mut ControlLaw,
    io: &DaemonIo,
    params: &LoopParams,
    feed: &mut Feed,
    shared: &LoopShared<'_>,
) -> Result<(RunEnd, Counters), LoopError> {
    let lossless = params.mode == TimingMode::Lockstep;
    let mut run = Run {
        io,
        run_id: params.run_id,
        feed,
        shared: *shared,
        c: Counters {
            parameter_generation: params.parameter_generation,
            parameter_generation_at_start: params.parameter_generation,
            ..Counters::default()
        },
        check: SampleCheck::new(params.limits),
        supervisor: FaultSupervisor::new(params.rules),
        held_m: 0.0,
        // Set once the handshake is done (clears posted during it are not this run's).
        clears_seen: 0,
        lossless,
        counters_every: (COUNTERS_EVERY_NS / params.period_ns.max(1)).max(1),
        previous_sent_ns: 0,
        lookahead: params.mode == TimingMode::Realtime,
        actuation_timeout_ticks: params.actuation_timeout_ticks,
    };
    run.feed.lookahead.begin_run();
    run.push_marker(Record::RunStarted {
        run_id: params.run_id,
        ticks: params.ticks,
        period_ns: params.period_ns,
        controller: law.params().kind,
    });

    let lockstep_flag = if lossless { ActuationFlags::LOCKSTEP } else { 0 };
    run.send(0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | lockstep_flag, true)?;
    let end = match io.wait_for(Arrivals::new(params.run_id, 0, None), Accept::Exactly, params.sample_timeout_ns, !lossless, shared.stop) {
        Err(WaitError::Bus(e)) => return Err(e.into()),
        Err(WaitError::Timeout { .. }) => RunEnd::IoTimeout,
        Err(WaitError::Stopped) => RunEnd::Interrupted,
        Ok(first) => {
            run.clears_seen = run.shared.clear.seen_at_start();
            let start = monotonic_ns();
            let end = match params.mode {
                TimingMode::Realtime => realtime(law, params, first, &mut run)?,
                TimingMode::Lockstep => lockstep(law, params, first, &mut run)?,
            };
            run.c.elapsed_ns = monotonic_ns() - start;
            end
        }
    };
    let ticks = run.c.ticks;
    run.send(ticks, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE, true)?;
    // A law still waiting for a tick of this run goes back unapplied (its client hears that the
    // run ended first; the next runs are built with its parameters).
    if let Some(change) = run.feed.laws.take(params.run_id, u64::MAX) {
        run.feed.laws.hand_back(change);
    }
    // A run that ended mid-ramp leaves the full range for whatever uses the law next.
    law.set_command_ceiling_v(law.params().command_limit_v);
    run.ship_counters(true);
    run.push_marker(Record::RunEnded { run_id: params.run_id, end });
    Ok((end, run.c))
}

/// What a tick did with what arrived.
struct TickIn {
    input: Input,
    /// The sample the tick used (a good one).
    good: Option<SensorSample>,
    flags: u32,
    reject: Option<RejectReason>,
    duplicates: u64,
    io_lateness_ns: u64,
}

/// Where a tick is: its number, its release index (the tick count plus the releases skipped so
/// far, so that the reference follows the stage's time) and its stamps, ns.
#[derive(Clone, Copy)]
struct TickAt {
    k: u64,
    slot: u64,
    release_ns: u64,
    wake_ns: u64,
    sample_ns: u64,
}

fn realtime(law: &mut ControlLaw, p: &LoopParams, first: Arrivals, run: &mut Run<'_>) -> Result<RunEnd, LoopError> {
    let stop = run.shared.stop;
    let mut schedule = Schedule::new(monotonic_ns() + p.start_delay_ns, p.period_ns, p.overrun_policy);
    // Sample 0 (the ARM answer) passes the same checks; a bad one leaves 0 m held.
    let mut pending_first = Some(first);
    let mut io_pid = 0u32;
    // Whether the I/O process runs on its own clock (no event per tick), as its last sample says.
    let mut io_clocked = first.candidate.is_some_and(|s| s.has(SampleFlags::CLOCKED));
    run.c.first_release_ns = schedule.release_ns();
    // The injected stall fires once, at the first tick at or after its release (where the
    // reference is; releases a host stall skipped before it do not move it).
    let mut test_stall = p.test_stall;
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let release_ns = schedule.release_ns();
        // Samples and actuations are numbered by release (a skipped release is a gap to the
        // I/O process, whose sample clock kept running).
        let slot = schedule.release_index();
        run.c.last_release_ns = release_ns;
        sleep_until_ns(release_ns);
        let wake_ns = monotonic_ns();
        let arrivals = match pending_first.take() {
            Some(a) => a,
            None => {
                let mut a = Arrivals::new(p.run_id, slot, run.check.last_accepted());
                run.io.drain(&mut a)?;
                a
            }
        };
        let (tick, sample) = run.take_input(&arrivals);
        if let Some(s) = sample {
            io_pid = s.io_pid;
            io_clocked = s.has(SampleFlags::CLOCKED);
            run.shared.watch.hear_from(io_pid);
        }
        let io_exited = p.watch_io_pid && run.shared.watch.exited(io_pid);
        let sample_ns = monotonic_ns();
        let d = run.decide(k, tick.input, io_exited);
        run.transitions(&d, k, law);
        // No fresh sample: the tick's error is not the stage's; learning does not learn from it.
        if tick.input != Input::Good {
            law.spoil_learning_period();
        }
        let mut rec = run.act(law, &d, TickAt { k, slot, release_ns, wake_ns, sample_ns }, &tick, !io_clocked)?;
        if d.fault_began.is_some() && io_exited {
            rec.flags |= TraceFlags::IO_EXITED;
        }
        // After the actuation: learning's period to the helper, its corrections back.
        run.feed.learning.service(law);
        if p.yield_to_io {
            // The hand-over: a clocked I/O process at our priority was woken by the same release
            // and runs now, before this thread sleeps. On a VM the sleep's timer write is where
            // the host tends to take the vCPU away, which would leave the sample for the next
            // release unanswered (docs/benchmarks.md).
            std::thread::yield_now();
        }
        // The injected stall (a test knob): the loop wakes half a period after the last of the
        // releases it misses (the skip policy drops exactly those), and the tick ends then.
        let done_ns = match test_stall {
            Some((at, releases)) if slot >= at => {
                test_stall = None;
                sleep_until_ns(release_ns + releases * p.period_ns + p.period_ns / 2);
                monotonic_ns()
            }
            _ => rec.sent_ns,
        };
        let advance = schedule.advance(done_ns);
        let timing = if advance.overran {
            Timing::Overrun
        } else if wake_ns.saturating_sub(release_ns) > p.period_ns / 2 {
            Timing::Late
        } else {
            Timing::OnTime
        };
        // Releases skipped after the last tick are outside the run.
        if k + 1 < p.ticks {
            run.c.skipped += advance.skipped;
        }
        rec.skipped = advance.skipped;
        // Releases skipped after this tick: the period's error has holes; learning does not
        // learn from it.
        if advance.skipped > 0 {
            law.spoil_learning_period();
        }
        run.end_tick(timing, rec, tick.good.as_ref());
    }
    Ok(RunEnd::Completed)
}

fn lockstep(law: &mut ControlLaw, p: &LoopParams, first: Arrivals, run: &mut Run<'_>) -> Result<RunEnd, LoopError> {
    let stop = run.shared.stop;
    let mut next = Some(first);
    for k in 0..p.ticks {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Interrupted);
        }
        let wake_ns = monotonic_ns();
        let arrivals = match next.take() {
            Some(a) => a,
            None => match run.io.wait_for(
                Arrivals::new(p.run_id, k, run.check.last_accepted()),
                Accept::OrAhead,
                p.sample_timeout_ns,
                false,
                stop,
            ) {
                Ok(a) => a,
                Err(WaitError::Timeout { .. }) => return Ok(RunEnd::IoTimeout),
                Err(WaitError::Stopped) => return Ok(RunEnd::Interrupted),
                Err(WaitError::Bus(e)) => return Err(e.into()),
            },
        };
        let (tick, _) = run.take_input(&arrivals);
        // Simulated time: the I/O process is the clock; its exit shows as a timeout.
        let d = run.decide(k, tick.input, false);
        if let Some(cause) = d.fault_began {
            // Lockstep has no recovery: the run ends.
            run.c.note_fault(cause, k);
            return Ok(RunEnd::Faulted);
        }
        // Learning: the correction due at this tick's end is waited for, as the inline update
        // has it (a run over the processes equals the in-process one).
        if law.learning().is_some_and(|l| l.awaiting(k)) {
            run.feed.learning.wait_for_due(law, k, std::time::Duration::from_nanos(p.sample_timeout_ns), stop);
        }
        let sample_ns = monotonic_ns();
        // Simulated time has no release grid to be clocked by: always wake the I/O process.
        let rec = run.act(law, &d, TickAt { k, slot: k, release_ns: k * p.period_ns, wake_ns, sample_ns }, &tick, true)?;
        run.feed.learning.service(law);
        let control_fault = rec.flags & TraceFlags::FAULT != 0;
        run.end_tick(Timing::OnTime, rec, tick.good.as_ref());
        if control_fault {
            // A following-error or clamp fault: lockstep has no recovery, the run ends.
            return Ok(RunEnd::Faulted);
        }
    }
    Ok(RunEnd::Completed)
}
