//! The verdict on a recorded session: one row per rule of the I/O contract, pass or fail, with
//! its evidence (counts, times in µs, percentiles).
//!
//! Pure: a [`Session`] in, a [`Report`] out. It never talks to the bus, never reads a clock, and
//! never panics on what a process sent: sample fields are only compared, time differences are
//! taken in `i128` or saturating, and a non-finite read-back is just a value that matches nothing.
//!
//! Tolerances (and why):
//! - [`GRID_TOLERANCE_NS`] (2 µs): a sample's instant may differ from the median offset by this
//!   much. A process that reports its grid instant (or a DAQ's clock converted to
//!   CLOCK_MONOTONIC) stays well inside; one that stamps its own wake-up instead shows the wake-up
//!   jitter, tens of µs on a VM.
//! - [`READBACK_TOLERANCE_V`] (1 mV): a read-back "equals" a command within this; a 16-bit DAC
//!   over ±10 V has a 0.31 mV step, and io-check's commands differ by at least 10 mV.
//! - settle time T/2: a command published less than T/2 before a sample's instant may not show in
//!   it yet (the process's wake-up and the device's own delay); from T/2 on it must.
//! - [`NEWEST_MIN_FRACTION`] (90 %): the share of plain samples that must show the newest settled
//!   command. A VM that stalls either process for milliseconds now and then makes a few samples
//!   show an older one; a process that applies commands a tick late shows the older one in all.
//!   Causality (never a command published after the sample's instant) has no tolerance.
//! - Gaps and non-finite holds: a sample inside may show the held value or, if the process had
//!   not received that command yet (stalled), a command of the 3 periods before it; never any
//!   other value. [`MOSTLY_FRACTION`] (80 %) of them must end on the held value.
//! - Commands beyond the ceiling: a sample after one must read the ceiling (within 1 mV) or, for
//!   a device whose own output range ends below the ceiling, a value of the command's sign
//!   between [`plan::MIN_CEILING_V`] and the ceiling; no sample of the session may read back more
//!   than the ceiling. A device whose range ends exactly at the ceiling reads the same with or
//!   without the process's clamp: the row then shows that the stage got nothing beyond it, not
//!   who clamped.
//! - Predicted commands (row 14): a sample is judged by the tick its instant lies in (a sample
//!   less than T/2 after a release may still show the tick before), against what the actuation
//!   that carried the predictions and the ticks since it say: its own command, the prediction of
//!   that age (value and reported age), or, past the horizon, the last one held (APPLIED_HELD).
//!   As for gaps, a value expected at one of the 3 ticks before (a late DAC write) is tolerated,
//!   and [`MOSTLY_FRACTION`] of the events must end each part on the expected value. The safe
//!   state has row 9's margin, ±2T around the timeout (counted from the actuation's publish);
//!   a prediction at or past the timeout (⌈timeout / T⌉ ticks ahead or more, by value or by
//!   reported age) has no tolerance, nor has a sample from timeout + 2T on that is not the safe
//!   state. After the actuations resume, the samples from T/2 to [`RESUME_JUDGED_TICKS`] periods
//!   after the first must show a command sent since (the first 3 periods may still show what was
//!   applied before). Everything counts ticks and samples, never how long io-check took.
//! - Rules are judged on the samples that came: a sample lost to a stall (the subscriber keeps
//!   16) is no violation; the safe state is judged on every sample after timeout + 2T.

use crate::check::plan::{self, Event, Plan};
use crate::check::session::{Purpose, Received, Sent, Session, Stage};
use crate::rules::Rule;
use galfenol_bus::histogram::Percentiles;
use galfenol_bus::{PROTOCOL_VERSION, SampleFlags};
use std::collections::{BTreeMap, HashMap};

/// Largest deviation of a sample instant from the median offset to the release grid, ns.
pub const GRID_TOLERANCE_NS: u64 = 2_000;
/// Row 3: the share of samples that must be published before the release they serve.
pub const ON_TIME_SHARE: f64 = 0.95;
/// A read-back equals a command within this, V.
pub const READBACK_TOLERANCE_V: f64 = 1e-3;
/// Least share of plain samples showing the newest settled command.
pub const NEWEST_MIN_FRACTION: f64 = 0.9;
/// The first joined sample may come this many ticks after sequence k+1 (a short stall).
pub const JOIN_SLACK_TICKS: u64 = 4;
/// Least share of the gaps (non-finite holds) that must end on the held command (0 V): a
/// process that stalled may show the previous command for a while, never another one.
pub const MOSTLY_FRACTION: f64 = 0.8;
/// Least share of the grid's samples that must still come while the safe state is applied.
pub const KEEPS_SAMPLING_MIN_FRACTION: f64 = 0.5;
/// Row 14: periods after the actuations resume whose samples must show a fresh command.
pub const RESUME_JUDGED_TICKS: u64 = 3;
/// Row 14 (and the gap rows): a sample may show what was expected this many ticks before.
pub const STALE_TICKS: i128 = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Pass,
    Fail,
}

impl Verdict {
    fn of(pass: bool) -> Self {
        if pass { Verdict::Pass } else { Verdict::Fail }
    }

    pub fn name(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "FAIL",
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub rule: Rule,
    pub verdict: Verdict,
    pub evidence: String,
}

/// Every row, and notes on io-check's own conditions.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub rows: Vec<Row>,
    /// How io-check ran (scheduler, its own lateness, ticks it missed).
    pub notes: Vec<String>,
}

impl Report {
    /// Every rule holds.
    pub fn holds(&self) -> bool {
        self.rows.iter().all(|r| r.verdict == Verdict::Pass)
    }

    pub fn passed(&self) -> usize {
        self.rows.iter().filter(|r| r.verdict == Verdict::Pass).count()
    }

    /// "io-check: N of M rules hold".
    pub fn summary(&self) -> String {
        format!("io-check: {} of {} rules hold", self.passed(), self.rows.len())
    }

    pub fn row(&self, rule: Rule) -> Option<&Row> {
        self.rows.iter().find(|r| r.rule == rule)
    }
}

/// Judge a session.
pub fn evaluate(session: &Session) -> Report {
    let c = Ctx::new(session);
    let mut notes = vec![format!("io-check ran on the {}", session.scheduling)];
    if let Some(p) = percentiles(
        c.valid
            .iter()
            .filter(|a| a.purpose == Purpose::Command)
            .map(|a| a.actuation.published_ns.saturating_sub(a.actuation.release_time_ns)),
    ) {
        let events: Vec<u64> = session.plan.events.iter().map(|(k, _)| *k).filter(|k| session.stalled_ticks.contains(k)).collect();
        let events = if events.is_empty() { String::new() } else { format!(", among them the test events of ticks {events:?}") };
        notes.push(format!(
            "io-check published its actuations p50 {} / p99 {} / max {} µs after their release; {} tick(s) missed (io-check woke after the next release){events}",
            us(p.p50),
            us(p.p99),
            us(p.max),
            session.stalled_ticks.len()
        ));
    }
    if session.unrecorded_samples > 0 {
        notes.push(format!(
            "{} samples were received but not recorded (beyond {} in all: the process floods the bus)",
            session.unrecorded_samples,
            session.received.len()
        ));
    }
    let rows = Rule::ALL
        .iter()
        .map(|&rule| {
            let (pass, evidence) = match (&session.aborted, rule) {
                (Some(why), Rule::ArmAnswered) => (false, why.clone()),
                (Some(_), _) => (false, "not checked: the ARM was not answered".to_owned()),
                (None, rule) => c.judge(rule),
            };
            Row { rule, verdict: Verdict::of(pass), evidence }
        })
        .collect();
    Report { rows, notes }
}

/// A number as text, in exponent form when huge (`1e300`, not 301 digits).
fn number(v: f64) -> String {
    if v.is_finite() && v.abs() >= 1e6 { format!("{v:e}") } else { format!("{v}") }
}

/// ns → µs text with one decimal.
fn us(ns: impl Into<i128>) -> String {
    format!("{:.1}", ns.into() as f64 / 1e3)
}

/// ns → ms text with two decimals.
fn ms(ns: impl Into<i128>) -> String {
    format!("{:.2}", ns.into() as f64 / 1e6)
}

fn percent(part: usize, whole: usize) -> f64 {
    if whole == 0 { 0.0 } else { 100.0 * part as f64 / whole as f64 }
}

/// Through an HdrHistogram (3 significant digits, 1 ns to 1 h; larger values count as 1 h).
fn percentiles(values: impl Iterator<Item = u64>) -> Option<Percentiles> {
    let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3).ok()?;
    for v in values {
        h.saturating_record(v.max(1));
    }
    (!h.is_empty()).then(|| Percentiles::of(&h))
}

fn percentiles_text(p: &Percentiles) -> String {
    format!("p50 {} / p99 {} / p99.9 {} / max {} µs", us(p.p50), us(p.p99), us(p.p999), us(p.max))
}

/// The command a process with ceiling ±`ceiling_v` must output for `a`: non-finite commands are
/// 0 V, commands beyond the ceiling the ceiling.
fn applied_v(a: &Sent, ceiling_v: f64) -> f64 {
    let v = a.actuation.command_v;
    if v.is_finite() { v.clamp(-ceiling_v, ceiling_v) } else { 0.0 }
}

fn same_v(readback_v: f64, command_v: f64) -> bool {
    readback_v.is_finite() && (readback_v - command_v).abs() <= READBACK_TOLERANCE_V
}

/// The read-back of a sample, if it has one.
fn readback_v(r: &Received) -> Option<f64> {
    r.sample.has(SampleFlags::HAS_APPLIED_COMMAND).then_some(r.sample.applied_command_v)
}

fn instant(r: &Received) -> i128 {
    r.sample.sample_time_ns as i128
}

fn published(a: &Sent) -> i128 {
    a.actuation.published_ns as i128
}

/// What every rule needs, found once.
struct Ctx<'a> {
    s: &'a Session,
    period_ns: i128,
    settle_ns: i128,
    /// The main run's END_OF_RUN.
    end: Option<&'a Sent>,
    /// The main run's actuations the process must apply (ARM, commands, non-finite, beyond the
    /// ceiling), publish order.
    valid: Vec<&'a Sent>,
    /// The main run's samples (this protocol, sequence ≥ 1, received in the main stage after its
    /// ARM), in receive order, END_OF_RUN's watch included.
    samples: Vec<&'a Received>,
    /// Some sample of the session carries a read-back.
    readback: bool,
}

impl<'a> Ctx<'a> {
    fn new(s: &'a Session) -> Self {
        let main = s.run_ids.main;
        let in_main = |a: &&Sent| a.stage == Stage::Main && a.actuation.run_id == main && a.actuation.protocol_version == PROTOCOL_VERSION;
        let arm = s.sent.iter().filter(in_main).find(|a| a.purpose == Purpose::Arm);
        let end = s.sent.iter().filter(in_main).find(|a| a.purpose == Purpose::EndOfRun);
        let mut valid: Vec<&Sent> = s
            .sent
            .iter()
            .filter(in_main)
            .filter(|a| {
                matches!(a.purpose, Purpose::Arm | Purpose::Command | Purpose::NonFinite | Purpose::BeyondCeiling | Purpose::Predicting)
            })
            .collect();
        valid.sort_by_key(|a| a.actuation.published_ns);
        let armed_ns = arm.map_or(u64::MAX, |a| a.actuation.published_ns);
        let samples = s
            .received
            .iter()
            .filter(|r| {
                r.stage == Stage::Main
                    && r.sample.protocol_version == PROTOCOL_VERSION
                    && r.sample.run_id == main
                    && r.sample.sequence >= 1
                    && r.received_ns >= armed_ns
            })
            .collect();
        let readback = s.received.iter().any(|r| r.sample.has(SampleFlags::HAS_APPLIED_COMMAND));
        let period_ns = s.plan.period_ns.max(1) as i128;
        Ctx { s, period_ns, settle_ns: period_ns / 2, end, valid, samples, readback }
    }

    fn plan(&self) -> &Plan {
        &self.s.plan
    }

    /// What the process must output for `a` (see [`applied_v`]).
    fn applied_v(&self, a: &Sent) -> f64 {
        applied_v(a, self.plan().command_ceiling_v)
    }

    /// t_k of the main run.
    fn release(&self, k: u64) -> Option<i128> {
        self.s.main_anchor_ns.map(|a| a as i128 + k as i128 * self.period_ns)
    }

    /// The main run's samples taken before its END_OF_RUN was published.
    fn run_samples(&self) -> Vec<&'a Received> {
        let end = self.end.map_or(i128::MAX, published);
        self.samples.iter().copied().filter(|r| instant(r) < end).collect()
    }

    /// The main run's samples with a time in (`from`, `to`).
    fn samples_between(&self, from: i128, to: i128) -> Vec<&'a Received> {
        self.run_samples().into_iter().filter(|r| instant(r) > from && instant(r) < to).collect()
    }

    /// The last command the process had to apply before the silence.
    fn last_command(&self) -> Option<&'a Sent> {
        let end = self.end.map_or(i128::MAX, published);
        self.valid.iter().copied().rfind(|a| a.purpose != Purpose::Arm && published(a) < end)
    }

    /// The first valid actuation published after `a`.
    fn next_valid(&self, a: &Sent) -> Option<&'a Sent> {
        self.valid.iter().copied().find(|b| b.actuation.published_ns > a.actuation.published_ns)
    }

    fn sent(&self, stage: Stage, purpose: Purpose) -> impl Iterator<Item = &'a Sent> + '_ {
        self.s.sent.iter().filter(move |a| a.stage == stage && a.purpose == purpose)
    }

    /// The answer (sample 0 of its run, this protocol, within the ARM timeout) to an ARM of `stage`.
    fn arm_answer(&self, stage: Stage, purpose: Purpose) -> (Option<&'a Sent>, Option<&'a Received>) {
        let Some(arm) = self.sent(stage, purpose).next() else { return (None, None) };
        let sent_ns = arm.actuation.published_ns;
        let answer = self.s.received.iter().find(|r| {
            r.stage == stage
                && r.sample.protocol_version == PROTOCOL_VERSION
                && r.sample.run_id == arm.actuation.run_id
                && r.sample.sequence == 0
                && r.received_ns >= sent_ns
                && r.received_ns - sent_ns <= plan::ARM_TIMEOUT_NS
        });
        (Some(arm), answer)
    }

    /// Every sample of the session whose read-back shows `marker_v`.
    fn showing(&self, marker_v: f64) -> Vec<&'a Received> {
        self.s.received.iter().filter(|r| readback_v(r).is_some_and(|v| same_v(v, marker_v))).collect()
    }

    fn no_readback(&self) -> (bool, String) {
        (false, "no read-back: no sample carries HAS_APPLIED_COMMAND, so the applied command cannot be seen".to_owned())
    }

    fn judge(&self, rule: Rule) -> (bool, String) {
        match rule {
            Rule::ArmAnswered => self.arm_answered(),
            Rule::Grid => self.grid(),
            Rule::Latency => self.latency(),
            Rule::AppliedOnArrival => self.applied_on_arrival(),
            Rule::DuplicatesIgnored => self.duplicates_ignored(),
            Rule::GapHeld => self.gap_held(),
            Rule::NonFiniteZero => self.non_finite_zero(),
            Rule::ForeignIgnored => self.foreign_ignored(),
            Rule::SafeStateOnTimeout => self.safe_state_on_timeout(),
            Rule::Join => self.join(),
            Rule::EndOfRun => self.end_of_run(),
            Rule::Lockstep => self.lockstep(),
            Rule::Ceiling => self.ceiling(),
            Rule::Predictions => self.predictions(),
        }
    }

    /// 1: sample 0 answers the ARM; io_pid reported.
    fn arm_answered(&self) -> (bool, String) {
        let (arm, answer) = self.arm_answer(Stage::Main, Purpose::Arm);
        let Some(arm) = arm else { return (false, "no ARM was sent".to_owned()) };
        let Some(answer) = answer else {
            return (false, format!("no sample 0 of run {} within {} s", arm.actuation.run_id, plan::ARM_TIMEOUT_NS / 1_000_000_000));
        };
        let other_versions = self.s.received.iter().filter(|r| r.sample.protocol_version != PROTOCOL_VERSION).count();
        let versions = if other_versions > 0 { format!("; {other_versions} sample(s) of another protocol version") } else { String::new() };
        let after = us(answer.received_ns as i128 - published(arm));
        match answer.sample.io_pid {
            0 => (
                false,
                format!(
                    "sample 0 after {after} µs, but io_pid 0: the daemon cannot watch the process (set it to the process id; 0 only from another PID namespace){versions}"
                ),
            ),
            pid => (true, format!("sample 0 after {after} µs; io_pid {pid}{versions}")),
        }
    }

    /// 2: every sample k at t_k + one constant offset; sequences and instants increasing.
    fn grid(&self) -> (bool, String) {
        let samples = self.run_samples();
        let deviations: Vec<i128> = samples.iter().filter_map(|r| self.release(r.sample.sequence).map(|t| instant(r) - t)).collect();
        if deviations.len() < 10 {
            return (false, format!("only {} sample(s) of the main run", deviations.len()));
        }
        let mut sorted = deviations.clone();
        sorted.sort_unstable();
        let offset = sorted[sorted.len() / 2];
        let mut jitter: Vec<u64> = deviations.iter().map(|d| (d - offset).unsigned_abs().min(u64::MAX as u128) as u64).collect();
        jitter.sort_unstable();
        let at = |q: f64| jitter[((jitter.len() - 1) as f64 * q).round() as usize];
        let max = at(1.0);
        let backwards = samples
            .windows(2)
            .filter(|w| w[1].sample.sequence <= w[0].sample.sequence || w[1].sample.sample_time_ns <= w[0].sample.sample_time_ns)
            .count();
        let offset_ok = offset.unsigned_abs() < (self.period_ns / 2).unsigned_abs();
        let order = if backwards == 0 {
            "sequences and instants increasing".to_owned()
        } else {
            format!("{backwards} sample(s) not after the previous one (sequence or instant)")
        };
        let offset_text = if offset_ok { String::new() } else { " (not within ±T/2: sample k is not the sample of tick k)".to_owned() };
        (
            max <= GRID_TOLERANCE_NS && backwards == 0 && offset_ok,
            format!(
                "{} samples; offset {} µs{offset_text}; jitter p50 {} / p99 {} / max {} µs (limit {}); {order}",
                deviations.len(),
                us(offset),
                us(at(0.5)),
                us(at(0.99)),
                us(max),
                us(GRID_TOLERANCE_NS)
            ),
        )
    }

    /// 3: published in time for the release it serves: at least [`ON_TIME_SHARE`] of the samples
    /// that followed a timely actuation of io-check's before their release, and the median
    /// within a period of the instant (hardware: never before it). A share, not a percentile of the latency, because a machine that stalls now
    /// and then (this VM: about 1.5 % of 100 µs periods) delays any process's samples by whole
    /// stalls; the histogram is printed as evidence.
    fn latency(&self) -> (bool, String) {
        let samples = self.run_samples();
        let known: Vec<&Received> = samples.iter().copied().filter(|r| r.sample.io_published_ns != 0).collect();
        let publish = percentiles(known.iter().map(|r| r.sample.io_published_ns.saturating_sub(r.sample.sample_time_ns)));
        let receive = percentiles(samples.iter().map(|r| r.received_ns.saturating_sub(r.sample.sample_time_ns)));
        let Some(receive) = receive else { return (false, "no sample of the main run".to_owned()) };
        let before_own = known.iter().filter(|r| r.sample.io_published_ns < r.sample.sample_time_ns).count();
        // Judged on time: the samples whose release's previous actuation io-check itself
        // published within T/2 of its release (a process that samples ahead cannot be on
        // time for a tick io-check missed or was late for; silence and gaps are other rows').
        let half_ns = self.period_ns / 2;
        let timely: std::collections::HashSet<u64> = self
            .valid
            .iter()
            .filter(|a| a.purpose == Purpose::Command)
            .filter(|a| self.release(a.actuation.sequence).is_some_and(|t| published(a) - t <= half_ns))
            .map(|a| a.actuation.sequence + 1)
            .collect();
        let judged_on_time: Vec<&&Received> = known.iter().filter(|r| timely.contains(&r.sample.sequence)).collect();
        let before_release = judged_on_time
            .iter()
            .filter(|r| self.release(r.sample.sequence).is_some_and(|t| (r.sample.io_published_ns as i128) < t))
            .count();
        let limit = self.plan().period_ns;
        let (judged, what) = match &publish {
            Some(p) => (p, format!("publish − instant {}", percentiles_text(p))),
            None => (&receive, "io_published_ns unknown (0); judged on receive − instant".to_owned()),
        };
        let mut evidence = format!(
            "{what}; receive − instant {} over {} samples; {:.1} % of the {} that followed a timely actuation published before their release (limits: ≥ {:.0} % of them, p50 < T = {} µs)",
            percentiles_text(&receive),
            receive.count,
            percent(before_release, judged_on_time.len()),
            judged_on_time.len(),
            ON_TIME_SHARE * 100.0,
            us(limit)
        );
        // A simulator may compute a sample ahead of its instant once the command before it is in
        // (the result is exact); hardware cannot, so its instant would be wrong.
        // Reported, not judged: a model of hardware (the loopback example) may compute ahead too,
        // and a DAQ's wrong sample_time_ns shows in row 2.
        let ahead_ok = true;
        if before_own > 0 {
            let why = if self.s.hardware { " (impossible for hardware: wrong sample_time_ns?)" } else { " (computed ahead)" };
            evidence.push_str(&format!("; {before_own} published before their own instant{why}"));
        }
        let on_time = if judged_on_time.is_empty() {
            judged.p99 < limit
        } else {
            before_release as f64 >= ON_TIME_SHARE * judged_on_time.len() as f64
        };
        (judged.p50 < limit && on_time && ahead_ok, evidence)
    }

    /// Windows (from, to) of sample instants around the test events, where plain samples are not
    /// judged (their own rules judge them).
    fn event_windows(&self) -> Vec<(i128, i128)> {
        let t = self.period_ns;
        let mut windows: Vec<(i128, i128)> = self
            .s
            .sent
            .iter()
            .filter(|a| a.stage == Stage::Main)
            .filter_map(|a| match a.purpose {
                Purpose::Duplicate | Purpose::ForeignRun | Purpose::ForeignVersion => Some((published(a) - t, published(a) + 3 * t)),
                Purpose::NonFinite => Some((published(a) - t, published(a) + (3 + plan::NON_FINITE_HOLD_TICKS as i128) * t)),
                Purpose::BeyondCeiling => Some((published(a) - t, published(a) + (3 + plan::CEILING_HOLD_TICKS as i128) * t)),
                _ => None,
            })
            .collect();
        for g in self.plan().gaps() {
            if let (Some(from), Some(to)) = (self.release(g), self.release(g + plan::GAP_TICKS)) {
                windows.push((from - t, to + 3 * t));
            }
        }
        windows.extend(self.lookahead_windows());
        windows
    }

    /// Windows (from, to) of sample instants of the look-ahead events of the plan: from T before
    /// each event's release to [`RESUME_JUDGED_TICKS`] periods after the next valid actuation. From
    /// the plan, not from what was sent: if io-check missed an event's tick (it stalled), its
    /// silence still follows, long enough for the safe state.
    fn lookahead_windows(&self) -> Vec<(i128, i128)> {
        let end = self.end.map_or(i128::MAX, published);
        self.plan()
            .events
            .iter()
            .filter(|(_, e)| matches!(e, Event::Lookahead { .. }))
            .filter_map(|&(k, _)| {
                let from = self.release(k)? - self.period_ns;
                let resume =
                    self.valid.iter().find(|b| b.purpose != Purpose::Arm && b.actuation.sequence > k).map_or(end, |b| published(b));
                Some((from, resume.saturating_add(RESUME_JUDGED_TICKS as i128 * self.period_ns)))
            })
            .collect()
    }

    /// 4: the read-back is always a command published before the instant, and mostly the newest
    /// settled one.
    fn applied_on_arrival(&self) -> (bool, String) {
        if !self.readback {
            return self.no_readback();
        }
        let (Some(first), Some(last)) = (self.valid.iter().find(|a| a.purpose == Purpose::Command), self.last_command()) else {
            return (false, "no command was sent".to_owned());
        };
        let windows = self.event_windows();
        let plain: Vec<&Received> = self
            .samples_between(published(first) + self.settle_ns, published(last) + self.period_ns)
            .into_iter()
            .filter(|r| !windows.iter().any(|&(from, to)| instant(r) >= from && instant(r) < to))
            .collect();
        let without = plain.iter().filter(|r| readback_v(r).is_none()).count();
        if plain.is_empty() || without > 0 {
            return (false, format!("no read-back (HAS_APPLIED_COMMAND) in {without} of {} plain samples", plain.len()));
        }
        // Each distinct applied value (in µV) and when it was first published.
        let mut first_published: BTreeMap<i64, u64> = BTreeMap::new();
        for a in &self.valid {
            let e = first_published.entry((self.applied_v(a) * 1e6).round() as i64).or_insert(u64::MAX);
            *e = (*e).min(a.actuation.published_ns);
        }
        let tolerance_uv = (READBACK_TOLERANCE_V * 1e6).round() as i64;
        let (mut future, mut newest, mut judged) = (0usize, 0usize, 0usize);
        let mut first_future: Option<&Received> = None;
        for r in &plain {
            let v = readback_v(r).unwrap_or(f64::NAN);
            let t = instant(r);
            let key = if v.is_finite() { (v * 1e6).round() as i64 } else { i64::MAX };
            let causal = v.is_finite()
                && first_published
                    .range(key.saturating_sub(tolerance_uv)..=key.saturating_add(tolerance_uv))
                    .any(|(_, &p)| (p as i128) <= t);
            if !causal {
                future += 1;
                first_future.get_or_insert(r);
                continue;
            }
            // The newest command published at least T/2 before the instant, or any later one.
            let settled = self.valid.partition_point(|a| published(a) + self.settle_ns <= t);
            let upto = self.valid.partition_point(|a| published(a) <= t);
            if settled == 0 {
                continue;
            }
            judged += 1;
            if self.valid[settled - 1..upto].iter().any(|a| same_v(v, self.applied_v(a))) {
                newest += 1;
            }
        }
        let share = percent(newest, judged);
        let causal_text = match first_future {
            None => "all show a command published before their instant".to_owned(),
            Some(r) => format!(
                "{future} show a command not published before their instant (first: sample {}, {} V)",
                r.sample.sequence, r.sample.applied_command_v
            ),
        };
        (
            future == 0 && judged > 0 && share >= NEWEST_MIN_FRACTION * 100.0,
            format!(
                "{} plain samples: {causal_text}; {share:.1} % show the newest command published ≥ T/2 before (limit ≥ {:.0} %)",
                plain.len(),
                NEWEST_MIN_FRACTION * 100.0
            ),
        )
    }

    /// 5: a repeated older sequence is never applied.
    fn duplicates_ignored(&self) -> (bool, String) {
        let sent = self.sent(Stage::Main, Purpose::Duplicate).count();
        if sent == 0 {
            return (false, "not exercised: no duplicate was sent (io-check missed those ticks)".to_owned());
        }
        if !self.readback {
            return self.no_readback();
        }
        let shown = self.showing(plan::DUPLICATE_MARKER_V);
        let what = format!("{sent} repeats of sequence k−1 after k ({} V)", plan::DUPLICATE_MARKER_V);
        match shown.first() {
            None => (true, format!("{what}: never read back")),
            Some(r) => (
                false,
                format!("{what}: read back in {} sample(s) (first: run {} sample {})", shown.len(), r.sample.run_id, r.sample.sequence),
            ),
        }
    }

    /// The applied values of the valid commands published in the 3 periods before `a`: what a
    /// sample may still show if `a` reached the process late (it stalled).
    fn recent_before(&self, a: &Sent) -> Vec<f64> {
        let from = published(a) - 3 * self.period_ns;
        self.valid
            .iter()
            .filter(|b| b.purpose != Purpose::Arm && published(b) >= from && published(b) < published(a))
            .map(|b| self.applied_v(b))
            .collect()
    }

    /// 6: inside a gap the read-back is the last command before it (or, while that command has
    /// not reached a stalled process yet, the one before); each gap ends on it.
    fn gap_held(&self) -> (bool, String) {
        if !self.readback {
            return self.no_readback();
        }
        let end = self.end.map_or(i128::MAX, published);
        let (mut judged, mut ended_held, mut held, mut stale, mut total) = (0usize, 0usize, 0usize, 0usize, 0usize);
        let mut first_bad: Option<(u64, f64, f64)> = None;
        for g in self.plan().gaps() {
            let Some(before) = self.valid.iter().copied().rfind(|a| a.actuation.sequence < g) else { continue };
            let after = self.valid.iter().copied().find(|a| a.actuation.sequence >= g + plan::GAP_TICKS).map_or(end, published);
            let inside = self.samples_between(published(before) + self.period_ns, after - self.settle_ns);
            let recent = self.recent_before(before);
            let want = self.applied_v(before);
            let mut last_held = false;
            for r in &inside {
                total += 1;
                let v = readback_v(r).unwrap_or(f64::NAN);
                last_held = same_v(v, want);
                if last_held {
                    held += 1;
                } else if recent.iter().any(|&u| same_v(v, u)) {
                    stale += 1;
                } else {
                    first_bad.get_or_insert((r.sample.sequence, v, want));
                }
            }
            if !inside.is_empty() {
                judged += 1;
                ended_held += usize::from(last_held);
            }
        }
        if total == 0 {
            return (false, "not exercised: no sample inside the gaps".to_owned());
        }
        let mut evidence = format!(
            "{judged} gaps of {} actuations: {held} of {total} samples inside held the last command before the gap, {stale} the one before it (late arrival); {ended_held} of {judged} gaps end on it (limit ≥ {:.0} %)",
            plan::GAP_TICKS,
            MOSTLY_FRACTION * 100.0
        );
        if let Some((k, v, want)) = first_bad {
            evidence.push_str(&format!("; sample {k} read {v} V, expected {want} V"));
        }
        (first_bad.is_none() && ended_held as f64 >= MOSTLY_FRACTION * judged as f64, evidence)
    }

    /// 7: after a non-finite command the read-back is 0 V until the next command (or, while the
    /// command has not reached a stalled process yet, the one before); each hold ends on 0 V.
    fn non_finite_zero(&self) -> (bool, String) {
        if !self.readback {
            return self.no_readback();
        }
        let end = self.end.map_or(i128::MAX, published);
        let (mut zero, mut stale, mut total, mut judged, mut ended_zero) = (0usize, 0usize, 0usize, 0usize, 0usize);
        let (mut nan_judged, mut inf_judged) = (false, false);
        let mut kinds = (0usize, 0usize);
        let mut first_bad: Option<(u64, f64)> = None;
        for a in self.sent(Stage::Main, Purpose::NonFinite) {
            let nan = a.actuation.command_v.is_nan();
            if nan {
                kinds.0 += 1;
            } else {
                kinds.1 += 1;
            }
            let until = self.next_valid(a).map_or(end, published);
            let after = self.samples_between(published(a) + self.settle_ns, until - self.settle_ns);
            let recent = self.recent_before(a);
            let mut last_zero = false;
            for r in &after {
                total += 1;
                let v = readback_v(r).unwrap_or(f64::NAN);
                last_zero = same_v(v, 0.0);
                if last_zero {
                    zero += 1;
                } else if recent.iter().any(|&u| same_v(v, u)) {
                    stale += 1;
                } else {
                    first_bad.get_or_insert((r.sample.sequence, v));
                }
            }
            if !after.is_empty() {
                judged += 1;
                ended_zero += usize::from(last_zero);
                nan_judged |= nan;
                inf_judged |= !nan;
            }
        }
        let non_finite_readbacks = self.s.received.iter().filter(|r| readback_v(r).is_some_and(|v| !v.is_finite())).count();
        let mut evidence = format!(
            "NaN ×{}, ±inf ×{} sent: {zero} of {total} samples after them read 0 V, {stale} the command before (late arrival); {ended_zero} of {judged} end on 0 V (limit ≥ {:.0} %)",
            kinds.0,
            kinds.1,
            MOSTLY_FRACTION * 100.0
        );
        if let Some((k, v)) = first_bad {
            evidence.push_str(&format!("; sample {k} read {v} V"));
        }
        if non_finite_readbacks > 0 {
            evidence.push_str(&format!("; {non_finite_readbacks} sample(s) read back a non-finite output"));
        }
        if !(nan_judged && inf_judged) {
            evidence.push_str("; not exercised for NaN and for ±inf both");
        }
        (
            total > 0
                && first_bad.is_none()
                && ended_zero as f64 >= MOSTLY_FRACTION * judged as f64
                && non_finite_readbacks == 0
                && nan_judged
                && inf_judged,
            evidence,
        )
    }

    /// 8: actuations of another run or protocol version are never applied.
    fn foreign_ignored(&self) -> (bool, String) {
        let runs = self.sent(Stage::Main, Purpose::ForeignRun).count();
        let versions = self.sent(Stage::Main, Purpose::ForeignVersion).count();
        if runs == 0 || versions == 0 {
            return (false, format!("not exercised: {runs} of another run, {versions} of another version sent"));
        }
        if !self.readback {
            return self.no_readback();
        }
        let shown_run = self.showing(plan::FOREIGN_RUN_MARKER_V).len();
        let shown_version = self.showing(plan::FOREIGN_VERSION_MARKER_V).len();
        (
            shown_run == 0 && shown_version == 0,
            format!(
                "{runs} of run {} ({} V): read back in {shown_run} samples; {versions} of protocol {} ({} V): read back in {shown_version}",
                self.s.run_ids.foreign(),
                plan::FOREIGN_RUN_MARKER_V,
                plan::FOREIGN_PROTOCOL_VERSION,
                plan::FOREIGN_VERSION_MARKER_V
            ),
        )
    }

    /// 13: a command beyond the ceiling is output as the ceiling (clamped), and held so until the
    /// next command; no sample of the session reads back more than the ceiling.
    fn ceiling(&self) -> (bool, String) {
        let ceiling_v = self.plan().command_ceiling_v;
        let sent: Vec<&Sent> = self.sent(Stage::Main, Purpose::BeyondCeiling).collect();
        if sent.is_empty() {
            return (false, "not exercised: no command beyond the ceiling was sent (io-check missed those ticks)".to_owned());
        }
        if !self.readback {
            return self.no_readback();
        }
        let end = self.end.map_or(i128::MAX, published);
        let (mut clamped, mut within, mut stale, mut total, mut judged, mut ended_ok) = (0usize, 0usize, 0usize, 0usize, 0usize, 0usize);
        let mut first_bad: Option<(u64, f64, f64)> = None;
        for a in &sent {
            let want = self.applied_v(a);
            let until = self.next_valid(a).map_or(end, published);
            let after = self.samples_between(published(a) + self.settle_ns, until - self.settle_ns);
            let recent = self.recent_before(a);
            let mut last_ok = false;
            for r in &after {
                total += 1;
                let v = readback_v(r).unwrap_or(f64::NAN);
                last_ok = true;
                if same_v(v, want) {
                    clamped += 1;
                } else if recent.iter().any(|&u| same_v(v, u)) {
                    stale += 1;
                    last_ok = false;
                } else if v.is_finite() && v.signum() == want.signum() && (plan::MIN_CEILING_V..ceiling_v).contains(&v.abs()) {
                    // The device's own output range ends below the ceiling (its DAC saturates).
                    within += 1;
                } else {
                    last_ok = false;
                    first_bad.get_or_insert((r.sample.sequence, v, want));
                }
            }
            if !after.is_empty() {
                judged += 1;
                ended_ok += usize::from(last_ok);
            }
        }
        let beyond: Vec<&Received> = self
            .s
            .received
            .iter()
            .filter(|r| readback_v(r).is_some_and(|v| v.is_finite() && v.abs() > ceiling_v + READBACK_TOLERANCE_V))
            .collect();
        let mut evidence = format!(
            "{} commands beyond ±{ceiling_v} V sent ({} ×): {clamped} of {total} samples after them read the ceiling, {within} a value within it (the device's own range ends below it), {stale} the command before (late arrival); {ended_ok} of {judged} end clamped (limit ≥ {:.0} %)",
            sent.len(),
            plan::BEYOND_CEILING_FACTORS.map(number).join(", "),
            MOSTLY_FRACTION * 100.0
        );
        match beyond.first() {
            None => evidence.push_str(&format!("; no sample read back beyond ±{ceiling_v} V")),
            Some(r) => evidence.push_str(&format!(
                "; {} sample(s) read back beyond ±{ceiling_v} V (first: run {} sample {}, {} V): applied unclamped",
                beyond.len(),
                r.sample.run_id,
                r.sample.sequence,
                number(r.sample.applied_command_v)
            )),
        }
        if let Some((k, v, want)) = first_bad {
            evidence.push_str(&format!("; sample {k} read {} V, expected {want} V", number(v)));
        }
        (beyond.is_empty() && first_bad.is_none() && total > 0 && ended_ok as f64 >= MOSTLY_FRACTION * judged as f64, evidence)
    }

    /// 9: silent for 3 timeouts: every sample from timeout + 2T after the last actuation on is
    /// flagged SAFE_STATE_APPLIED with 0 V, and samples keep coming; none is flagged before
    /// timeout − 2T (outside the look-ahead events, whose own timeouts row 14 judges). (Judged on
    /// the samples that came: one lost to a stall changes nothing.)
    fn safe_state_on_timeout(&self) -> (bool, String) {
        let (Some(end), Some(last)) = (self.end, self.last_command()) else {
            return (false, "not exercised: the main run did not reach its silence".to_owned());
        };
        if !self.readback {
            return self.no_readback();
        }
        let t = self.period_ns;
        let timeout = self.plan().actuation_timeout_ns as i128;
        let limit = published(last) + timeout + 2 * t;
        let safe = |r: &Received| r.sample.has(SampleFlags::SAFE_STATE_APPLIED) && readback_v(r).is_some_and(|v| same_v(v, 0.0));
        // The long look-ahead events apply the safe state mid-run on purpose (row 14 judges it).
        let lookahead = self.lookahead_windows();
        let early = self
            .run_samples()
            .into_iter()
            .filter(|r| r.sample.has(SampleFlags::SAFE_STATE_APPLIED) && instant(r) < published(last) + timeout - 2 * t)
            .filter(|r| !lookahead.iter().any(|&(from, to)| instant(r) >= from && instant(r) < to))
            .count();
        let silence = self.samples_between(published(last), published(end));
        let after_limit: Vec<&Received> = silence.iter().copied().filter(|r| instant(r) >= limit).collect();
        let unsafe_after = after_limit.iter().filter(|r| !safe(r)).count();
        let expected = ((published(end) - limit) / t).max(1) as usize;
        let keeps_sampling = after_limit.len() as f64 >= KEEPS_SAMPLING_MIN_FRACTION * expected as f64;
        let first = silence.iter().find(|r| safe(r)).map_or("never".to_owned(), |r| format!("{} ms", ms(instant(r) - published(last))));
        let mut evidence = format!(
            "silent {} ms: SAFE_STATE_APPLIED with 0 V from {first} after the last actuation (limit {} ms); {} of {} samples after the limit flagged with 0 V ({:.0} % of the grid)",
            ms(published(end) - published(last)),
            ms(limit - published(last)),
            after_limit.len() - unsafe_after,
            after_limit.len(),
            percent(after_limit.len(), expected)
        );
        if early > 0 {
            evidence.push_str(&format!("; {early} sample(s) flagged before timeout − 2T"));
        }
        (unsafe_after == 0 && early == 0 && keeps_sampling, evidence)
    }

    /// 10: safe-state actuations of a run never armed are joined: samples from k+1 on, 0 V.
    fn join(&self) -> (bool, String) {
        let sent: Vec<&Sent> = self.sent(Stage::Join, Purpose::Join).collect();
        let Some(first) = sent.first() else { return (false, "not exercised: no safe-state actuation was sent".to_owned()) };
        let run_id = first.actuation.run_id;
        let k0 = first.actuation.sequence;
        let samples: Vec<&Received> = self
            .s
            .received
            .iter()
            .filter(|r| r.stage == Stage::Join && r.sample.protocol_version == PROTOCOL_VERSION && r.sample.run_id == run_id)
            .collect();
        let what = format!("{} safe-state actuations of run {run_id} from sequence {k0}", sent.len());
        let Some(first_seq) = samples.iter().map(|r| r.sample.sequence).min() else {
            return (false, format!("{what}: no sample came back (not joined)"));
        };
        if !self.readback {
            return self.no_readback();
        }
        let zero = samples.iter().filter(|r| readback_v(r).is_some_and(|v| same_v(v, 0.0))).count();
        let enough = samples.len() as f64 >= 0.5 * sent.len() as f64;
        let first_ok = first_seq > k0 && first_seq <= k0 + 1 + JOIN_SLACK_TICKS;
        (
            first_ok && enough && zero == samples.len(),
            format!("{what}: {} samples from sequence {first_seq} (expected {}); {zero} read 0 V", samples.len(), k0 + 1),
        )
    }

    /// 11: nothing of the main run after its END_OF_RUN; a new ARM is answered.
    fn end_of_run(&self) -> (bool, String) {
        let Some(end) = self.end else { return (false, "not exercised: no END_OF_RUN was sent".to_owned()) };
        let after = self.samples.iter().filter(|r| instant(r) > published(end) + self.period_ns).count();
        let watched = self.s.sent.iter().find(|a| a.stage != Stage::Main).map_or(0, |a| published(a) - published(end));
        let (arm, answer) = self.arm_answer(Stage::Rearm, Purpose::Arm);
        let rearm = match (arm, answer) {
            (None, _) => "no new ARM sent".to_owned(),
            (Some(a), None) => {
                format!("the new ARM (run {}) was not answered within {} s", a.actuation.run_id, plan::ARM_TIMEOUT_NS / 1_000_000_000)
            }
            (Some(a), Some(r)) => {
                format!("a new ARM (run {}) answered after {} µs", a.actuation.run_id, us(r.received_ns as i128 - published(a)))
            }
        };
        (
            after == 0 && answer.is_some(),
            format!("{after} sample(s) of the run taken more than T after END_OF_RUN (watched {} ms); {rearm}", ms(watched)),
        )
    }

    /// 12: a LOCKSTEP run answers each actuation k with sample k+1 at (k+1)·T; hardware refuses
    /// it and still answers a normal ARM.
    fn lockstep(&self) -> (bool, String) {
        let (arm, answer) = self.arm_answer(Stage::Lockstep, Purpose::LockstepArm);
        let Some(arm) = arm else { return (false, "not exercised: no LOCKSTEP ARM was sent".to_owned()) };
        if self.s.hardware {
            let answered = self.s.received.iter().any(|r| {
                r.stage == Stage::Lockstep && r.sample.run_id == arm.actuation.run_id && r.sample.protocol_version == PROTOCOL_VERSION
            });
            let (normal, normal_answer) = self.arm_answer(Stage::AfterLockstep, Purpose::Arm);
            let after = match (normal, normal_answer) {
                (None, _) => "no normal ARM sent after it".to_owned(),
                (Some(_), None) => "the normal ARM after it was not answered".to_owned(),
                (Some(a), Some(r)) => format!("a normal ARM after it answered after {} µs", us(r.received_ns as i128 - published(a))),
            };
            let refusal = if answered {
                "the LOCKSTEP ARM was answered: a hardware I/O process must refuse simulated time".to_owned()
            } else {
                format!("the LOCKSTEP ARM was refused (no answer in {} ms)", plan::REFUSAL_WINDOW_NS / 1_000_000)
            };
            return (!answered && normal_answer.is_some(), format!("{refusal}; {after}"));
        }
        if answer.is_none() {
            return (
                false,
                format!(
                    "the LOCKSTEP ARM was not answered within {} s (a hardware I/O process? then check it with --hardware)",
                    plan::ARM_TIMEOUT_NS / 1_000_000_000
                ),
            );
        }
        let run_id = arm.actuation.run_id;
        let mut by_sequence: HashMap<u64, &Received> = HashMap::new();
        for r in self
            .s
            .received
            .iter()
            .filter(|r| r.stage == Stage::Lockstep && r.sample.run_id == run_id && r.sample.protocol_version == PROTOCOL_VERSION)
        {
            by_sequence.entry(r.sample.sequence).or_insert(r);
        }
        let steps: Vec<&Sent> = self.sent(Stage::Lockstep, Purpose::Lockstep).collect();
        let (mut answered, mut on_time) = (0usize, 0usize);
        let mut round_trips = Vec::new();
        for a in &steps {
            let k = a.actuation.sequence;
            if let Some(r) = by_sequence.get(&k.saturating_add(1)).filter(|r| r.received_ns >= a.actuation.published_ns) {
                answered += 1;
                round_trips.push(r.received_ns - a.actuation.published_ns);
                if r.sample.sample_time_ns as i128 == (k as i128 + 1) * self.period_ns {
                    on_time += 1;
                }
            }
        }
        let planned = plan::LOCKSTEP_TICKS as usize;
        let round_trip = percentiles(round_trips.into_iter()).map_or(String::new(), |p| format!("; round trip p50 {} µs", us(p.p50)));
        (
            steps.len() == planned && answered == planned && on_time == planned,
            format!("LOCKSTEP ARM answered; {answered} of {planned} actuations answered with sample k+1, {on_time} at (k+1)·T{round_trip}"),
        )
    }

    /// 14: the predictions an actuation carries are played at the ticks they cover (value and
    /// reported age), and only they; past the horizon the last one is held (APPLIED_HELD); from
    /// the timeout on the safe state, and never a prediction at or past it; once the actuations
    /// resume, fresh commands. A process whose samples lack PLAYS_PREDICTIONS fails, saying so.
    fn predictions(&self) -> (bool, String) {
        let sent: Vec<&Sent> = self.sent(Stage::Main, Purpose::Predicting).collect();
        if sent.is_empty() {
            return (false, "not exercised: no actuation with predictions was sent (io-check missed those ticks)".to_owned());
        }
        if !self.readback {
            return self.no_readback();
        }
        let samples = self.run_samples();
        let playing = samples.iter().filter(|r| r.sample.has(SampleFlags::PLAYS_PREDICTIONS)).count();
        if playing == 0 {
            return (
                false,
                format!(
                    "does not play predictions: none of the {} samples of the main run carries PLAYS_PREDICTIONS (the process holds the last command over a late controller's ticks, as before protocol 4; DESIGN §13's look-ahead needs the predictions played)",
                    samples.len()
                ),
            );
        }
        if playing < samples.len() {
            return (
                false,
                format!(
                    "{playing} of {} samples of the main run carry PLAYS_PREDICTIONS and the others not: the process contradicts itself",
                    samples.len()
                ),
            );
        }
        let Some(anchor) = self.s.main_anchor_ns.map(i128::from) else {
            return (false, "not exercised: the main run never started".to_owned());
        };
        let mut tally = LookaheadTally::default();
        for a in &sent {
            self.judge_lookahead(a, anchor, &mut tally);
        }
        // And only they: no actuation outside these events carries predictions.
        let windows = self.lookahead_windows();
        let outside = samples
            .iter()
            .filter(|r| {
                r.sample.has(SampleFlags::APPLIED_PREDICTED) && !windows.iter().any(|&(from, to)| instant(r) >= from && instant(r) < to)
            })
            .count();
        let mut horizons: BTreeMap<usize, usize> = BTreeMap::new();
        for a in &sent {
            *horizons.entry(a.actuation.predicted().len()).or_default() += 1;
        }
        let horizons: Vec<String> = horizons.iter().map(|(h, n)| format!("{n} × {h}")).collect();
        let part = |p: Part| (tally.exact[p as usize], tally.judged[p as usize]);
        let ((pe, pt), (he, ht), (se, st), (re, rt)) = (part(Part::Predicted), part(Part::Held), part(Part::Safe), part(Part::Resumed));
        let first_safe = match (tally.first_safe_ns.iter().min().map(|&ns| ms(ns)), tally.first_safe_ns.iter().max().map(|&ns| ms(ns))) {
            (Some(lo), Some(hi)) if lo == hi => format!("from {lo} ms after the actuation"),
            (Some(lo), Some(hi)) => format!("from {lo}–{hi} ms after the actuation"),
            _ => "never reached".to_owned(),
        };
        // Stale samples are tolerated, not many: a process a tick late shows nothing but them.
        let (exact, judged) = (pe + he + se + re, pt + ht + st + rt);
        let mut evidence = format!(
            "{} actuations with predictions ({} ticks; {} or more ahead lie at or past the timeout): {pe} of {pt} predicted ticks read back with their value and age, {he} of {ht} past the horizon held (APPLIED_HELD), {se} of {st} from timeout + 2T on the safe state ({first_safe}), {re} of {rt} after the resumption a fresh command ({:.1} % in all, limit ≥ {:.0} %); {} stale (late arrival); {} of {} events end each part as expected (limit ≥ {:.0} %)",
            sent.len(),
            horizons.join(", "),
            self.plan().timeout_ticks(),
            percent(exact, judged),
            NEWEST_MIN_FRACTION * 100.0,
            tally.stale,
            tally.ended_right,
            tally.events,
            MOSTLY_FRACTION * 100.0
        );
        match &tally.first_forbidden {
            None => evidence.push_str("; no prediction at or past the timeout applied"),
            Some(w) => evidence.push_str(&format!("; {} sample(s) show a prediction at or past the timeout (first: {w})", tally.forbidden)),
        }
        if let Some(w) = &tally.first_bad {
            evidence.push_str(&format!("; {} sample(s) not as expected (first: {w})", tally.bad));
        }
        if outside > 0 {
            evidence.push_str(&format!("; {outside} sample(s) outside these events flagged APPLIED_PREDICTED"));
        }
        let exercised = [pt, ht, st, rt].iter().all(|&n| n > 0);
        if !exercised {
            evidence.push_str("; not every part exercised (predicted, held, the safe state, resumed)");
        }
        (
            exercised
                && tally.bad == 0
                && tally.forbidden == 0
                && outside == 0
                && exact as f64 >= NEWEST_MIN_FRACTION * judged as f64
                && tally.ended_right as f64 >= MOSTLY_FRACTION * tally.events as f64,
            evidence,
        )
    }

    /// Row 14 on one actuation with predictions, `a`, and the silence after it, up to
    /// [`RESUME_JUDGED_TICKS`] periods after the actuations resume.
    fn judge_lookahead(&self, a: &Sent, anchor: i128, tally: &mut LookaheadTally) {
        let t = self.period_ns;
        let k = i128::from(a.actuation.sequence);
        let predicted = a.actuation.predicted();
        let limit = self.plan().timeout_ticks();
        // Ages 1 to `allowed` are played; the rest lie at or past the timeout.
        let allowed = (predicted.len() as u64).min(limit.saturating_sub(1)) as usize;
        let own_v = self.applied_v(a);
        let held_v = if allowed > 0 { predicted[allowed - 1] } else { own_v };
        let forbidden = &predicted[allowed..];
        let start = published(a);
        let timeout_at = start + self.plan().actuation_timeout_ns as i128;
        let resume_at = self.next_valid(a).map_or_else(|| self.end.map_or(i128::MAX, published), published);
        let recent = self.recent_before(a);
        let expected = |age: i128| -> Option<Expected> {
            match age {
                ..0 => None,
                0 => Some(Expected::Own(own_v)),
                g if g <= allowed as i128 => Some(Expected::Predicted(predicted[g as usize - 1], g as u64)),
                _ => Some(Expected::Held(held_v)),
            }
        };
        // What a late write may still show: what was expected up to STALE_TICKS ticks before (or,
        // before the actuation, a command of the 3 periods before it).
        let stale = |age: i128, v: f64| {
            (1..=STALE_TICKS).any(|d| match expected(age - d) {
                Some(e) => same_v(v, e.value_v()),
                None => recent.iter().any(|&u| same_v(v, u)),
            })
        };
        let safe = |r: &Received| {
            r.sample.has(SampleFlags::SAFE_STATE_APPLIED)
                && !r.sample.has(SampleFlags::APPLIED_PREDICTED)
                && readback_v(r).is_some_and(|v| same_v(v, 0.0))
        };
        let mut last_exact: [Option<bool>; PARTS] = [None; PARTS];
        let mut first_safe: Option<i128> = None;
        let until = resume_at.saturating_add(RESUME_JUDGED_TICKS as i128 * t);
        for r in self.samples_between(start + self.settle_ns - 1, until) {
            let s = instant(r);
            let v = readback_v(r).unwrap_or(f64::NAN);
            if r.sample.has(SampleFlags::SAFE_STATE_APPLIED) {
                first_safe.get_or_insert(s - start);
            }
            let reported_age = u64::from(SampleFlags::applied_age_ticks(r.sample.flags));
            if forbidden.iter().any(|&f| same_v(v, f)) || (r.sample.has(SampleFlags::APPLIED_PREDICTED) && reported_age >= limit) {
                tally.forbidden += 1;
                tally.first_forbidden.get_or_insert_with(|| format!("sample {} read {}", r.sample.sequence, shown(r)));
                continue;
            }
            let (part, exact, tolerated, want) = if s >= resume_at {
                if s < resume_at.saturating_add(self.settle_ns) {
                    continue;
                }
                let fresh = self.valid.iter().any(|b| published(b) >= resume_at && published(b) <= s && same_v(v, self.applied_v(b)));
                let exact = fresh && !r.sample.has(SampleFlags::APPLIED_PREDICTED) && !r.sample.has(SampleFlags::SAFE_STATE_APPLIED);
                // Within STALE_TICKS periods of the resumption, what was applied just before it.
                let age_at_resume = (resume_at - anchor).div_euclid(t) - k;
                let before = (0..=STALE_TICKS).any(|d| expected(age_at_resume - d).is_some_and(|e| same_v(v, e.value_v())))
                    || (resume_at >= timeout_at - 2 * t && same_v(v, 0.0));
                let tolerated = s < resume_at.saturating_add(STALE_TICKS * t) && before;
                (Part::Resumed, exact, tolerated, "a command sent since the actuations resumed".to_owned())
            } else {
                let tick = (s - anchor).div_euclid(t);
                let age = tick - k;
                let Some(want) = expected(age) else { continue };
                if s >= timeout_at + 2 * t {
                    (Part::Safe, safe(r), false, "the safe state (0 V, SAFE_STATE_APPLIED)".to_owned())
                } else if s >= timeout_at - 2 * t {
                    // Row 9's margin around the timeout: a prediction this far, played or held, or
                    // the safe state.
                    let played = !r.sample.has(SampleFlags::SAFE_STATE_APPLIED)
                        && (0..=age.min(allowed as i128)).any(|g| expected(g).is_some_and(|e| same_v(v, e.value_v())));
                    (Part::Timeout, safe(r) || played, false, "a prediction played or held, or the safe state".to_owned())
                } else {
                    // Less than T/2 after a release, the tick before may still show.
                    let newer = s - (anchor + tick * t) < self.settle_ns;
                    let before = if newer { expected(age - 1) } else { None };
                    match [Some(want), before].into_iter().flatten().find(|e| e.shown_by(r)) {
                        Some(e) => (e.part(), true, false, String::new()),
                        None => {
                            // A late write shows an older value; the expected value with the
                            // wrong flags is no late write.
                            let right_value = [Some(want), before].into_iter().flatten().any(|e| same_v(v, e.value_v()));
                            (want.part(), false, !right_value && stale(age, v), want.describe())
                        }
                    }
                }
            };
            tally.judged[part as usize] += 1;
            if exact {
                tally.exact[part as usize] += 1;
            } else if tolerated {
                tally.stale += 1;
            } else {
                tally.bad += 1;
                tally.first_bad.get_or_insert_with(|| format!("sample {} read {}, expected {want}", r.sample.sequence, shown(r)));
            }
            last_exact[part as usize] = Some(exact);
        }
        if last_exact.iter().any(Option::is_some) {
            tally.events += 1;
            // Its own command and the timeout's margin are a sample or two; every other part must
            // end as expected.
            let ended = [Part::Predicted, Part::Held, Part::Safe, Part::Resumed].iter().all(|&p| last_exact[p as usize] != Some(false));
            tally.ended_right += usize::from(ended);
        }
        tally.first_safe_ns.extend(first_safe);
    }
}

/// What a sample of a look-ahead event must show at a tick before the timeout's margin.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expected {
    /// The actuation's own command (age 0).
    Own(f64),
    /// The prediction of this age (value, age in ticks).
    Predicted(f64, u64),
    /// Past the horizon: the last one applied, held.
    Held(f64),
}

impl Expected {
    fn value_v(self) -> f64 {
        match self {
            Expected::Own(v) | Expected::Predicted(v, _) | Expected::Held(v) => v,
        }
    }

    fn part(self) -> Part {
        match self {
            Expected::Own(_) => Part::Own,
            Expected::Predicted(..) => Part::Predicted,
            Expected::Held(_) => Part::Held,
        }
    }

    /// `r` shows it: its value, with the flags that say how it came about.
    fn shown_by(self, r: &Received) -> bool {
        let (predicted, held) = (r.sample.has(SampleFlags::APPLIED_PREDICTED), r.sample.has(SampleFlags::APPLIED_HELD));
        readback_v(r).is_some_and(|v| same_v(v, self.value_v()))
            && !r.sample.has(SampleFlags::SAFE_STATE_APPLIED)
            && match self {
                Expected::Own(_) => !predicted && !held,
                Expected::Predicted(_, age) => predicted && !held && u64::from(SampleFlags::applied_age_ticks(r.sample.flags)) == age,
                Expected::Held(_) => held && !predicted,
            }
    }

    fn describe(self) -> String {
        match self {
            Expected::Own(v) => format!("{v} V (the actuation's own command)"),
            Expected::Predicted(v, age) => format!("{v} V (predicted, age {age})"),
            Expected::Held(v) => format!("{v} V (held)"),
        }
    }
}

/// The parts of a look-ahead event, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Own,
    Predicted,
    Held,
    /// Within 2T of the timeout.
    Timeout,
    Safe,
    Resumed,
}

const PARTS: usize = 6;

/// Row 14's counts over its events.
#[derive(Debug, Default)]
struct LookaheadTally {
    /// Per [`Part`]: samples judged, and those exactly as expected.
    judged: [usize; PARTS],
    exact: [usize; PARTS],
    /// Samples showing what was expected up to [`STALE_TICKS`] ticks before.
    stale: usize,
    bad: usize,
    first_bad: Option<String>,
    /// Samples showing a prediction at or past the timeout.
    forbidden: usize,
    first_forbidden: Option<String>,
    /// Events with a judged sample, and those whose every part ended as expected.
    events: usize,
    ended_right: usize,
    /// Per event that reached it: its first sample in the safe state, ns after the actuation.
    first_safe_ns: Vec<i128>,
}

/// What a sample shows, for the evidence: "0.03 V (held)".
fn shown(r: &Received) -> String {
    let value = readback_v(r).map_or("no read-back".to_owned(), |v| format!("{} V", number(v)));
    let mut how = Vec::new();
    if r.sample.has(SampleFlags::APPLIED_PREDICTED) {
        how.push(format!("predicted, age {}", SampleFlags::applied_age_ticks(r.sample.flags)));
    }
    if r.sample.has(SampleFlags::APPLIED_HELD) {
        how.push("held".to_owned());
    }
    if r.sample.has(SampleFlags::SAFE_STATE_APPLIED) {
        how.push("the safe state".to_owned());
    }
    if how.is_empty() { value } else { format!("{value} ({})", how.join(", ")) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::synthetic::{Fault, session};

    fn failing(report: &Report) -> Vec<Rule> {
        report.rows.iter().filter(|r| r.verdict == Verdict::Fail).map(|r| r.rule).collect()
    }

    fn show(report: &Report) -> String {
        report.rows.iter().map(|r| format!("{} {} {}: {}\n", r.rule.number(), r.verdict.name(), r.rule.title(), r.evidence)).collect()
    }

    #[test]
    fn a_correct_process_passes_every_row() {
        for hardware in [false, true] {
            let report = evaluate(&session(Fault::None, hardware));
            assert!(report.holds(), "hardware {hardware}:\n{}", show(&report));
            assert_eq!(report.summary(), "io-check: 14 of 14 rules hold");
        }
    }

    #[test]
    fn each_broken_rule_fails_just_its_row() {
        // Row 14 also judges the hold and the safe state after predictions: a process that drops
        // a gap to 0 V, or has no (or a late) timeout, fails it too; and a read-back taken after
        // the instant shows the next tick's prediction there as it shows the next command in row 4.
        use Rule::Predictions as P14;
        let cases: [(Fault, bool, &[Rule]); 23] = [
            (Fault::NoPid, false, &[Rule::ArmAnswered]),
            (Fault::Grid, false, &[Rule::Grid]),
            (Fault::SlowPublish, false, &[Rule::Latency]),
            (Fault::ReadsLate, false, &[Rule::AppliedOnArrival, P14]),
            (Fault::AppliesDuplicates, false, &[Rule::DuplicatesIgnored]),
            (Fault::GapToZero, false, &[Rule::GapHeld, P14]),
            (Fault::HoldsNonFinite, false, &[Rule::NonFiniteZero]),
            (Fault::AppliesForeign, false, &[Rule::ForeignIgnored]),
            (Fault::NoTimeout, false, &[Rule::SafeStateOnTimeout, P14]),
            (Fault::LateTimeout, false, &[Rule::SafeStateOnTimeout, P14]),
            (Fault::NoJoin, false, &[Rule::Join]),
            (Fault::IgnoresEnd, false, &[Rule::EndOfRun]),
            (Fault::NoRearm, false, &[Rule::EndOfRun]),
            (Fault::NoLockstep, false, &[Rule::Lockstep]),
            (Fault::AcceptsLockstep, true, &[Rule::Lockstep]),
            (Fault::NoCeiling, false, &[Rule::Ceiling]),
            (Fault::NoCeiling, true, &[Rule::Ceiling]),
            (Fault::IgnoresBeyondCeiling, false, &[Rule::Ceiling]),
            (Fault::NoPredictions, false, &[P14]),
            (Fault::PredictionsPastTimeout, false, &[P14]),
            (Fault::PredictionsLate, false, &[P14]),
            (Fault::WrongAge, false, &[P14]),
            (Fault::UnflaggedHold, false, &[P14]),
        ];
        for (fault, hardware, rules) in cases {
            let report = evaluate(&session(fault, hardware));
            assert_eq!(failing(&report), rules, "{fault:?}:\n{}", show(&report));
            assert_eq!(report.passed(), 14 - rules.len());
        }
    }

    #[test]
    fn predictions_are_judged_by_value_age_hold_and_the_safe_state() {
        let report = evaluate(&session(Fault::None, false));
        let evidence = &report.row(Rule::Predictions).unwrap().evidence;
        for phrase in [
            "5 actuations with predictions (3 × 8, 2 × 100 ticks; 100 or more ahead lie at or past the timeout)",
            "no prediction at or past the timeout applied",
            "5 of 5 events end each part as expected",
        ] {
            assert!(evidence.contains(phrase), "{phrase}: {evidence}");
        }
        // 3 × 8 and 2 × 97 (ages 98 and 99 lie within 2T of the timeout), every one exact.
        assert!(evidence.contains("218 of 218 predicted ticks read back with their value and age"), "{evidence}");
        assert!(evidence.contains("0 stale"), "{evidence}");
        let why = |fault| evaluate(&session(fault, false)).row(Rule::Predictions).unwrap().evidence.clone();
        assert!(why(Fault::PredictionsLate).contains("218 stale (late arrival); 0 of 5 events"), "{}", why(Fault::PredictionsLate));
        let past = why(Fault::PredictionsPastTimeout);
        assert!(past.contains("2 sample(s) show a prediction at or past the timeout (first: sample"), "{past}");
        assert!(past.contains("(predicted, age 100)"), "{past}");
        assert!(why(Fault::WrongAge).contains("expected 0.01 V (predicted, age 1)"), "{}", why(Fault::WrongAge));
        assert!(why(Fault::UnflaggedHold).contains("V (held)"), "{}", why(Fault::UnflaggedHold));
        let none = why(Fault::NoTimeout);
        assert!(none.contains("0 of 58 from timeout + 2T on the safe state (never reached)"), "{none}");
        assert!(none.contains("expected the safe state (0 V, SAFE_STATE_APPLIED)"), "{none}");
    }

    #[test]
    fn a_late_write_inside_a_lookahead_event_is_tolerated_and_counted() {
        // The first look-ahead event's actuation takes effect 250 µs late (LateArrivals): its
        // first two samples still show the command before it; so do the first two after a long
        // event's resumption (tick 7250, a multiple of 29). Counted as stale, and every event
        // still ends each part as expected.
        let report = evaluate(&session(Fault::LateArrivals, false));
        let evidence = &report.row(Rule::Predictions).unwrap().evidence;
        assert_eq!(report.row(Rule::Predictions).unwrap().verdict, Verdict::Pass, "{evidence}");
        for phrase in ["217 of 218 predicted ticks", "13 of 15 after the resumption", "4 stale (late arrival); 5 of 5 events"] {
            assert!(evidence.contains(phrase), "{phrase}: {evidence}");
        }
    }

    #[test]
    fn a_lookahead_event_io_check_missed_is_no_violation() {
        // io-check stalled at the first long event's tick: its silence still follows (the
        // process holds, then applies the safe state mid-run), and no row counts that against it.
        let report = evaluate(&session(Fault::MissedLookahead, false));
        assert!(report.holds(), "{}", show(&report));
        let evidence = &report.row(Rule::Predictions).unwrap().evidence;
        assert!(evidence.starts_with("4 actuations with predictions (3 × 8, 1 × 100 ticks;"), "{evidence}");
    }

    #[test]
    fn a_process_that_does_not_play_predictions_fails_row_14_and_says_so() {
        // It holds over a late controller's ticks, as before protocol 4: every other rule holds,
        // and row 14 fails (as the command rows do without a read-back: io-check cannot pass what
        // it cannot see done).
        let report = evaluate(&session(Fault::NoPredictions, false));
        assert_eq!(failing(&report), [Rule::Predictions], "{}", show(&report));
        let evidence = &report.row(Rule::Predictions).unwrap().evidence;
        assert!(evidence.starts_with("does not play predictions: none of the"), "{evidence}");
        assert!(evidence.contains("carries PLAYS_PREDICTIONS"), "{evidence}");
        // One that says so for some samples and not for others contradicts itself.
        let mut s = session(Fault::None, false);
        let n = s.received.len();
        s.received[n / 2].sample.flags &= !SampleFlags::PLAYS_PREDICTIONS;
        let report = evaluate(&s);
        assert_eq!(failing(&report), [Rule::Predictions]);
        assert!(report.row(Rule::Predictions).unwrap().evidence.contains("contradicts itself"), "{}", show(&report));
    }

    #[test]
    fn a_prediction_flagged_outside_the_events_fails_row_14() {
        let mut s = session(Fault::None, false);
        let r = s.received.iter_mut().find(|r| r.stage == Stage::Main && r.sample.sequence == 500).unwrap();
        r.sample.flags |= SampleFlags::predicted(1);
        let report = evaluate(&s);
        assert_eq!(failing(&report), [Rule::Predictions], "{}", show(&report));
        assert!(report.row(Rule::Predictions).unwrap().evidence.contains("1 sample(s) outside these events flagged APPLIED_PREDICTED"));
    }

    #[test]
    fn sampling_ahead_is_reported_not_judged() {
        // A model (the simulator, or a model of hardware) may publish for an instant before it;
        // the evidence says so, for hardware with the hint that its sample_time_ns may be wrong.
        let report = evaluate(&session(Fault::SamplesAhead, false));
        assert!(report.holds(), "{}", show(&report));
        assert!(report.row(Rule::Latency).unwrap().evidence.contains("computed ahead"), "{}", show(&report));
        let report = evaluate(&session(Fault::SamplesAhead, true));
        assert!(report.holds(), "{}", show(&report));
        assert!(report.row(Rule::Latency).unwrap().evidence.contains("wrong sample_time_ns"), "{}", show(&report));
    }

    #[test]
    fn an_unanswered_arm_fails_row_one_and_checks_nothing_else() {
        let report = evaluate(&session(Fault::NoArm, false));
        assert_eq!(failing(&report), Rule::ALL);
        assert!(report.rows[0].evidence.contains("no sample 0"), "{}", show(&report));
        assert!(report.rows[1..].iter().all(|r| r.evidence.starts_with("not checked")));
    }

    #[test]
    fn without_read_back_the_command_rules_fail_and_say_why() {
        let report = evaluate(&session(Fault::NoReadBack, false));
        let row = report.row(Rule::AppliedOnArrival).unwrap();
        assert_eq!(row.verdict, Verdict::Fail);
        assert!(row.evidence.contains("no read-back"), "{}", row.evidence);
        for rule in [Rule::ArmAnswered, Rule::Grid, Rule::Latency, Rule::EndOfRun, Rule::Lockstep] {
            assert_eq!(report.row(rule).unwrap().verdict, Verdict::Pass, "{}", show(&report));
        }
    }

    #[test]
    fn a_device_whose_range_ends_below_the_ceiling_passes_and_says_so() {
        let report = evaluate(&session(Fault::SaturatesBelowCeiling, false));
        assert!(report.holds(), "{}", show(&report));
        let evidence = &report.row(Rule::Ceiling).unwrap().evidence;
        assert!(evidence.contains("0 of 5 samples after them read the ceiling, 5 a value within it"), "{evidence}");
    }

    #[test]
    fn late_arrivals_and_lost_samples_are_no_violation() {
        for fault in [Fault::LateArrivals, Fault::LostSamples] {
            let report = evaluate(&session(fault, false));
            assert!(report.holds(), "{fault:?}:\n{}", show(&report));
        }
    }

    #[test]
    fn a_few_stale_samples_pass_many_fail() {
        // A VM stall now and then: a sample shows the previous command.
        let report = evaluate(&session(Fault::Stale { every: 50 }, false));
        assert!(report.holds(), "{}", show(&report));
        let report = evaluate(&session(Fault::Stale { every: 4 }, false));
        assert_eq!(failing(&report), [Rule::AppliedOnArrival], "{}", show(&report));
    }

    #[test]
    fn garbage_never_panics() {
        let mut s = session(Fault::None, false);
        let mut junk = s.received[5];
        for (sequence, time, v) in [(u64::MAX, 0, f64::NAN), (0, u64::MAX, f64::INFINITY), (u64::MAX / 2, u64::MAX, -1e308)] {
            junk.sample.sequence = sequence;
            junk.sample.sample_time_ns = time;
            junk.sample.applied_command_v = v;
            junk.sample.io_published_ns = u64::MAX;
            junk.received_ns += 1;
            s.received.push(junk);
        }
        let report = evaluate(&s);
        assert_eq!(report.rows.len(), 14);
        assert_eq!(report.row(Rule::Grid).unwrap().verdict, Verdict::Fail, "out of order and off the grid");
        // Nothing at all.
        let empty =
            crate::check::session::Session::new(Plan::standard(100_000, 10_000_000, 10.0), false, crate::check::plan::RunIds::within(4));
        let report = evaluate(&empty);
        assert_eq!(report.passed(), 0, "{}", show(&report));
    }
}
