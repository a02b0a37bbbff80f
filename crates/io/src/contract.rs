//! The I/O contract as one state machine (docs/io-contract.md): ARM, run and sequence
//! tracking, zero-order hold over gaps, duplicates and foreign messages ignored, non-finite
//! commands made 0 V, every command clamped to the I/O side's own hard ceiling, the actuation
//! timeout's safe state, joining a daemon in fault, END_OF_RUN, the wall-clock timing rules,
//! CLOCKED, LOCKSTEP refused for hardware, and the predicted commands an actuation carries
//! (DESIGN §13): while no actuation has come for a tick, the newest prediction for it is applied
//! from half a period after the tick's release (from the release itself when the tick before was
//! predicted too), never at or past the actuation timeout, and each sample says what was
//! output at its instant (the actuation's command, a prediction and its age, or a held one).
//!
//! Pure: actuations and the time come in, calls on the [`Device`] and samples to publish go out.
//! It never reads a clock, never touches the bus and never allocates, so that every rule can be
//! tested with a simulated clock. It never hands a device a command beyond the ceiling, whatever
//! the daemon sends (every `Device::apply_at` goes through one method that clamps). Sequence and
//! time arithmetic on what arrives saturates: a hostile sequence or instant never wraps.

use crate::device::{Device, DeviceError, RunClock};
use crate::rules::Rule;
use galfenol_bus::{Actuation, ActuationFlags, MAX_PREDICTED, PROTOCOL_VERSION, SampleFlags, SensorSample};

/// Timing of the I/O side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// T in ns.
    pub period_ns: u64,
    /// When sample k is taken relative to the release t_k, in ns (negative: before it, so that
    /// the sample is published by the time the daemon wakes).
    pub aperture_offset_ns: i64,
    /// Safe state after this long without an actuation during a wall-clock run, in ns.
    pub actuation_timeout_ns: u64,
    /// Samples carry `SampleFlags::CLOCKED` (the I/O process does not wait on the actuation
    /// event, so the daemon need not notify it).
    pub clocked: bool,
}

/// What happened, for the log at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Summary {
    pub runs: u32,
    /// Samples published (late ones included).
    pub samples: u64,
    /// Samples published more than one period after their instant (the I/O process ran late
    /// and published what it owed).
    pub late_samples: u64,
    /// Samples never published: owed for longer than the actuation timeout (the I/O process
    /// stalled that long; a DAQ's FIFO would have overflowed).
    pub overflowed_samples: u64,
    /// Actuations repeated or out of order (ignored).
    pub duplicates: u64,
    /// Actuations missing in a sequence (the previous command was held over them).
    pub gaps: u64,
    /// Messages of another protocol version or run.
    pub foreign: u64,
    /// Times the safe state was applied because actuation stopped.
    pub safe_state_timeouts: u64,
    /// Runs joined mid-way (a restarted I/O process picking up a daemon in fault).
    pub joins: u32,
    /// LOCKSTEP runs refused (hardware).
    pub refused_lockstep: u32,
    /// Commands beyond the ceiling (±`command_ceiling_v`), clamped to it before they reached the
    /// device.
    pub clamped_to_ceiling: u64,
    /// Predicted commands written to the device: one for each tick no actuation had come for
    /// half a period after its release (or at it, once the tick before was predicted too).
    pub predicted_applied: u64,
    /// Samples whose instant still found a predicted command output (its actuation never came in
    /// time: what the daemon counts as `io_predicted_ticks`), and an older command held
    /// (`io_held_ticks`).
    pub predicted_at_sample: u64,
    pub held_at_sample: u64,
}

/// The I/O side's own hard limit on every command it outputs, ±V: a command beyond it is clamped
/// to it and counted, whatever the daemon sends. Finite and above 0 by construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandCeiling(f64);

/// A ceiling that cannot be one.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "command ceiling {0} V: must be a finite number of volts above 0 (the I/O process's hard limit on every command it outputs, ±V; e.g. the amplifier's input range)"
)]
pub struct CeilingError(pub f64);

impl CommandCeiling {
    /// `volts` (±V), if finite and above 0.
    pub fn new(volts: f64) -> Result<Self, CeilingError> {
        if volts.is_finite() && volts > 0.0 { Ok(Self(volts)) } else { Err(CeilingError(volts)) }
    }

    pub fn volts(self) -> f64 {
        self.0
    }
}

/// Why the contract cannot serve.
#[derive(Debug, thiserror::Error)]
pub enum ContractError {
    #[error(transparent)]
    Device(#[from] DeviceError),
    /// The configured command ceiling is not a usable limit.
    #[error(transparent)]
    Ceiling(#[from] CeilingError),
}

#[derive(Debug, Clone, Copy)]
struct Run {
    run_id: u32,
    clock: RunClock,
    /// Sequence of the next expected actuation.
    expected: u64,
    /// The wall-clock grid: t_k = anchor_ns + k·T (known from the first actuation).
    anchor_ns: Option<u64>,
    /// Sequence of the next sample to take (wall clock).
    next_sample: u64,
    /// When the newest accepted actuation was published (the actuation timeout counts from it).
    last_actuation_ns: Option<u64>,
    last_command_v: f64,
    /// Since when the safe state is applied (None: not in the safe state).
    safe_since_ns: Option<u64>,
    /// A command of this run was clamped to the ceiling (logged once per run, counted always).
    clamp_logged: bool,
    /// The tick whose command (the actuation's own, or a prediction for it) is output now, and
    /// the age of that prediction in ticks (0: the actuation's own command).
    output_tick: u64,
    output_age: u64,
}

/// The newest accepted actuation's predictions: `predicted_v[i]` is for tick `from + 1 + i`.
#[derive(Debug, Clone)]
struct Lookahead {
    from: u64,
    len: usize,
    /// Ticks up to this one had their own command or their prediction applied.
    done_through: u64,
    predicted_v: [f64; MAX_PREDICTED],
}

/// The state machine. One per I/O process.
#[derive(Debug, Clone)]
pub struct Contract {
    timing: Timing,
    ceiling: CommandCeiling,
    /// The rules broken on purpose, one bit each (`Rule::bit`); 0 in operation.
    breaks: u32,
    run: Option<Run>,
    lookahead: Lookahead,
    summary: Summary,
}

impl Contract {
    /// `breaks`: the rules to violate on purpose, for io-check's negative controls only (the
    /// simulator's `--break RULE`; never set in operation). A rule without a deliberate
    /// violation ([`Rule::break_name`] `None`) breaks nothing.
    pub fn new(timing: Timing, ceiling: CommandCeiling, breaks: &[Rule]) -> Self {
        Self {
            timing,
            ceiling,
            breaks: breaks.iter().fold(0, |b, r| b | r.bit()),
            run: None,
            lookahead: Lookahead { from: 0, len: 0, done_through: 0, predicted_v: [0.0; MAX_PREDICTED] },
            summary: Summary::default(),
        }
    }

    /// The hard ceiling every command is clamped to.
    pub fn ceiling(&self) -> CommandCeiling {
        self.ceiling
    }

    /// Output `command_v` (finite) from `at_ns` on, clamped to the ceiling: the only way a
    /// command reaches the device. A clamp is counted, and logged once per run.
    fn apply(&mut self, device: &mut impl Device, at_ns: u64, command_v: f64) {
        let limit_v = self.ceiling.volts();
        let mut out_v = command_v;
        if command_v.abs() > limit_v && !self.broken(Rule::Ceiling) {
            out_v = command_v.clamp(-limit_v, limit_v);
            self.summary.clamped_to_ceiling += 1;
            if let Some(r) = self.run.as_mut()
                && !r.clamp_logged
            {
                r.clamp_logged = true;
                tracing::warn!(
                    run = r.run_id,
                    command_v,
                    ceiling_v = limit_v,
                    "a command beyond the I/O side's ceiling was clamped to it (further ones this run are counted, not logged)"
                );
            }
        }
        device.apply_at(at_ns, out_v);
    }

    pub fn summary(&self) -> &Summary {
        &self.summary
    }

    fn broken(&self, rule: Rule) -> bool {
        self.breaks & rule.bit() != 0
    }

    /// The run in progress, if any.
    pub fn run_id(&self) -> Option<u32> {
        self.run.map(|r| r.run_id)
    }

    /// A simulated-time (LOCKSTEP) run is in progress.
    pub fn is_simulated(&self) -> bool {
        self.run.is_some_and(|r| r.clock == RunClock::Simulated)
    }

    /// The instant of sample `k` on the grid starting at `anchor_ns` (u64::MAX: beyond the end of
    /// the clock, where only hostile sequences lead).
    fn instant_ns(&self, anchor_ns: u64, k: u64) -> u64 {
        let Some(t) = k.checked_mul(self.timing.period_ns).and_then(|d| anchor_ns.checked_add(d)) else { return u64::MAX };
        let jitter = if self.broken(Rule::Grid) && k % 2 == 1 { 10_000 } else { 0 };
        t.saturating_add_signed(self.timing.aperture_offset_ns).saturating_add(jitter)
    }

    /// When the next sample is owed (wall-clock run with a known grid); None: nothing to do
    /// until an actuation arrives.
    pub fn next_sample_ns(&self) -> Option<u64> {
        let r = self.run?;
        let anchor = r.anchor_ns.filter(|_| r.clock == RunClock::Wall)?;
        Some(self.instant_ns(anchor, r.next_sample))
    }

    /// The release grid (t_0, T) of the wall-clock run, if known.
    pub fn release_grid_ns(&self) -> Option<(u64, u64)> {
        let r = self.run?;
        Some((r.anchor_ns.filter(|_| r.clock == RunClock::Wall)?, self.timing.period_ns))
    }

    /// The next sample may be taken at `now_ns`, before its instant (see
    /// `Device::sample_ahead_ns`): the actuation of the release before it has arrived, or
    /// nothing published from now on can act before its instant.
    pub fn next_sample_final(&self, device: &impl Device, now_ns: u64) -> bool {
        let (Some(r), Some(at_ns)) = (self.run, self.next_sample_ns()) else { return false };
        Self::final_at(&r, at_ns, self.timing.period_ns, device, now_ns)
    }

    /// Final ahead of its instant: the actuation before it is in (and the instant is within a
    /// period of now: a hostile sequence far ahead never lets a model run ahead of the clock), or
    /// nothing published from now on can act before it.
    fn final_at(r: &Run, at_ns: u64, period_ns: u64, device: &impl Device, now_ns: u64) -> bool {
        device.sample_ahead_ns().is_some_and(|lead_ns| {
            (r.expected >= r.next_sample && at_ns <= now_ns.saturating_add(period_ns)) || now_ns.saturating_add(lead_ns) >= at_ns
        })
    }

    fn sample(&mut self, device: &mut impl Device, sequence: u64, at_ns: u64) -> SensorSample {
        let r = self.run.expect("sampling inside a run");
        let reading = device.sample_at(at_ns);
        let mut s = SensorSample::new(r.run_id, sequence, at_ns, reading.displacement_m);
        s.current_a = reading.current_a;
        s.true_displacement_m = reading.true_displacement_m;
        s.applied_command_v = reading.applied_command_v;
        let safe = r.safe_since_ns.is_some_and(|t| t <= at_ns);
        // What is output at the instant: the command for the tick before this sample's (normal),
        // a prediction for it, or an older tick's command held.
        let applied = if safe || r.clock != RunClock::Wall || sequence == 0 {
            0
        } else if r.output_tick.saturating_add(1) < sequence {
            SampleFlags::APPLIED_HELD
        } else if r.output_age > 0 {
            SampleFlags::predicted(r.output_age)
        } else {
            0
        };
        self.summary.predicted_at_sample += u64::from(applied & SampleFlags::APPLIED_PREDICTED != 0);
        self.summary.held_at_sample += u64::from(applied & SampleFlags::APPLIED_HELD != 0);
        s.flags = device.sample_flags()
            | SampleFlags::PLAYS_PREDICTIONS
            | applied
            | if safe { SampleFlags::SAFE_STATE_APPLIED } else { 0 }
            | if self.timing.clocked && r.clock == RunClock::Wall && r.anchor_ns.is_some() { SampleFlags::CLOCKED } else { 0 };
        self.summary.samples += 1;
        s
    }

    fn start(
        &mut self,
        device: &mut impl Device,
        run_id: u32,
        clock: RunClock,
        first_sequence: u64,
        at_ns: u64,
    ) -> Result<(), ContractError> {
        device.start_run(run_id, clock, at_ns)?;
        self.run = Some(Run {
            run_id,
            clock,
            expected: first_sequence,
            anchor_ns: None,
            next_sample: first_sequence,
            last_actuation_ns: None,
            last_command_v: 0.0,
            safe_since_ns: None,
            clamp_logged: false,
            output_tick: first_sequence,
            output_age: 0,
        });
        self.lookahead.len = 0;
        Ok(())
    }

    /// One actuation, received at `now_ns` (wall clock). Samples to publish go to `publish`.
    pub fn on_actuation(
        &mut self,
        a: &Actuation,
        now_ns: u64,
        device: &mut impl Device,
        publish: &mut impl FnMut(SensorSample),
    ) -> Result<(), ContractError> {
        let foreign_version = a.protocol_version != PROTOCOL_VERSION;
        if foreign_version && !self.broken(Rule::ForeignIgnored) {
            self.summary.foreign += 1;
            return Ok(());
        }
        if a.has(ActuationFlags::ARM) {
            let clock = if a.has(ActuationFlags::LOCKSTEP) { RunClock::Simulated } else { RunClock::Wall };
            if clock == RunClock::Simulated && device.is_hardware() && !self.broken(Rule::Lockstep) {
                // Hardware cannot run in simulated time: no answer, and the daemon's handshake
                // times out with its own message.
                self.summary.refused_lockstep += 1;
                self.run = None;
                tracing::error!(run = a.run_id, "refused a LOCKSTEP run: hardware cannot run in simulated time");
                return Ok(());
            }
            let at_ns = if clock == RunClock::Simulated { a.release_time_ns } else { now_ns };
            self.start(device, a.run_id, clock, 0, at_ns)?;
            let s = self.sample(device, 0, at_ns);
            publish(s);
            if let Some(r) = self.run.as_mut() {
                r.next_sample = 1;
            }
            return Ok(());
        }
        let joinable = a.has(ActuationFlags::SAFE_STATE) && !a.has(ActuationFlags::END_OF_RUN) && !self.broken(Rule::Join);
        if joinable && self.run.is_none_or(|r| r.run_id != a.run_id) {
            // A daemon in fault (we were restarted, or it lost us): join its run at this tick in
            // the safe state, so that it sees us answer again.
            self.start(device, a.run_id, RunClock::Wall, a.sequence, now_ns)?;
            self.summary.joins += 1;
            tracing::warn!(run = a.run_id, sequence = a.sequence, "joined a running daemon in the safe state");
        }
        let Some(mut r) = self.run else {
            self.summary.foreign += 1;
            return Ok(());
        };
        if a.run_id != r.run_id && !self.broken(Rule::ForeignIgnored) {
            self.summary.foreign += 1;
            return Ok(());
        }
        if a.has(ActuationFlags::END_OF_RUN) && !self.broken(Rule::EndOfRun) {
            device.apply_safe_state(if r.clock == RunClock::Simulated { a.release_time_ns } else { now_ns });
            self.summary.runs += 1;
            self.run = None;
            return Ok(());
        }
        if r.clock == RunClock::Wall && r.anchor_ns.is_some() {
            // A process that ran late reads a backlog of actuations: take the samples owed
            // before this one acts with the history before it, so that the device never holds
            // more than a period's commands and every sample sees exactly what had arrived.
            let acts_at_ns = if a.published_ns > 0 { a.published_ns.min(now_ns) } else { now_ns };
            self.take_samples(acts_at_ns, now_ns, device, publish);
            r = self.run.expect("taking samples keeps the run");
        }
        let duplicate = a.sequence < r.expected;
        if duplicate {
            self.summary.duplicates += 1;
            if !self.broken(Rule::DuplicatesIgnored) {
                return Ok(());
            }
        } else {
            self.summary.gaps = self.summary.gaps.saturating_add(a.sequence - r.expected);
            r.expected = a.sequence.saturating_add(1);
        }
        let command_v = if a.command_v.is_finite() {
            a.command_v
        } else if self.broken(Rule::NonFiniteZero) {
            r.last_command_v
        } else {
            0.0
        };
        // What is held from here on is what the device outputs: the clamped command.
        let limit_v = self.ceiling.volts();
        r.last_command_v = if self.broken(Rule::Ceiling) { command_v } else { command_v.clamp(-limit_v, limit_v) };
        r.safe_since_ns = None;
        // The predictions it carries replace the last ones (a safe-state actuation, or one of a
        // simulated-time run, carries none that are played).
        self.lookahead.from = a.sequence;
        self.lookahead.done_through = a.sequence;
        self.lookahead.len = if a.has(ActuationFlags::SAFE_STATE) || r.clock == RunClock::Simulated {
            0
        } else {
            let timeout_ticks = (self.timing.actuation_timeout_ns / self.timing.period_ns.max(1)).saturating_sub(1) as usize;
            // Deliberately wrong (`predictions`): every prediction is kept, the timeout
            // notwithstanding.
            let keep = if self.broken(Rule::Predictions) { MAX_PREDICTED } else { timeout_ticks };
            let n = a.predicted().len().min(keep);
            self.lookahead.predicted_v[..n].copy_from_slice(&a.predicted()[..n]);
            n
        };
        (r.output_tick, r.output_age) = (a.sequence, 0);
        match r.clock {
            RunClock::Simulated => {
                // Simulated time: the command acts from its release, and the sample of the
                // next release is taken and published at once (gaps are held by the device).
                self.run = Some(r);
                self.apply(device, a.release_time_ns, command_v);
                let s = self.sample(device, a.sequence.saturating_add(1), a.release_time_ns.saturating_add(self.timing.period_ns));
                publish(s);
            }
            RunClock::Wall => {
                if r.anchor_ns.is_none() && !a.has(ActuationFlags::END_OF_RUN) {
                    // The daemon's releases stay on one grid for the run (skip and catch-up move
                    // by whole periods): anchor the sample grid on it.
                    r.anchor_ns = Some(a.release_time_ns.saturating_sub(a.sequence.saturating_mul(self.timing.period_ns)));
                    r.next_sample = r.next_sample.max(a.sequence.saturating_add(1));
                }
                // The command acts from when it was published (the daemon's stamp; a process
                // that ran late still knows the true history), never before what is integrated.
                let at_ns = if a.published_ns > 0 { a.published_ns } else { now_ns };
                r.last_actuation_ns = Some(r.last_actuation_ns.map_or(at_ns, |t| t.max(at_ns)));
                self.run = Some(r);
                self.apply(device, at_ns, command_v);
            }
        }
        Ok(())
    }

    /// Apply, in tick order, every prediction due at or before `until_ns` (half a period after
    /// its tick's release, or at it when the tick before was predicted too), for ticks no
    /// actuation has come for, unless the safe state is on or the tick's release lies
    /// at or past the actuation timeout. The run's state is `r` (the caller's copy).
    fn play_predictions(&mut self, r: &mut Run, anchor_ns: u64, until_ns: u64, device: &mut impl Device) {
        if r.safe_since_ns.is_some() {
            return;
        }
        loop {
            let la = &self.lookahead;
            let tick = la.done_through.saturating_add(1);
            let i = tick.saturating_sub(la.from).saturating_sub(1) as usize;
            if i >= la.len || tick < r.expected {
                return;
            }
            let Some(release_ns) = tick.checked_mul(self.timing.period_ns).and_then(|d| anchor_ns.checked_add(d)) else { return };
            let timeout_at = r.last_actuation_ns.map_or(u64::MAX, |t| t.saturating_add(self.timing.actuation_timeout_ns));
            let past_timeout_played = self.broken(Rule::Predictions);
            // An actuation normally comes a round trip after its sample, inside its own tick: a
            // prediction then would stand in for it on every tick, for that round trip. So a
            // tick's prediction is played once the tick is half over without its actuation (the
            // daemon's own "late"), or at its release when the tick before had to be predicted
            // too (the controller is late already).
            let late_already = r.output_age > 0 && r.output_tick.saturating_add(1) == tick;
            let due_ns = if late_already { release_ns } else { release_ns.saturating_add(self.timing.period_ns / 2) };
            if due_ns > until_ns || (release_ns >= timeout_at && !past_timeout_played) {
                return;
            }
            let (command_v, age) = (la.predicted_v[i], tick - la.from);
            self.lookahead.done_through = tick;
            let command_v = if command_v.is_finite() { command_v } else { 0.0 };
            let limit_v = self.ceiling.volts();
            r.last_command_v = command_v.clamp(-limit_v, limit_v);
            (r.output_tick, r.output_age) = (tick, age);
            self.summary.predicted_applied += 1;
            if past_timeout_played {
                // Deliberately wrong: the timeout counts from the last prediction played.
                r.last_actuation_ns = Some(r.last_actuation_ns.map_or(release_ns, |t| t.max(release_ns)));
            }
            self.run = Some(*r);
            self.apply(device, due_ns, command_v);
            if let Some(run) = self.run {
                r.clamp_logged = run.clamp_logged;
            }
        }
    }

    /// The time is `now_ns`: apply the safe state if actuation stopped, and take and publish
    /// every sample owed up to now (late ones too, as a DAQ's FIFO would deliver them).
    pub fn on_time(&mut self, now_ns: u64, device: &mut impl Device, publish: &mut impl FnMut(SensorSample)) {
        self.take_samples(now_ns, now_ns, device, publish);
    }

    /// Take and publish every sample owed with an instant up to `until_ns` (and the next one if
    /// it is final, see [`Contract::next_sample_final`], when `until_ns` is now).
    fn take_samples(&mut self, until_ns: u64, now_ns: u64, device: &mut impl Device, publish: &mut impl FnMut(SensorSample)) {
        let Some(mut r) = self.run else { return };
        if r.clock != RunClock::Wall {
            return;
        }
        let Some(anchor) = r.anchor_ns else { return };
        loop {
            let at_ns = self.instant_ns(anchor, r.next_sample);
            if at_ns == u64::MAX {
                // The grid ran off the end of the clock (only hostile instants get there).
                break;
            }
            // The predictions due before this instant (never at or past the timeout).
            self.play_predictions(&mut r, anchor, until_ns.min(at_ns), device);
            // The safe state takes effect at the timeout's instant, even if noticed late.
            if r.safe_since_ns.is_none()
                && !self.broken(Rule::SafeStateOnTimeout)
                && let Some(last) = r.last_actuation_ns
            {
                let timeout_at = last.saturating_add(self.timing.actuation_timeout_ns);
                if timeout_at <= until_ns.min(at_ns) {
                    device.apply_safe_state(timeout_at);
                    r.safe_since_ns = Some(timeout_at);
                    r.last_command_v = 0.0;
                    self.summary.safe_state_timeouts += 1;
                    tracing::warn!(
                        run = r.run_id,
                        timeout_ms = self.timing.actuation_timeout_ns / 1_000_000,
                        "no actuation within the timeout: safe state (0 V) applied"
                    );
                }
            }
            let ahead = until_ns == now_ns && Self::final_at(&r, at_ns, self.timing.period_ns, device, now_ns);
            if at_ns > until_ns && !ahead {
                // The predictions due up to now, before the next sample's instant.
                self.play_predictions(&mut r, anchor, until_ns, device);
                break;
            }
            let depth_ns = self.timing.actuation_timeout_ns.max(self.timing.period_ns);
            if now_ns.saturating_sub(at_ns) > depth_ns {
                // Owed for longer than the actuation timeout: a DAQ's FIFO would have overflowed,
                // and nobody waits for these any more. Keep the newest timeout's worth.
                let behind = (now_ns - at_ns - depth_ns).div_ceil(self.timing.period_ns);
                self.summary.overflowed_samples += behind;
                r.next_sample = r.next_sample.saturating_add(behind);
                continue;
            }
            if self.broken(Rule::GapHeld) && r.expected < r.next_sample && r.safe_since_ns.is_none() {
                // Deliberately wrong: a tick without its actuation drops to 0 V.
                self.run = Some(r);
                self.apply(device, at_ns.saturating_sub(1), 0.0);
            }
            self.run = Some(r);
            let s = self.sample(device, r.next_sample, at_ns);
            if now_ns > at_ns.saturating_add(self.timing.period_ns) {
                self.summary.late_samples += 1;
            }
            publish(s);
            // The sequence space ends at u64::MAX (only a hostile actuation gets there).
            let Some(next) = r.next_sample.checked_add(1) else { break };
            r.next_sample = next;
        }
        self.run = Some(r);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::Reading;

    /// A device that logs what it was asked, and reads back its output.
    #[derive(Default)]
    struct Log {
        hardware: bool,
        output_v: f64,
        calls: Vec<String>,
        /// The largest |command| `apply_at` was ever given.
        max_applied_v: f64,
    }

    impl Device for Log {
        fn sample_flags(&self) -> u32 {
            SampleFlags::HAS_APPLIED_COMMAND
        }
        fn is_hardware(&self) -> bool {
            self.hardware
        }
        fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError> {
            self.output_v = 0.0;
            self.calls.push(format!("start {run_id} {clock:?} @{at_ns}"));
            Ok(())
        }
        fn sample_at(&mut self, at_ns: u64) -> Reading {
            self.calls.push(format!("sample @{at_ns}"));
            Reading { displacement_m: 0.0, current_a: f64::NAN, true_displacement_m: f64::NAN, applied_command_v: self.output_v }
        }
        fn apply_at(&mut self, at_ns: u64, command_v: f64) {
            self.output_v = command_v;
            self.max_applied_v = self.max_applied_v.max(command_v.abs());
            self.calls.push(format!("apply {command_v} @{at_ns}"));
        }
        fn apply_safe_state(&mut self, at_ns: u64) {
            self.output_v = 0.0;
            self.calls.push(format!("safe @{at_ns}"));
        }
    }

    const T: u64 = 100_000;

    fn timing() -> Timing {
        Timing { period_ns: T, aperture_offset_ns: -20_000, actuation_timeout_ns: 10_000_000, clocked: true }
    }

    /// ±10 V.
    const CEILING_V: f64 = 10.0;

    fn ceiling() -> CommandCeiling {
        CommandCeiling::new(CEILING_V).unwrap()
    }

    fn actuation(run_id: u32, k: u64, release_ns: u64, command_v: f64, flags: u32) -> Actuation {
        let mut a = Actuation::new(run_id, k, release_ns, command_v, flags);
        a.published_ns = release_ns + 15_000;
        a
    }

    fn arm(c: &mut Contract, d: &mut Log, out: &mut Vec<SensorSample>, flags: u32) {
        c.on_actuation(&Actuation::new(1, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | flags), 500_000, d, &mut |s| {
            out.push(s)
        })
        .unwrap();
    }

    #[test]
    fn wall_clock_samples_on_the_grid_whatever_the_actuations_do() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].sequence, out[0].sample_time_ns), (0, 500_000));
        assert_eq!(c.next_sample_ns(), None, "no grid before the first actuation");
        let t0 = 1_000_000;
        c.on_actuation(&actuation(1, 0, t0, 1.5, 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!(c.next_sample_ns(), Some(t0 + T - 20_000));
        // The next actuation never comes: the samples still come on the grid, holding 1.5 V.
        c.on_time(t0 + 5 * T, &mut d, &mut |s| out.push(s));
        let got: Vec<_> = out[1..].iter().map(|s| (s.sequence, s.sample_time_ns, s.applied_command_v)).collect();
        assert_eq!(got, (1..=5).map(|k| (k, t0 + k * T - 20_000, 1.5)).collect::<Vec<_>>());
        assert!(out[1..].iter().all(|s| s.has(SampleFlags::CLOCKED)));
        assert_eq!(c.summary().late_samples, 4, "samples 1-4 were published more than T after their instant");
    }

    /// Actuation `k` of run 1 released at `t0 + k·T` with `command_v` and `predicted`.
    fn predicting(t0: u64, k: u64, command_v: f64, predicted: &[f64], flags: u32) -> Actuation {
        let mut a = actuation(1, k, t0 + k * T, command_v, flags);
        a.predicted_count = predicted.len() as u32;
        a.predicted_v[..predicted.len()].copy_from_slice(predicted);
        a
    }

    #[test]
    fn an_actuation_inside_the_first_half_of_its_tick_is_never_stood_in_for() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        // Every actuation comes 40 µs after its release (a round trip), carrying predictions:
        // the last command is held until it comes, as without them; no prediction is written.
        for k in 0..20u64 {
            c.on_time(t0 + k * T + 39_000, &mut d, &mut |s| out.push(s));
            c.on_actuation(&predicting(t0, k, k as f64 * 0.1, &[9.0, 9.0, 9.0], 0), t0 + k * T + 40_000, &mut d, &mut |s| out.push(s))
                .unwrap();
        }
        assert_eq!(c.summary().predicted_applied, 0);
        assert!(d.calls.iter().filter(|c| c.starts_with("apply")).all(|c| !c.starts_with("apply 9")), "{:?}", d.calls);
        assert!(out.iter().all(|s| !s.has(SampleFlags::APPLIED_PREDICTED)));
    }

    #[test]
    fn a_late_controllers_ticks_get_its_predictions_then_the_hold_then_the_safe_state() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        c.on_actuation(&predicting(t0, 0, 1.0, &[1.1, 1.2, 1.3], 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        // The controller stalls: nothing more comes. The first tick's prediction acts once the tick
        // is half over without its actuation, the next ones from their releases.
        c.on_time(t0 + 6 * T, &mut d, &mut |s| out.push(s));
        let applied: Vec<_> = d.calls.iter().filter(|c| c.starts_with("apply")).cloned().collect();
        assert_eq!(
            applied,
            ["apply 1 @1015000", "apply 1.1 @1150000", "apply 1.2 @1200000", "apply 1.3 @1300000"],
            "predicted commands, and only they, after the fresh one"
        );
        let got: Vec<_> = out[1..]
            .iter()
            .map(|s| (s.sequence, s.applied_command_v, s.has(SampleFlags::APPLIED_HELD), SampleFlags::applied_age_ticks(s.flags)))
            .collect();
        assert_eq!(
            got,
            [(1, 1.0, false, 0), (2, 1.1, false, 1), (3, 1.2, false, 2), (4, 1.3, false, 3), (5, 1.3, true, 0), (6, 1.3, true, 0)],
            "each sample says what was output at its instant"
        );
        assert!(out.iter().all(|s| s.has(SampleFlags::PLAYS_PREDICTIONS)));
        assert_eq!(c.summary().predicted_applied, 3);
        // Then the actuation timeout (10 ms after the last actuation's publish): the safe state.
        c.on_time(t0 + 15_000 + 10_000_000 + T, &mut d, &mut |s| out.push(s));
        assert!(d.calls.contains(&"safe @11015000".to_owned()), "{:?}", &d.calls[d.calls.len() - 3..]);
        assert_eq!(c.summary().safe_state_timeouts, 1);
    }

    #[test]
    fn no_prediction_reaches_the_timeout_and_a_fresh_actuation_replaces_them() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        // 100 predictions, a whole timeout's worth (10 ms = 100 ticks): the 100th lies at it.
        let ramp: Vec<f64> = (1..=MAX_PREDICTED).map(|j| j as f64 * 0.01).collect();
        c.on_actuation(&predicting(t0, 0, 0.0, &ramp, 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(t0 + 200 * T, &mut d, &mut |s| out.push(s));
        assert_eq!(c.summary().predicted_applied, 99, "ticks 1 to 99; tick 100 would be past the timeout");
        assert!(d.calls.iter().any(|c| c == "apply 0.99 @10900000") && !d.calls.iter().any(|c| c.starts_with("apply 1 @")));
        assert_eq!(c.summary().safe_state_timeouts, 1);

        // A new run: the controller is late by three ticks, then its actuation 4 comes and takes
        // over: the older predictions for ticks 4 and on are never played.
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        c.on_actuation(&predicting(t0, 0, 1.0, &[2.0, 3.0, 4.0, 5.0, 6.0], 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(t0 + 4 * T + 10_000, &mut d, &mut |s| out.push(s));
        c.on_actuation(&predicting(t0, 4, 9.0, &[], 0), t0 + 4 * T + 20_000, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(t0 + 8 * T, &mut d, &mut |s| out.push(s));
        let applied: Vec<_> = d.calls.iter().filter(|c| c.starts_with("apply")).cloned().collect();
        assert_eq!(
            applied,
            ["apply 1 @1015000", "apply 2 @1150000", "apply 3 @1200000", "apply 4 @1300000", "apply 5 @1400000", "apply 9 @1415000"]
        );
        assert_eq!(c.summary().gaps, 3, "actuations 1–3 never came");
    }

    #[test]
    fn the_predictions_break_plays_past_the_timeout_and_delays_the_safe_state() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[Rule::Predictions]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        let ramp: Vec<f64> = (1..=MAX_PREDICTED).map(|j| j as f64 * 0.01).collect();
        c.on_actuation(&predicting(t0, 0, 0.0, &ramp, 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(t0 + 200 * T, &mut d, &mut |s| out.push(s));
        assert_eq!(c.summary().predicted_applied, 100, "tick 100, at the timeout, is played too");
        assert!(d.calls.iter().any(|c| c == "apply 1 @11000000"), "{:?}", &d.calls[d.calls.len() - 3..]);
        // The timeout counts from the last prediction's release (t0 + 100·T), not the actuation.
        assert!(d.calls.contains(&"safe @21000000".to_owned()), "{:?}", &d.calls[d.calls.len() - 3..]);
        assert_eq!("predictions".parse::<Rule>(), Ok(Rule::Predictions));
    }

    #[test]
    fn safe_state_and_simulated_time_actuations_play_no_predictions() {
        let t0 = 1_000_000;
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        c.on_actuation(&predicting(t0, 0, 0.0, &[7.0, 7.0], ActuationFlags::SAFE_STATE), t0 + 15_000, &mut d, &mut |s| out.push(s))
            .unwrap();
        c.on_time(t0 + 5 * T, &mut d, &mut |s| out.push(s));
        assert_eq!(c.summary().predicted_applied, 0);
        assert!(!d.calls.iter().any(|c| c.starts_with("apply 7")));
        // Lockstep: the next sample comes only with the next actuation; predictions are unused.
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, ActuationFlags::LOCKSTEP);
        let mut a = predicting(0, 0, 1.0, &[7.0], 0);
        a.release_time_ns = 0;
        c.on_actuation(&a, 0, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(u64::MAX / 2, &mut d, &mut |s| out.push(s));
        assert_eq!(c.summary().predicted_applied, 0);
        assert!(out.iter().all(|s| !s.has(SampleFlags::APPLIED_PREDICTED) && !s.has(SampleFlags::APPLIED_HELD)));
    }

    #[test]
    fn commands_act_from_their_publish_time_even_when_read_late() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let mut a = actuation(1, 0, 1_000_000, 2.0, 0);
        a.published_ns = 1_080_000;
        // Read 3 periods later: the device still gets the true instant.
        c.on_actuation(&a, 1_300_000, &mut d, &mut |s| out.push(s)).unwrap();
        assert!(d.calls.contains(&"apply 2 @1080000".to_owned()), "{:?}", d.calls);
    }

    #[test]
    fn a_backlog_read_late_gives_each_sample_the_history_before_its_instant() {
        // The process stalled for 6 periods and reads 6 actuations at once: sample k still
        // shows command k − 1, as it would have on time (the true command history).
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        let late_ns = t0 + 6 * T;
        for k in 0..6u64 {
            c.on_actuation(&actuation(1, k, t0 + k * T, k as f64 + 1.0, 0), late_ns, &mut d, &mut |s| out.push(s)).unwrap();
        }
        c.on_time(late_ns, &mut d, &mut |s| out.push(s));
        let got: Vec<_> = out[1..].iter().map(|s| (s.sequence, s.applied_command_v)).collect();
        assert_eq!(got, (1..=6).map(|k| (k, k as f64)).collect::<Vec<_>>());
    }

    #[test]
    fn a_long_stall_skips_what_a_fifo_could_not_hold() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        c.on_actuation(&actuation(1, 0, t0, 1.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        // Woken 1 s later: the last 10 ms of samples (the timeout's worth) are published, no more.
        c.on_time(t0 + 10_000 * T, &mut d, &mut |s| out.push(s));
        let published = out.len() as u64 - 1;
        assert!((100..=102).contains(&published), "{published}");
        assert_eq!(c.summary().overflowed_samples + published, 10_000);
        assert_eq!(out.last().unwrap().sequence, 10_000);
    }

    #[test]
    fn duplicates_foreign_and_non_finite() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let mut p = |s| out.push(s);
        c.on_actuation(&actuation(1, 0, 1_000_000, 1.0, 0), 0, &mut d, &mut p).unwrap();
        c.on_actuation(&actuation(1, 1, 1_100_000, 2.0, 0), 0, &mut d, &mut p).unwrap();
        c.on_actuation(&actuation(1, 0, 1_000_000, 9.0, 0), 0, &mut d, &mut p).unwrap();
        c.on_actuation(&actuation(7, 2, 1_200_000, 9.0, 0), 0, &mut d, &mut p).unwrap();
        let mut old = actuation(1, 2, 1_200_000, 9.0, 0);
        old.protocol_version = 99;
        c.on_actuation(&old, 0, &mut d, &mut p).unwrap();
        assert_eq!(d.output_v, 2.0);
        c.on_actuation(&actuation(1, 5, 1_500_000, f64::NAN, 0), 0, &mut d, &mut p).unwrap();
        assert_eq!(d.output_v, 0.0, "non-finite → 0 V");
        let s = c.summary();
        assert_eq!((s.duplicates, s.foreign, s.gaps), (1, 2, 3));
    }

    #[test]
    fn timeout_applies_the_safe_state_at_its_instant_and_flags_samples() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        c.on_actuation(&actuation(1, 0, t0, 3.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(t0 + 200 * T, &mut d, &mut |s| out.push(s));
        let timeout_at = t0 + 15_000 + 10_000_000;
        assert!(d.calls.contains(&format!("safe @{timeout_at}")), "{:?}", d.calls);
        for s in &out[1..] {
            assert_eq!(s.has(SampleFlags::SAFE_STATE_APPLIED), s.sample_time_ns >= timeout_at, "{s:?}");
        }
        assert_eq!(c.summary().safe_state_timeouts, 1);
        // An actuation ends the safe state.
        c.on_actuation(&actuation(1, 201, t0 + 201 * T, 1.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        out.clear();
        c.on_time(t0 + 203 * T, &mut d, &mut |s| out.push(s));
        assert!(out.iter().all(|s| !s.has(SampleFlags::SAFE_STATE_APPLIED)));
    }

    #[test]
    fn join_end_of_run_and_lockstep() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        // A safe-state actuation of an unknown run: join at its tick, answer from k+1.
        c.on_actuation(&actuation(4, 70, 7_000_000, 0.0, ActuationFlags::SAFE_STATE), 0, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_time(7_000_000 + 2 * T, &mut d, &mut |s| out.push(s));
        assert_eq!(out.iter().map(|s| (s.run_id, s.sequence)).collect::<Vec<_>>(), vec![(4, 71), (4, 72)]);
        assert_eq!(c.summary().joins, 1);
        c.on_actuation(&actuation(4, 73, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE), 0, &mut d, &mut |s| out.push(s))
            .unwrap();
        assert_eq!(c.run_id(), None);
        out.clear();
        c.on_time(9_000_000, &mut d, &mut |s| out.push(s));
        assert!(out.is_empty());
        // Lockstep: answered at once, in simulated time.
        arm(&mut c, &mut d, &mut out, ActuationFlags::LOCKSTEP);
        c.on_actuation(&Actuation::new(1, 0, 0, 1.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!(out.iter().map(|s| (s.sequence, s.sample_time_ns)).collect::<Vec<_>>(), vec![(0, 0), (1, T)]);
        // Hardware refuses it.
        let mut hw = Log { hardware: true, ..Log::default() };
        out.clear();
        arm(&mut c, &mut hw, &mut out, ActuationFlags::LOCKSTEP);
        assert!(out.is_empty());
        assert_eq!(c.summary().refused_lockstep, 1);
    }

    #[test]
    fn a_simulator_samples_ahead_once_the_actuation_is_in() {
        // A device that can sample ahead gets sample n+1 (for its instant) as soon as actuation
        // n has arrived; without actuation n it waits for the instant and holds the old command.
        let mut sim = Log::default();
        struct Ahead<'a>(&'a mut Log);
        impl Device for Ahead<'_> {
            fn sample_flags(&self) -> u32 {
                self.0.sample_flags()
            }
            fn is_hardware(&self) -> bool {
                false
            }
            fn sample_ahead_ns(&self) -> Option<u64> {
                Some(20_000)
            }
            fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError> {
                self.0.start_run(run_id, clock, at_ns)
            }
            fn sample_at(&mut self, at_ns: u64) -> Reading {
                self.0.sample_at(at_ns)
            }
            fn apply_at(&mut self, at_ns: u64, command_v: f64) {
                self.0.apply_at(at_ns, command_v)
            }
            fn apply_safe_state(&mut self, at_ns: u64) {
                self.0.apply_safe_state(at_ns)
            }
        }
        let mut d = Ahead(&mut sim);
        let (mut c, mut out) = (Contract::new(timing(), ceiling(), &[]), Vec::new());
        c.on_actuation(&Actuation::new(1, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE), 0, &mut d, &mut |s| out.push(s))
            .unwrap();
        let t0 = 1_000_000;
        c.on_actuation(&actuation(1, 0, t0, 1.0, 0), t0 + 15_000, &mut d, &mut |s| out.push(s)).unwrap();
        assert!(c.next_sample_final(&d, t0 + 16_000));
        c.on_time(t0 + 16_000, &mut d, &mut |s| out.push(s));
        assert_eq!(out.iter().map(|s| (s.sequence, s.sample_time_ns)).collect::<Vec<_>>(), vec![(0, 0), (1, t0 + T - 20_000)]);
        // Actuation 1 is late: sample 2 (instant t0 + 2T − 20 µs) waits until nothing published
        // later can act before its instant (the device's 20 µs lead).
        assert!(!c.next_sample_final(&d, t0 + 2 * T - 41_000));
        c.on_time(t0 + 2 * T - 41_000, &mut d, &mut |s| out.push(s));
        assert_eq!(out.len(), 2);
        assert!(c.next_sample_final(&d, t0 + 2 * T - 40_000));
        c.on_time(t0 + 2 * T - 40_000, &mut d, &mut |s| out.push(s));
        assert_eq!(out.last().map(|s| (s.sequence, s.sample_time_ns, s.applied_command_v)), Some((2, t0 + 2 * T - 20_000, 1.0)));
    }

    #[test]
    fn each_break_changes_its_rule() {
        let run = |breaks: &[Rule]| {
            let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), breaks), Log::default(), Vec::new());
            arm(&mut c, &mut d, &mut out, 0);
            let t0 = 1_000_000;
            c.on_actuation(&actuation(1, 0, t0, 1.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
            c.on_actuation(&actuation(1, 1, t0 + T, f64::INFINITY, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
            let non_finite_v = d.output_v;
            c.on_time(t0 + 3 * T, &mut d, &mut |s| out.push(s));
            (non_finite_v, out.iter().map(|s| s.sample_time_ns).collect::<Vec<_>>(), d.output_v)
        };
        let (ok_v, ok_times, ok_gap_v) = run(&[]);
        assert_eq!(ok_v, 0.0);
        assert_eq!(run(&[Rule::NonFiniteZero]).0, 1.0);
        assert_ne!(run(&[Rule::Grid]).1, ok_times);
        // No actuation 2: normally 0 V from the non-finite command is held; the gap break
        // re-applies 0 V, which the log shows as extra calls.
        assert_eq!(ok_gap_v, 0.0);
        assert!("grid".parse::<Rule>().is_ok() && "nope".parse::<Rule>().unwrap_err().contains("rules: grid"));
    }

    #[test]
    fn a_ceiling_is_finite_and_above_zero() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0] {
            let e = CommandCeiling::new(bad).unwrap_err();
            assert!(e.to_string().contains("must be a finite number of volts above 0"), "{e}");
        }
        assert_eq!(CommandCeiling::new(1e-3).unwrap().volts(), 1e-3);
    }

    #[test]
    fn commands_beyond_the_ceiling_are_clamped_and_counted_on_every_path() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        let t0 = 1_000_000;
        let mut p = |s| out.push(s);
        // Wall clock: above, at, below, and the largest finite values.
        let sent = [15.0, CEILING_V, -CEILING_V, 9.99, -80.0, f64::MAX, f64::MIN, 1e300];
        let mut applied = Vec::new();
        for (k, &v) in sent.iter().enumerate() {
            c.on_actuation(&actuation(1, k as u64, t0 + k as u64 * T, v, 0), 0, &mut d, &mut p).unwrap();
            applied.push(d.output_v);
        }
        assert_eq!(applied, [10.0, 10.0, -10.0, 9.99, -10.0, 10.0, -10.0, 10.0]);
        assert_eq!(c.summary().clamped_to_ceiling, 5, "a command at the ceiling is not a clamp");
        // Held over a gap: the clamped value, never the command as sent.
        c.on_time(t0 + 12 * T, &mut d, &mut |s| out.push(s));
        assert!(out.iter().rev().take(3).all(|s| s.applied_command_v == 10.0), "{:?}", &out[out.len() - 3..]);
        // A safe-state actuation carrying a command (a daemon in fault, or a hostile one) too.
        c.on_actuation(&actuation(1, 13, t0 + 13 * T, -50.0, ActuationFlags::SAFE_STATE), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!(d.output_v, -10.0);
        // Joining an unknown run through a safe-state actuation with a command beyond it.
        c.on_actuation(&actuation(9, 40, t0 + 40 * T, 33.0, ActuationFlags::SAFE_STATE), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!((c.run_id(), d.output_v), (Some(9), 10.0));
        // Simulated time (lockstep).
        arm(&mut c, &mut d, &mut out, ActuationFlags::LOCKSTEP);
        c.on_actuation(&Actuation::new(1, 0, 0, -1e9, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!(d.output_v, -10.0);
        assert_eq!(out.last().map(|s| s.applied_command_v), Some(-10.0), "the sample reads back the clamped output");
        assert_eq!(c.summary().clamped_to_ceiling, 8);
        assert_eq!(d.max_applied_v, CEILING_V, "{:?}", d.calls);
    }

    #[test]
    fn a_held_non_finite_break_still_holds_the_clamped_command() {
        // Even the negative control of another rule never gets past the ceiling.
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[Rule::NonFiniteZero]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        c.on_actuation(&actuation(1, 0, 1_000_000, 25.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        c.on_actuation(&actuation(1, 1, 1_000_000 + T, f64::NAN, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!((d.output_v, d.max_applied_v), (10.0, 10.0));
    }

    #[test]
    fn the_ceiling_break_applies_commands_unclamped() {
        let (mut c, mut d, mut out) = (Contract::new(timing(), ceiling(), &[Rule::Ceiling]), Log::default(), Vec::new());
        arm(&mut c, &mut d, &mut out, 0);
        c.on_actuation(&actuation(1, 0, 1_000_000, 15.0, 0), 0, &mut d, &mut |s| out.push(s)).unwrap();
        assert_eq!(d.output_v, 15.0);
        assert_eq!(c.summary().clamped_to_ceiling, 0);
        assert_eq!("ceiling".parse::<Rule>(), Ok(Rule::Ceiling));
    }

    #[test]
    fn hostile_sequences_never_panic_or_loop() {
        // u64::MAX, 0 and backwards sequences, with and without a device that samples ahead.
        for ahead in [None, Some(20_000)] {
            struct Ahead(Log, Option<u64>);
            impl Device for Ahead {
                fn sample_flags(&self) -> u32 {
                    self.0.sample_flags()
                }
                fn is_hardware(&self) -> bool {
                    false
                }
                fn sample_ahead_ns(&self) -> Option<u64> {
                    self.1
                }
                fn start_run(&mut self, run_id: u32, clock: RunClock, at_ns: u64) -> Result<(), DeviceError> {
                    self.0.start_run(run_id, clock, at_ns)
                }
                fn sample_at(&mut self, at_ns: u64) -> Reading {
                    self.0.sample_at(at_ns)
                }
                fn apply_at(&mut self, at_ns: u64, command_v: f64) {
                    self.0.apply_at(at_ns, command_v)
                }
                fn apply_safe_state(&mut self, at_ns: u64) {
                    self.0.apply_safe_state(at_ns)
                }
            }
            let mut d = Ahead(Log::default(), ahead);
            let mut c = Contract::new(timing(), ceiling(), &[]);
            let mut published = 0u64;
            let mut p = |_s: SensorSample| {
                published += 1;
                assert!(published < 100_000, "runaway sampling");
            };
            c.on_actuation(&Actuation::new(1, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE), 0, &mut d, &mut p).unwrap();
            for (k, release, now) in
                [(5, 1_000_000, 1_000_000), (u64::MAX, u64::MAX, 2_000_000), (0, 0, 3_000_000), (u64::MAX - 1, 7, u64::MAX), (3, 9, 0)]
            {
                let mut a = Actuation::new(1, k, release, 99.0, 0);
                a.published_ns = release;
                c.on_actuation(&a, now, &mut d, &mut p).unwrap();
                c.on_time(now, &mut d, &mut p);
            }
            c.on_actuation(&Actuation::new(1, u64::MAX, u64::MAX, 99.0, ActuationFlags::SAFE_STATE), u64::MAX, &mut d, &mut p).unwrap();
            c.on_time(u64::MAX, &mut d, &mut p);
            assert!(d.0.max_applied_v <= CEILING_V);
            assert!(c.summary().duplicates >= 2, "{:?}", c.summary());
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        /// Whatever arrives (any flags, sequences, instants, values), no command beyond the
        /// ceiling reaches the device, and nothing panics.
        #[test]
        fn nothing_beyond_the_ceiling_ever_reaches_the_device(
            steps in proptest::collection::vec(
                (0u32..3, proptest::prelude::any::<u32>(), 0u64..50, proptest::prelude::any::<u64>(), proptest::prelude::any::<f64>(), 0u64..2_000_000),
                1..60,
            ),
            breaks in proptest::sample::subsequence(vec![Rule::NonFiniteZero, Rule::DuplicatesIgnored, Rule::GapHeld, Rule::ForeignIgnored, Rule::Join], 0..3),
        ) {
            let mut c = Contract::new(timing(), ceiling(), &breaks);
            let mut d = Log::default();
            let mut now = 0u64;
            for (run_id, flags, k, release, command_v, advance_ns) in steps {
                now = now.saturating_add(advance_ns);
                let mut a = Actuation::new(run_id, k, release % 50_000_000, command_v, flags & 0x3f);
                a.published_ns = now;
                c.on_actuation(&a, now, &mut d, &mut |_| {}).unwrap();
                c.on_time(now, &mut d, &mut |_| {});
            }
            proptest::prop_assert!(d.max_applied_v <= CEILING_V, "{:?}", d.calls);
        }
    }
}
