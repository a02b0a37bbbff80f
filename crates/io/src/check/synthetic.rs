//! Test-only: the session a model I/O process would give io-check, correct or with one deliberate
//! fault, built from the plan without any bus or clock. The evaluation's tests judge these.
//!
//! The model follows the wall-clock rules: samples at t_k − 20 µs, commands in effect 2 µs after
//! their publish, predictions from their tick's release (never at or past the timeout), hold over
//! gaps, 0 V for non-finite commands, commands beyond its ±10 V ceiling clamped to it, the safe
//! state at the timeout; each sample says what was output at its instant (PLAYS_PREDICTIONS,
//! APPLIED_PREDICTED with the age, APPLIED_HELD), as the contract's.

use crate::check::plan::{self, Action, Event, Plan, RunIds};
use crate::check::session::{Purpose, Received, Sent, Session, Stage};
use galfenol_bus::{Actuation, ActuationFlags, SampleFlags, SensorSample};

/// One deliberate violation (or none).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    None,
    /// The main ARM is never answered (the driver stops there).
    NoArm,
    /// Samples carry io_pid 0.
    NoPid,
    /// Every other sample 10 µs off its grid instant.
    Grid,
    /// Samples published 150 µs after their instant.
    SlowPublish,
    /// Samples published 60 µs before their instant (a simulator computing ahead).
    SamplesAhead,
    /// The read-back is taken 30 µs after the sample instant (it can show a later command).
    ReadsLate,
    AppliesDuplicates,
    /// A tick without an actuation outputs 0 V.
    GapToZero,
    /// A non-finite command holds the previous one.
    HoldsNonFinite,
    AppliesForeign,
    NoTimeout,
    /// The safe state comes 5 periods after the timeout.
    LateTimeout,
    NoJoin,
    /// Samples keep coming after END_OF_RUN.
    IgnoresEnd,
    /// The ARM after the END_OF_RUNs is not answered.
    NoRearm,
    /// A simulator that does not answer a LOCKSTEP ARM.
    NoLockstep,
    /// Hardware that answers a LOCKSTEP ARM.
    AcceptsLockstep,
    /// No sample carries HAS_APPLIED_COMMAND.
    NoReadBack,
    /// Every `every`-th plain sample shows the previous command (a stall).
    Stale {
        every: u64,
    },
    /// A stalled process: the commands of every 29th tick, of the tick before the first gap, of
    /// the first non-finite command and of the first look-ahead event (its predictions with it)
    /// take effect 250 µs after their publish.
    LateArrivals,
    /// A third of the main run's samples never reach io-check (its subscriber overflowed).
    LostSamples,
    /// Commands beyond the ceiling are output as sent.
    NoCeiling,
    /// Commands beyond the ceiling are dropped (the previous command is held), not clamped.
    IgnoresBeyondCeiling,
    /// A correct process whose device saturates at ±8 V, below the ±10 V ceiling.
    SaturatesBelowCeiling,
    /// A process that does not play predictions (before protocol 4, or not built on
    /// `galfenol-io`): it holds, and its samples carry neither PLAYS_PREDICTIONS nor what was
    /// applied.
    NoPredictions,
    /// Every prediction is played, the timeout notwithstanding, and the timeout counts from the
    /// last one played (the contract's `--break predictions`).
    PredictionsPastTimeout,
    /// Each prediction is played a tick late (from the release after its tick's).
    PredictionsLate,
    /// Predictions are played, but reported one tick older than they are.
    WrongAge,
    /// The hold after the predictions is not flagged APPLIED_HELD.
    UnflaggedHold,
    /// A correct process; io-check missed the tick of the first long look-ahead event (it
    /// stalled), so nothing was sent then and its silence followed all the same.
    MissedLookahead,
}

const T: u64 = 100_000;
const CEILING_V: f64 = 10.0;
const TIMEOUT_NS: u64 = 10_000_000;
const APERTURE_NS: u64 = 20_000;
const LATENESS_NS: u64 = 5_000;
const DEVICE_NS: u64 = 2_000;
const PUBLISH_NS: u64 = 3_000;
const RECEIVE_NS: u64 = 4_000;

struct Model {
    s: Session,
    fault: Fault,
}

impl Model {
    fn send(&mut self, stage: Stage, purpose: Purpose, mut a: Actuation, published_ns: u64) {
        a.published_ns = published_ns;
        self.s.sent.push(Sent { stage, purpose, actuation: a });
    }

    #[allow(clippy::too_many_arguments)]
    fn sample(&mut self, stage: Stage, run_id: u32, sequence: u64, instant_ns: u64, published_ns: u64, readback_v: f64, flags: u32) {
        let mut s = SensorSample::new(run_id, sequence, instant_ns, 1e-6);
        s.io_pid = if self.fault == Fault::NoPid { 0 } else { 4242 };
        s.io_published_ns = published_ns;
        s.applied_command_v = readback_v;
        s.flags = flags
            | if self.fault == Fault::NoReadBack { 0 } else { SampleFlags::HAS_APPLIED_COMMAND }
            | if self.fault == Fault::NoPredictions { 0 } else { SampleFlags::PLAYS_PREDICTIONS };
        self.s.received.push(Received { stage, received_ns: published_ns + RECEIVE_NS, sample: s });
    }

    fn answer(&mut self, stage: Stage, run_id: u32, at_ns: u64) {
        self.sample(stage, run_id, 0, at_ns + 10_000, at_ns + 13_000, 0.0, 0);
    }

    fn arm(&mut self, stage: Stage, purpose: Purpose, run_id: u32, flags: u32, at_ns: u64) {
        self.send(stage, purpose, Actuation::new(run_id, 0, 0, 0.0, ActuationFlags::ARM | ActuationFlags::SAFE_STATE | flags), at_ns);
    }

    fn end(&mut self, stage: Stage, run_id: u32, sequence: u64, at_ns: u64) {
        let a = Actuation::new(run_id, sequence, 0, 0.0, ActuationFlags::END_OF_RUN | ActuationFlags::SAFE_STATE);
        self.send(stage, Purpose::EndOfRun, a, at_ns);
    }
}

/// The session of a model process with `fault`, checked as hardware or not.
pub fn session(fault: Fault, hardware: bool) -> Session {
    let plan = Plan::standard(T, TIMEOUT_NS, CEILING_V);
    let ids = RunIds::within(4);
    let mut s = Session::new(plan.clone(), hardware, ids);
    s.scheduling = "normal scheduler".to_owned();
    let mut m = Model { s, fault };

    let arm_ns = 1_000_000;
    m.arm(Stage::Main, Purpose::Arm, ids.main, 0, arm_ns);
    if fault == Fault::NoArm {
        m.end(Stage::Main, ids.main, 0, arm_ns + 2_000_000_000);
        m.s.aborted = Some("no sample 0 of run 0 within 2 s: is an I/O process running?".to_owned());
        return m.s;
    }
    m.answer(Stage::Main, ids.main, arm_ns);

    // io-check's side of the main run.
    let anchor = 5_000_000;
    m.s.main_anchor_ns = Some(anchor);
    let mut last_ns = 0;
    let first_long = plan
        .events
        .iter()
        .find(|(_, e)| matches!(e, Event::Lookahead { horizon_ticks, .. } if *horizon_ticks as usize == galfenol_bus::MAX_PREDICTED))
        .map_or(0, |(k, _)| *k);
    for k in 0..plan.main_ticks {
        if fault == Fault::MissedLookahead && k == first_long {
            m.s.stalled_ticks.push(k);
            continue;
        }
        let at = anchor + k * T + LATENESS_NS;
        let command = |v| Actuation::new(ids.main, k, anchor + k * T, v, 0);
        match plan.action(k) {
            Action::Skip => continue,
            Action::NonFinite(v) => m.send(Stage::Main, Purpose::NonFinite, command(v), at),
            Action::BeyondCeiling(v) => m.send(Stage::Main, Purpose::BeyondCeiling, command(v), at),
            Action::CommandWithPredictions(n) => {
                let mut a = command(plan::command_v(k));
                a.predicted_count = n;
                for age in 1..=u64::from(n) {
                    a.predicted_v[age as usize - 1] = plan::predicted_v(age);
                }
                m.send(Stage::Main, Purpose::Predicting, a, at);
            }
            _ => m.send(Stage::Main, Purpose::Command, command(plan::command_v(k)), at),
        }
        last_ns = at;
        let (purpose, a) = match plan.action(k) {
            Action::CommandThenDuplicate => (Purpose::Duplicate, Actuation::new(ids.main, k - 1, 0, plan::DUPLICATE_MARKER_V, 0)),
            Action::CommandThenForeignRun => (Purpose::ForeignRun, Actuation::new(ids.foreign(), k + 1, 0, plan::FOREIGN_RUN_MARKER_V, 0)),
            Action::CommandThenForeignVersion => {
                let mut a = Actuation::new(ids.main, k + 1, 0, plan::FOREIGN_VERSION_MARKER_V, 0);
                a.protocol_version = plan::FOREIGN_PROTOCOL_VERSION;
                (Purpose::ForeignVersion, a)
            }
            _ => continue,
        };
        m.send(Stage::Main, purpose, a, at + 1_000);
    }
    let end_ns = last_ns + plan.silence_ns;
    m.end(Stage::Main, ids.main, plan.main_ticks, end_ns);
    let watch_end_ns = end_ns + plan::END_WATCH_PERIODS * T;

    // The process's output: (from, V, the tick it is for, the age of its prediction (0: the
    // actuation's own)), in time order.
    let mut outputs: Vec<(u64, f64, u64, u64)> = vec![(arm_ns, 0.0, 0, 0)];
    let mut valid_ns: Vec<u64> = vec![arm_ns];
    // When the timeout counts from, if not the last actuation's publish (PredictionsPastTimeout).
    let mut timeout_from: Vec<(u64, u64)> = Vec::new();
    let valid_sent: Vec<u64> =
        m.s.sent
            .iter()
            .filter(|a| matches!(a.purpose, Purpose::Command | Purpose::NonFinite | Purpose::BeyondCeiling | Purpose::Predicting))
            .map(|a| a.actuation.published_ns)
            .collect();
    let first_gap = plan.gaps().next().unwrap_or(0);
    let first_non_finite = plan.events.iter().find(|(_, e)| matches!(e, Event::NonFinite(_))).map_or(0, |(k, _)| *k);
    let first_lookahead = plan.events.iter().find(|(_, e)| matches!(e, Event::Lookahead { .. })).map_or(0, |(k, _)| *k);
    for a in m.s.sent.clone().iter().filter(|a| a.stage == Stage::Main) {
        let k = a.actuation.sequence;
        let late = fault == Fault::LateArrivals
            && matches!(a.purpose, Purpose::Command | Purpose::NonFinite | Purpose::Predicting)
            && (k % 29 == 0 || k + 1 == first_gap || k == first_non_finite || k == first_lookahead);
        let at = a.actuation.published_ns + if late { 250_000 } else { DEVICE_NS };
        let v = a.actuation.command_v;
        let mut out = |at: u64, v: f64| outputs.push((at, v, k, 0));
        match a.purpose {
            Purpose::Command | Purpose::Predicting => out(at, v),
            Purpose::NonFinite if fault != Fault::HoldsNonFinite => out(at, 0.0),
            Purpose::BeyondCeiling => match fault {
                Fault::NoCeiling => out(at, v),
                Fault::IgnoresBeyondCeiling => {}
                Fault::SaturatesBelowCeiling => out(at, v.clamp(-8.0, 8.0)),
                _ => out(at, v.clamp(-CEILING_V, CEILING_V)),
            },
            Purpose::Duplicate if fault == Fault::AppliesDuplicates => out(at, v),
            Purpose::ForeignRun | Purpose::ForeignVersion if fault == Fault::AppliesForeign => out(at, v),
            _ => {}
        }
        if a.purpose == Purpose::Predicting && fault != Fault::NoPredictions {
            // Each prediction from its tick's release, until a fresh actuation comes, and (unless
            // broken) never at or past the timeout: ages below ⌊timeout / T⌋, as the contract.
            let published_ns = a.actuation.published_ns;
            let next_ns = valid_sent.iter().copied().find(|&p| p > published_ns).unwrap_or(u64::MAX);
            let mut last_release = None;
            for (age, &p) in (1u64..).zip(a.actuation.predicted()) {
                let release_ns = anchor + (k + age) * T;
                let within = age < TIMEOUT_NS / T && release_ns < published_ns + TIMEOUT_NS;
                if release_ns >= next_ns || (!within && fault != Fault::PredictionsPastTimeout) {
                    break;
                }
                // Not before the actuation that carries it has come.
                let from_ns = if fault == Fault::PredictionsLate { release_ns + T } else { release_ns }.max(at);
                outputs.push((from_ns, p, k + age, age));
                last_release = Some(release_ns);
            }
            if fault == Fault::PredictionsPastTimeout
                && let Some(r) = last_release
            {
                timeout_from.push((published_ns, r));
            }
        }
        if matches!(a.purpose, Purpose::Command | Purpose::NonFinite | Purpose::BeyondCeiling | Purpose::Predicting) {
            valid_ns.push(a.actuation.published_ns);
        }
    }
    // The process takes actuations in publish order: a late one delays those queued behind it.
    for i in 1..outputs.len() {
        outputs[i].0 = outputs[i].0.max(outputs[i - 1].0);
    }
    let output_at = |t: u64| outputs.iter().rev().find(|o| o.0 <= t).map_or(0.0, |o| o.1);
    let output_of = |t: u64| outputs.iter().rev().find(|o| o.0 <= t).copied();
    let near_event = |k: u64| {
        plan.events.iter().any(|&(e, kind)| {
            let silent = if let Event::Lookahead { silent_ticks, .. } = kind { silent_ticks } else { 0 };
            k + 6 >= e && k <= e + silent + 6
        })
    };
    for k in 1.. {
        let mut instant = anchor + k * T - APERTURE_NS;
        if fault == Fault::Grid && k % 2 == 1 {
            instant += 10_000;
        }
        let stop_ns = if fault == Fault::IgnoresEnd { watch_end_ns } else { end_ns };
        if instant >= stop_ns {
            break;
        }
        let read_ns = if fault == Fault::ReadsLate { instant + 30_000 } else { instant };
        let last_valid = valid_ns.iter().copied().filter(|&p| p <= instant).max().unwrap_or(arm_ns);
        let counts_from = timeout_from.iter().find(|f| f.0 == last_valid).map_or(last_valid, |f| f.1);
        let safe_at = counts_from + TIMEOUT_NS + if fault == Fault::LateTimeout { 5 * T } else { 0 };
        let safe = fault != Fault::NoTimeout && instant >= safe_at;
        let mut v = if safe { 0.0 } else { output_at(read_ns) };
        // What was output at the instant: a prediction (and its age), or held.
        let covering = (instant - anchor) / T;
        let applied = match output_of(read_ns) {
            _ if safe || fault == Fault::NoPredictions => 0,
            Some((_, _, tick, _)) if tick < covering => {
                if fault == Fault::UnflaggedHold {
                    0
                } else {
                    SampleFlags::APPLIED_HELD
                }
            }
            Some((_, _, _, age)) if age > 0 => SampleFlags::predicted(if fault == Fault::WrongAge { age + 1 } else { age }),
            _ => 0,
        };
        if fault == Fault::GapToZero && !safe && instant > last_valid + T {
            v = 0.0;
        }
        if let Fault::Stale { every } = fault
            && k % every == 0
            && !near_event(k)
            && !safe
        {
            v = output_at(read_ns - T);
        }
        if fault == Fault::LostSamples && k % 3 == 1 {
            continue;
        }
        let published_ns = match fault {
            Fault::SlowPublish => instant + 150_000,
            Fault::SamplesAhead => instant - 60_000,
            _ => instant + PUBLISH_NS,
        };
        m.sample(Stage::Main, ids.main, k, instant, published_ns, v, applied | if safe { SampleFlags::SAFE_STATE_APPLIED } else { 0 });
    }

    // Join.
    let k0 = plan::JOIN_FIRST_SEQUENCE;
    let join_anchor = watch_end_ns + 3_000_000 - k0 * T;
    for k in k0..k0 + plan::JOIN_TICKS {
        let a = Actuation::new(ids.join, k, join_anchor + k * T, 0.0, ActuationFlags::SAFE_STATE);
        m.send(Stage::Join, Purpose::Join, a, join_anchor + k * T + LATENESS_NS);
        if fault != Fault::NoJoin {
            let instant = join_anchor + (k + 1) * T - APERTURE_NS;
            m.sample(Stage::Join, ids.join, k + 1, instant, instant + PUBLISH_NS, 0.0, 0);
        }
    }
    let join_end_ns = join_anchor + (k0 + plan::JOIN_TICKS) * T + LATENESS_NS;
    m.end(Stage::Join, ids.join, k0 + plan::JOIN_TICKS, join_end_ns);

    // A new ARM.
    let rearm_ns = join_end_ns + plan::END_WATCH_PERIODS * T + 1_000_000;
    m.arm(Stage::Rearm, Purpose::Arm, ids.rearm, 0, rearm_ns);
    if fault != Fault::NoRearm {
        m.answer(Stage::Rearm, ids.rearm, rearm_ns);
    }
    m.end(Stage::Rearm, ids.rearm, 0, rearm_ns + 100_000);

    // LOCKSTEP.
    let lock_ns = rearm_ns + 10_000_000;
    m.arm(Stage::Lockstep, Purpose::LockstepArm, ids.lockstep, ActuationFlags::LOCKSTEP, lock_ns);
    if hardware {
        if fault == Fault::AcceptsLockstep {
            m.answer(Stage::Lockstep, ids.lockstep, lock_ns);
        }
        m.end(Stage::Lockstep, ids.lockstep, 0, lock_ns + plan::REFUSAL_WINDOW_NS);
        let after_ns = lock_ns + plan::REFUSAL_WINDOW_NS + 1_000_000;
        m.arm(Stage::AfterLockstep, Purpose::Arm, ids.after_lockstep, 0, after_ns);
        m.answer(Stage::AfterLockstep, ids.after_lockstep, after_ns);
        m.end(Stage::AfterLockstep, ids.after_lockstep, 0, after_ns + 100_000);
    } else if fault != Fault::NoLockstep {
        m.sample(Stage::Lockstep, ids.lockstep, 0, 0, lock_ns + 10_000, 0.0, 0);
        for k in 0..plan::LOCKSTEP_TICKS {
            let at = lock_ns + 20_000 + k * 10_000;
            let v = plan::command_v(k);
            m.send(Stage::Lockstep, Purpose::Lockstep, Actuation::new(ids.lockstep, k, k * T, v, 0), at);
            m.sample(Stage::Lockstep, ids.lockstep, k + 1, (k + 1) * T, at + PUBLISH_NS, v, 0);
        }
        m.end(Stage::Lockstep, ids.lockstep, plan::LOCKSTEP_TICKS, lock_ns + 20_000 + plan::LOCKSTEP_TICKS * 10_000);
    } else {
        m.end(Stage::Lockstep, ids.lockstep, 0, lock_ns + plan::ARM_TIMEOUT_NS);
    }

    m.s.sent.sort_by_key(|a| a.actuation.published_ns);
    m.s.received.sort_by_key(|r| r.received_ns);
    m.s
}
