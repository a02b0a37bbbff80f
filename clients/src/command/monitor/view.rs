//! The monitor's view model: what `galfenol monitor` shows, built from the daemon's status
//! snapshots and trace batches (the tracking error over a window, the latency histograms merged
//! over it, the counters, the status, fault and learning text, every line of `--plain`).
//!
//! Pure: it never reads the bus, the terminal or the clock (the caller says when a snapshot
//! arrived and when it draws), and it never draws or prints; `draw` and the command do.

use crate::telemetry::{decode, empty_histogram};
use galfenol_bus::telemetry::{Counters, FaultCause, StatusFlags, StatusSnapshot, TraceBatch, unfixed};
use galfenol_control::learning::LearningPhase;
use hdrhistogram::Histogram;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// How long without a status snapshot before the monitor says the daemon has stopped.
const STALE_AFTER: Duration = Duration::from_secs(2);

/// One traced tick on the charts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChartPoint {
    /// Time of the tick in its run (sequence × period), s.
    pub t_s: f64,
    /// x_d, µm.
    pub reference_um: f64,
    /// y as measured, µm.
    pub measured_um: f64,
    /// x_d − y, µm.
    pub error_um: f64,
}

/// What the status snapshots say: the last one, when it arrived, and the interval histograms of
/// the window.
pub struct StatusWindow {
    window_s: f64,
    pub last: Option<StatusSnapshot>,
    pub last_received_at: Option<Instant>,
    /// Decoded interval histograms of the last snapshots (the window; one snapshot per 100 ms).
    intervals: VecDeque<[Option<Histogram<u64>>; 4]>,
}

impl StatusWindow {
    fn new(window_s: f64) -> Self {
        Self { window_s, last: None, last_received_at: None, intervals: VecDeque::new() }
    }

    /// Take snapshot `s`, received at `received_at`.
    pub fn push(&mut self, s: &StatusSnapshot, received_at: Instant) {
        let keep = ((self.window_s * 10.0).ceil() as usize).max(1);
        self.intervals.push_back([decode(&s.histograms[0]), decode(&s.histograms[1]), decode(&s.histograms[2]), decode(&s.histograms[3])]);
        while self.intervals.len() > keep {
            self.intervals.pop_front();
        }
        self.last = Some(*s);
        self.last_received_at = Some(received_at);
    }
}

/// What the trace batches say: the chart points of the window (of the current run only) and the
/// batches lost.
pub struct TraceWindow {
    window_s: f64,
    /// The ticks of the last `window_s` seconds of the current run, oldest first.
    pub points: VecDeque<ChartPoint>,
    pub batches_lost: u64,
    pub trace_dropped_by_daemon: u64,
    pub run_id: Option<u32>,
    /// The loop's period, s (from the last batch).
    pub period_s: f64,
}

impl TraceWindow {
    fn new(window_s: f64) -> Self {
        Self { window_s, points: VecDeque::new(), batches_lost: 0, trace_dropped_by_daemon: 0, run_id: None, period_s: 1e-4 }
    }

    /// Take batch `b`, with `lost` batches missing just before it. A new run clears the window.
    pub fn push(&mut self, b: &TraceBatch, lost: u64) {
        self.batches_lost += lost;
        self.trace_dropped_by_daemon = b.records_dropped_total;
        if self.run_id != Some(b.run_id) {
            self.points.clear();
            self.run_id = Some(b.run_id);
        }
        let period_s = b.period_ns as f64 * 1e-9;
        if period_s > 0.0 {
            self.period_s = period_s;
        }
        // `take`, not `[..count]`: a count beyond the batch never panics here (the client has
        // already skipped such a batch).
        for s in b.samples.iter().take(b.count as usize) {
            self.points.push_back(ChartPoint {
                t_s: s.sequence as f64 * period_s,
                reference_um: s.signals.reference_m * 1e6,
                measured_um: s.signals.measured_m * 1e6,
                error_um: s.signals.error_m() * 1e6,
            });
        }
        if let Some(t_last) = self.points.back().map(|p| p.t_s) {
            while self.points.front().is_some_and(|p| p.t_s < t_last - self.window_s) {
                self.points.pop_front();
            }
        }
    }
}

/// The charts' time base, as an oscilloscope's: by default `periods` periods of the reference
/// (its period estimated from x_d's upward crossings of its mean over the window), so that a
/// 100 Hz sine shows as a sine and not as a solid block; the keys halve and double the number of
/// periods. A reference without a period found in the window (constant, a ramp, a single step)
/// spans the whole window. Never wider than the window, never narrower than 20 ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeBase {
    /// Periods of the reference on the charts.
    pub periods: f64,
}

impl Default for TimeBase {
    fn default() -> Self {
        Self { periods: TimeBase::DEFAULT_PERIODS }
    }
}

impl TimeBase {
    pub const DEFAULT_PERIODS: f64 = 4.0;
    const MIN_PERIODS: f64 = 0.25;
    const MAX_PERIODS: f64 = 1024.0;

    /// Fewer periods (`+`).
    pub fn narrow(&mut self) {
        self.periods = (self.periods / 2.0).max(Self::MIN_PERIODS);
    }

    /// More periods (`-`).
    pub fn widen(&mut self) {
        self.periods = (self.periods * 2.0).min(Self::MAX_PERIODS);
    }

    /// The reference's period over `points`, s: the mean spacing of x_d's upward crossings of its
    /// mean; `None` below two crossings or for a flat reference.
    pub fn reference_period_s(points: &VecDeque<ChartPoint>) -> Option<f64> {
        let n = points.len();
        if n < 3 {
            return None;
        }
        let mean = points.iter().map(|p| p.reference_um).sum::<f64>() / n as f64;
        let (lo, hi) =
            points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.reference_um), hi.max(p.reference_um)));
        // A hysteresis of 10 % of the span: noise-free references need none, a file reference's
        // quantization does.
        let band = (hi - lo) * 0.1;
        if band.is_nan() || band <= 0.0 {
            return None;
        }
        let (mut first, mut last, mut crossings) = (None, 0.0, 0u64);
        let mut armed = false;
        for p in points {
            if p.reference_um < mean - band {
                armed = true;
            } else if armed && p.reference_um >= mean {
                armed = false;
                crossings += 1;
                first.get_or_insert(p.t_s);
                last = p.t_s;
            }
        }
        let first = first?;
        (crossings >= 2 && last > first).then(|| (last - first) / (crossings - 1) as f64)
    }

    /// The span of the charts over `points` (the window's), s.
    pub fn span_s(&self, points: &VecDeque<ChartPoint>, window_s: f64, period_s: f64) -> f64 {
        let span = Self::reference_period_s(points).map_or(window_s, |p| p * self.periods);
        span.clamp((20.0 * period_s).min(window_s), window_s)
    }
}

/// What the monitor shows.
pub struct View {
    /// Window of the error figures, charts and latency percentiles, s.
    pub window_s: f64,
    pub status: StatusWindow,
    pub trace: TraceWindow,
    /// The charts' time base (`+`, `-`, `0` in the TUI).
    pub time_base: TimeBase,
}

impl View {
    pub fn new(window_s: f64) -> Self {
        Self { window_s, status: StatusWindow::new(window_s), trace: TraceWindow::new(window_s), time_base: TimeBase::default() }
    }

    /// The points the charts show: the last [`TimeBase::span_s`] seconds of the window, and that
    /// span.
    pub fn chart_points(&self) -> (impl Iterator<Item = &ChartPoint>, f64) {
        let points = &self.trace.points;
        let span_s = self.time_base.span_s(points, self.window_s, self.trace.period_s);
        let from = points.back().map_or(0.0, |p| p.t_s - span_s);
        (points.iter().filter(move |p| p.t_s >= from), span_s)
    }

    /// The charts' title suffix: the span and how many periods of the reference it holds.
    pub fn time_base_text(&self) -> String {
        let (_, span_s) = self.chart_points();
        let span = if span_s < 1.0 { format!("{:.0} ms", span_s * 1e3) } else { format!("{span_s:.1} s") };
        match TimeBase::reference_period_s(&self.trace.points) {
            Some(p) => format!("{span}, {:.2} periods", span_s / p),
            None => span,
        }
    }

    /// (now, max, rms) of |error| over the window, µm.
    pub fn error_stats(&self) -> Option<(f64, f64, f64)> {
        let points = &self.trace.points;
        let now = points.back()?.error_um;
        let max = points.iter().map(|p| p.error_um.abs()).fold(0.0, f64::max);
        let rms = (points.iter().map(|p| p.error_um * p.error_um).sum::<f64>() / points.len() as f64).sqrt();
        Some((now, max, rms))
    }

    /// The merged histogram of slot `i` (of `HISTOGRAMS`) over the window.
    pub fn merged(&self, i: usize) -> Histogram<u64> {
        let mut h = empty_histogram();
        for slot in self.status.intervals.iter().filter_map(|s| s[i].as_ref()) {
            let _ = h.add(slot);
        }
        h
    }

    /// Family/scenario, controller, running, scheduler, CPU, memory, kernel, degraded and fault.
    pub fn status_line(&self) -> String {
        let Some(s) = &self.status.last else { return "waiting for the daemon's first status snapshot…".into() };
        let f = s.flags;
        let fifo = if f & StatusFlags::SCHED_FIFO != 0 { format!("SCHED_FIFO {}", s.priority) } else { "normal scheduler".into() };
        let cpu = if s.cpu >= 0 { format!("CPU {}", s.cpu) } else { "any CPU".into() };
        let last_change = unfixed(&s.last_change);
        let generation = match s.counters.parameter_generation {
            0 => String::new(),
            g if last_change.is_empty() => format!(" (parameters: generation {g})"),
            g => format!(" (parameters: generation {g}; last change {})", last_change.split_once(": ").map_or("", |(_, c)| c)),
        };
        format!(
            "{}/{} {}{generation} {} | {fifo} on {cpu}, memory {}, kernel {}{}",
            unfixed(&s.family),
            unfixed(&s.scenario),
            unfixed(&s.controller),
            if f & StatusFlags::RUNNING != 0 { "RUNNING" } else { "idle" },
            if f & StatusFlags::MEMORY_LOCKED != 0 { "locked" } else { "not locked" },
            if f & StatusFlags::PREEMPT_RT != 0 { "PREEMPT_RT" } else { "not PREEMPT_RT" },
            if f & StatusFlags::DEGRADED != 0 { " | DEGRADED" } else { "" }
        ) + &self.fault_text()
            + &self.fault_counts()
    }

    /// " | faults=N (…)" with each kind and the recoveries, once the run has had one.
    pub fn fault_counts(&self) -> String {
        let Some(s) = &self.status.last else { return String::new() };
        let c = &s.counters;
        if c.faults == 0 {
            return String::new();
        }
        format!(
            " | faults={} ({} I/O lost, {} bad samples, {} following error, {} clamped), recoveries={}",
            c.faults, c.faults_io_lost, c.faults_bad_samples, c.faults_following_error, c.faults_clamped, c.recoveries
        )
    }

    /// " | FAULT: <cause> (safe state 0 V)…", or "" when not in fault.
    pub fn fault_text(&self) -> String {
        let Some(s) = &self.status.last else { return String::new() };
        if s.flags & StatusFlags::FAULT == 0 {
            return String::new();
        }
        let cause = FaultCause::from_code(s.fault_cause as u8).map_or("unknown cause", |c| c.name());
        let hold = if s.flags & StatusFlags::AWAITING_CLEAR != 0 { ", held: run `galfenol clear-fault`" } else { "" };
        format!(" | FAULT: {cause} (safe state 0 V{hold})")
    }

    /// Learning control in the current run (DESIGN §9): phase, iteration, the last complete
    /// period's errors, the correction and its counters; None when the law does not learn (phase
    /// 0) or no snapshot has arrived. A frozen learning says so in capitals
    /// ([`Self::learning_frozen`]).
    pub fn learning_line(&self) -> Option<String> {
        let s = self.status.last.as_ref()?;
        let l = &s.learning;
        if l.phase == 0 {
            return None;
        }
        let phase = LearningPhase::from_code(l.phase);
        let name = phase.map_or_else(|| format!("unknown phase {}", l.phase), |p| p.name().to_owned());
        let state = if self.learning_frozen() {
            // "frozen (divergence)" → "FROZEN (divergence)"; a flag without a frozen phase keeps the
            // phase's name beside it.
            let cause = name.strip_prefix("frozen").map_or_else(|| format!(" ({name})"), str::to_owned);
            format!("FROZEN{cause}: correction withdrawn, not learned further until the next run or recovery;")
        } else {
            format!("{name},")
        };
        let um = |m: f64| m * 1e6;
        let period = if l.last_max_error_m.is_finite() {
            format!("last period max |error| {:.4} µm, rms {:.4} µm", um(l.last_max_error_m), um(l.last_rms_error_m))
        } else {
            "no period complete yet".to_owned()
        };
        Some(format!(
            "learning: {state} iteration {} (period {} ticks); {period}; max |Δ| {:.4} µm; {} resets, {} late, {} skipped",
            l.iteration,
            l.period_ticks,
            um(l.correction_max_m),
            l.resets,
            l.late_updates,
            l.skipped_periods
        ))
    }

    /// Whether learning froze in the current run (divergence or bound): its correction was
    /// withdrawn, the law is the plain one.
    pub fn learning_frozen(&self) -> bool {
        self.status.last.as_ref().is_some_and(|s| {
            s.learning.phase != 0
                && (s.flags & StatusFlags::LEARNING_FROZEN != 0
                    || LearningPhase::from_code(s.learning.phase).is_some_and(LearningPhase::is_frozen))
        })
    }

    /// How long ago, at `now`, the last snapshot arrived (None: none yet).
    pub fn stale_for(&self, now: Instant) -> Option<Duration> {
        self.status.last_received_at.map(|t| now.saturating_duration_since(t))
    }

    /// The TUI's top line: the status line, and whether the daemon is silent at `now`.
    pub fn header(&self, now: Instant) -> String {
        let stale = match self.stale_for(now) {
            Some(age) if age > STALE_AFTER => format!("  — NO STATUS FOR {:.0} s: the daemon has stopped", age.as_secs_f64()),
            None => "  — waiting for the daemon".into(),
            _ => String::new(),
        };
        format!("{}{stale}", self.status_line())
    }

    /// The TUI's error figures: now, max and rms over the window, or "—".
    pub fn error_figures(&self) -> String {
        self.error_stats().map_or("—".into(), |(now, max, rms)| {
            format!("now {now:+.4} µm   max {max:.4} µm   rms {rms:.4} µm   over {} s", self.window_s)
        })
    }

    /// The TUI's counters panel: three counters a line.
    pub fn counter_text(&self) -> String {
        let c = self.status.last.map(|s| s.counters).unwrap_or_default();
        counter_fields(&c, self.trace.batches_lost)
            .chunks(3)
            .map(|row| row.iter().map(|(label, v)| format!("{label} {v}")).collect::<Vec<_>>().join("   "))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// The line `--plain` prints at `now`, for a monitor that started at `started`.
    pub fn plain_line(&self, now: Instant, started: Instant) -> String {
        match self.status.last.as_ref().zip(self.stale_for(now)) {
            None if now.saturating_duration_since(started) > STALE_AFTER => {
                "no status from the daemon: it is not publishing (stopped, or starting)".to_owned()
            }
            None => "waiting for the daemon's first status snapshot…".to_owned(),
            Some((_, age)) if age > STALE_AFTER => format!("no status from the daemon for {:.0} s: it has stopped", age.as_secs_f64()),
            Some((s, _)) => {
                let err = self.error_stats().map_or("error —".into(), |(now, max, rms)| {
                    format!("error now {now:+.4} µm, max {max:.4} µm, rms {rms:.4} µm ({} s)", self.window_s)
                });
                let counts = counter_fields(&s.counters, self.trace.batches_lost).map(|(label, v)| format!("{label} {v}")).join(" ");
                let learning = self.learning_line().map_or(String::new(), |l| format!(" | {l}"));
                format!(
                    "{}{learning} | {err} | lateness {} | e2e {} | {counts}",
                    self.status_line(),
                    percentiles(&self.merged(0)),
                    percentiles(&self.merged(2))
                )
            }
        }
    }
}

/// The run's counters as (label, value) in display order, for the plain line and the TUI.
pub fn counter_fields(c: &Counters, batches_lost: u64) -> [(&'static str, u64); 15] {
    [
        ("ticks", c.ticks),
        ("on time", c.on_time),
        ("late", c.late),
        ("overruns", c.overruns),
        ("skipped", c.skipped),
        ("io held", c.io_held_ticks),
        ("io predicted", c.io_predicted_ticks),
        ("stale", c.stale_samples),
        ("rejected", c.rejected_total()),
        ("duplicates", c.duplicate_samples),
        ("faults", c.faults),
        ("fault ticks", c.fault_ticks),
        ("clamped", c.clamped),
        ("dropped", c.records_dropped),
        ("lost batches", batches_lost),
    ]
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// `p50 … p99 … p99.9 … max …` in µs, or "—".
pub fn percentiles(h: &Histogram<u64>) -> String {
    if h.is_empty() {
        return "—".into();
    }
    format!(
        "p50 {:.1} p99 {:.1} p99.9 {:.1} max {:.1} µs",
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max())
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use galfenol_bus::PROTOCOL_VERSION;
    use galfenol_bus::telemetry::{EncodedHistogram, LearningSummary, TRACE_BATCH, fixed};

    fn snapshot() -> Box<StatusSnapshot> {
        // SAFETY: a plain-old-data message type (integers, floats, byte arrays), for which
        // all-zero bytes are a valid value.
        let mut s: Box<StatusSnapshot> = Box::new(unsafe { std::mem::zeroed() });
        s.protocol_version = PROTOCOL_VERSION;
        s.family = fixed("lab");
        s.scenario = fixed("1hz");
        s.controller = fixed("hobdob");
        s
    }

    /// A batch of run `run_id` with ticks `first..first + n` at 10 kHz, error = sequence nm.
    fn batch(run_id: u32, first: u64, n: usize) -> Box<TraceBatch> {
        // SAFETY: as in `snapshot`.
        let mut b: Box<TraceBatch> = Box::new(unsafe { std::mem::zeroed() });
        b.protocol_version = PROTOCOL_VERSION;
        b.run_id = run_id;
        b.period_ns = 100_000;
        b.count = n as u32;
        for (i, s) in b.samples.iter_mut().take(n).enumerate() {
            s.sequence = first + i as u64;
            s.signals.reference_m = 1e-6;
            s.signals.measured_m = 1e-6 - s.sequence as f64 * 1e-9;
        }
        b
    }

    fn encoded(values_ns: &[u64]) -> EncodedHistogram {
        let mut h = galfenol_bus::histogram::latency_histogram();
        for &v in values_ns {
            h.record(v).unwrap();
        }
        // As the daemon encodes it (V2 + deflate, within the bus's own bounds).
        galfenol_bus::histogram::encode(&h)
    }

    #[test]
    fn the_chart_keeps_the_window_of_the_current_run_only() {
        let mut view = View::new(0.00105); // 10.5 ticks at 10 kHz
        view.trace.push(&batch(1, 0, 50), 0);
        let t: Vec<f64> = view.trace.points.iter().map(|p| p.t_s).collect();
        assert_eq!(t.len(), 11, "ticks 39..=49: none older than t_last − window: {t:?}");
        assert!((t[0] - 0.0039).abs() < 1e-12 && (t[10] - 0.0049).abs() < 1e-12);
        // A new run starts again at tick 0: the previous run's points go, not a window of both.
        view.trace.push(&batch(2, 0, 3), 2);
        assert_eq!(view.trace.run_id, Some(2));
        let t: Vec<f64> = view.trace.points.iter().map(|p| p.t_s).collect();
        assert_eq!(t.len(), 3, "{t:?}");
        assert!(t[0] == 0.0 && (t[2] - 0.0002).abs() < 1e-12, "{t:?}");
        assert_eq!(view.trace.batches_lost, 2);
    }

    /// A 2 s window of a `freq_hz` sine at 10 kHz (batches of `TRACE_BATCH`).
    fn sine_view(freq_hz: f64) -> View {
        let mut view = View::new(2.0);
        let mut first = 0u64;
        while first < 20_000 {
            let mut b = batch(1, first, TRACE_BATCH);
            for s in b.samples.iter_mut() {
                let t = s.sequence as f64 * 1e-4;
                s.signals.reference_m = 5e-6 * (1.0 - (2.0 * std::f64::consts::PI * freq_hz * t).cos());
                s.signals.measured_m = s.signals.reference_m;
            }
            view.trace.push(&b, 0);
            first += TRACE_BATCH as u64;
        }
        view
    }

    #[test]
    fn the_time_base_follows_the_reference_and_the_keys() {
        // 100 Hz: 4 periods, 40 ms, not 2 s of a solid block.
        let mut view = sine_view(100.0);
        let period = TimeBase::reference_period_s(&view.trace.points).unwrap();
        assert!((period - 0.01).abs() < 2e-4, "{period}");
        let (points, span) = view.chart_points();
        assert!((span - 0.04).abs() < 1e-3, "{span}");
        assert!((395..=405).contains(&points.count()), "40 ms of 10 kHz ticks");
        assert_eq!(view.time_base_text(), "40 ms, 4.00 periods");
        view.time_base.narrow();
        assert!((view.chart_points().1 - 0.02).abs() < 1e-3);
        for _ in 0..20 {
            view.time_base.narrow();
        }
        assert!((view.chart_points().1 - 0.0025).abs() < 1e-4, "at least a quarter period: {}", view.chart_points().1);
        for _ in 0..20 {
            view.time_base.widen();
        }
        assert_eq!(view.chart_points().1, 2.0, "never wider than the window");
        // 1 Hz: 4 periods would be 4 s; the window (2 s) bounds it.
        let view = sine_view(1.0);
        assert_eq!(view.chart_points().1, 2.0);
        // A constant reference has no period: the whole window.
        let mut flat = View::new(2.0);
        flat.trace.push(&batch(1, 0, TRACE_BATCH), 0);
        assert_eq!(TimeBase::reference_period_s(&flat.trace.points), None);
        assert_eq!(flat.time_base_text(), "2.0 s");
    }

    #[test]
    fn a_batch_claiming_more_than_it_holds_does_not_panic() {
        let mut view = View::new(10.0);
        let mut b = batch(1, 0, TRACE_BATCH);
        b.count = u32::MAX;
        view.trace.push(&b, 0);
        assert_eq!(view.trace.points.len(), TRACE_BATCH);
    }

    #[test]
    fn error_figures_are_now_max_and_rms_in_micrometres() {
        let mut view = View::new(2.0);
        assert_eq!(view.error_stats(), None);
        assert_eq!(view.error_figures(), "—");
        let mut b = batch(1, 0, 4);
        for (s, e) in b.samples.iter_mut().zip([1e-9, -3e-9, 2e-9, -1e-9]) {
            s.signals.reference_m = 0.0;
            s.signals.measured_m = -e;
        }
        view.trace.push(&b, 0);
        let (now, max, rms) = view.error_stats().unwrap();
        assert!((now + 0.001).abs() < 1e-12 && (max - 0.003).abs() < 1e-12);
        assert!((rms - (15.0f64 / 4.0).sqrt() * 1e-3).abs() < 1e-12);
        assert_eq!(view.error_figures(), "now -0.0010 µm   max 0.0030 µm   rms 0.0019 µm   over 2 s");
    }

    #[test]
    fn latency_is_merged_over_the_window_of_snapshots() {
        // A 0.3 s window keeps the last 3 snapshots (one per 100 ms).
        let mut view = View::new(0.3);
        let t0 = Instant::now();
        assert_eq!(percentiles(&view.merged(0)), "—");
        for i in 1..=5u64 {
            let mut s = snapshot();
            s.histograms[0] = encoded(&[i * 1_000]);
            view.status.push(&s, t0);
        }
        let h = view.merged(0);
        assert_eq!(h.len(), 3);
        assert!(h.equivalent(h.min(), 3_000) && h.equivalent(h.max(), 5_000), "{} {}", h.min(), h.max());
        assert_eq!(percentiles(&h), "p50 4.0 p99 5.0 p99.9 5.0 max 5.0 µs");
        assert!(view.merged(1).is_empty(), "an empty slot merges to nothing");
    }

    #[test]
    fn status_and_fault_text_follow_the_flags() {
        let mut view = View::new(2.0);
        assert_eq!(view.status_line(), "waiting for the daemon's first status snapshot…");
        assert_eq!(view.fault_text(), "");
        let mut s = snapshot();
        s.cpu = -1;
        view.status.push(&s, Instant::now());
        assert_eq!(view.status_line(), "lab/1hz hobdob idle | normal scheduler on any CPU, memory not locked, kernel not PREEMPT_RT");
        s.flags =
            StatusFlags::RUNNING | StatusFlags::SCHED_FIFO | StatusFlags::MEMORY_LOCKED | StatusFlags::PREEMPT_RT | StatusFlags::DEGRADED;
        s.priority = 80;
        s.cpu = 1;
        view.status.push(&s, Instant::now());
        assert_eq!(view.status_line(), "lab/1hz hobdob RUNNING | SCHED_FIFO 80 on CPU 1, memory locked, kernel PREEMPT_RT | DEGRADED");
        let mut tuned = *view.status.last.as_ref().unwrap();
        tuned.counters.parameter_generation = 3;
        view.status.last = Some(tuned);
        assert!(view.status_line().starts_with("lab/1hz hobdob (parameters: generation 3) RUNNING"), "{}", view.status_line());
        tuned.last_change = fixed("generation 3: controller.kind: \"hob\" → \"hobdob\"");
        view.status.last = Some(tuned);
        assert!(
            view.status_line()
                .starts_with("lab/1hz hobdob (parameters: generation 3; last change controller.kind: \"hob\" → \"hobdob\") RUNNING"),
            "{}",
            view.status_line()
        );
        s.flags = StatusFlags::FAULT | StatusFlags::AWAITING_CLEAR;
        s.fault_cause = u32::MAX;
        view.status.push(&s, Instant::now());
        assert_eq!(view.fault_text(), " | FAULT: unknown cause (safe state 0 V, held: run `galfenol clear-fault`)");
        assert!(view.status_line().ends_with(&view.fault_text()));
    }

    /// A snapshot of a law that learns: `phase` (LearningPhase code), 187 corrections on 100-tick
    /// periods, the last period's errors 8.5 nm max and 3.1 nm rms, a correction of 17.2 nm.
    fn learning_snapshot(phase: u32) -> Box<StatusSnapshot> {
        let mut s = snapshot();
        s.flags = StatusFlags::RUNNING;
        s.learning = LearningSummary {
            phase,
            period_ticks: 100,
            iteration: 187,
            periods: 189,
            last_rms_error_m: 3.1e-9,
            last_max_error_m: 8.5e-9,
            correction_max_m: 17.2e-9,
            resets: 0,
            late_updates: 0,
            skipped_periods: 2,
        };
        s
    }

    #[test]
    fn learning_line_shows_phase_iteration_errors_and_counters() {
        let mut view = View::new(2.0);
        view.status.push(&learning_snapshot(LearningPhase::Converged.code()), Instant::now());
        assert_eq!(
            view.learning_line().as_deref(),
            Some(
                "learning: converged, iteration 187 (period 100 ticks); last period max |error| 0.0085 µm, rms 0.0031 µm; \
                 max |Δ| 0.0172 µm; 0 resets, 0 late, 2 skipped"
            )
        );
        assert!(!view.learning_frozen());
        let mut s = learning_snapshot(LearningPhase::Learning.code());
        s.learning.resets = 1;
        s.learning.late_updates = 3;
        view.status.push(&s, Instant::now());
        assert_eq!(
            view.learning_line().as_deref(),
            Some(
                "learning: learning, iteration 187 (period 100 ticks); last period max |error| 0.0085 µm, rms 0.0031 µm; \
                 max |Δ| 0.0172 µm; 1 resets, 3 late, 2 skipped"
            )
        );
        // Before the first complete period the errors are NaN: said in words, not "NaN µm".
        s.learning = LearningSummary {
            phase: LearningPhase::Waiting.code(),
            period_ticks: 100,
            last_rms_error_m: f64::NAN,
            last_max_error_m: f64::NAN,
            ..LearningSummary::default()
        };
        view.status.push(&s, Instant::now());
        assert_eq!(
            view.learning_line().as_deref(),
            Some(
                "learning: waiting, iteration 0 (period 100 ticks); no period complete yet; max |Δ| 0.0000 µm; 0 resets, 0 late, 0 skipped"
            )
        );
        // The plain line carries it after the status.
        let t0 = Instant::now();
        view.status.push(&learning_snapshot(LearningPhase::Converged.code()), t0);
        let line = view.plain_line(t0, t0);
        assert!(line.starts_with(&format!("{} | learning: converged, iteration 187", view.status_line())), "{line}");
    }

    #[test]
    fn frozen_learning_says_so_and_that_the_correction_was_withdrawn() {
        let mut view = View::new(2.0);
        for (phase, cause) in [(LearningPhase::FrozenDivergence, "divergence"), (LearningPhase::FrozenBound, "bound")] {
            let mut s = learning_snapshot(phase.code());
            s.flags |= StatusFlags::LEARNING_FROZEN;
            view.status.push(&s, Instant::now());
            assert!(view.learning_frozen());
            let line = view.learning_line().unwrap();
            assert!(
                line.starts_with(&format!(
                    "learning: FROZEN ({cause}): correction withdrawn, not learned further until the next run or recovery; iteration 187"
                )),
                "{line}"
            );
            let t0 = Instant::now();
            assert!(view.plain_line(t0, t0).contains(&format!(" | learning: FROZEN ({cause}): correction withdrawn")));
        }
        // The flag alone (a phase this monitor does not know) is enough to say FROZEN.
        let mut s = learning_snapshot(9);
        s.flags |= StatusFlags::LEARNING_FROZEN;
        view.status.push(&s, Instant::now());
        assert!(view.learning_line().unwrap().starts_with("learning: FROZEN (unknown phase 9): correction withdrawn"));
    }

    #[test]
    fn no_learning_line_when_the_law_does_not_learn() {
        let mut view = View::new(2.0);
        assert_eq!(view.learning_line(), None, "no snapshot yet");
        let mut s = learning_snapshot(0);
        // A stray flag without a learning law changes nothing.
        s.flags |= StatusFlags::LEARNING_FROZEN;
        view.status.push(&s, Instant::now());
        assert_eq!(view.learning_line(), None);
        assert!(!view.learning_frozen());
        let t0 = Instant::now();
        let line = view.plain_line(t0, t0);
        assert!(!line.contains("learning") && line.starts_with(&format!("{} | error", view.status_line())), "{line}");
    }

    #[test]
    fn plain_line_says_waiting_silent_or_stopped_before_figures() {
        let mut view = View::new(2.0);
        let t0 = Instant::now();
        assert_eq!(view.plain_line(t0 + Duration::from_secs(1), t0), "waiting for the daemon's first status snapshot…");
        assert_eq!(
            view.plain_line(t0 + Duration::from_secs(3), t0),
            "no status from the daemon: it is not publishing (stopped, or starting)"
        );
        let mut s = snapshot();
        s.counters.ticks = 7;
        view.status.push(&s, t0);
        assert_eq!(view.plain_line(t0 + Duration::from_secs(5), t0), "no status from the daemon for 5 s: it has stopped");
        assert_eq!(
            view.header(t0 + Duration::from_secs(5)),
            format!("{}  — NO STATUS FOR 5 s: the daemon has stopped", view.status_line())
        );
        let line = view.plain_line(t0 + Duration::from_secs(1), t0);
        assert_eq!(
            line,
            format!(
                "{} | error — | lateness — | e2e — | ticks 7 on time 0 late 0 overruns 0 skipped 0 io held 0 io predicted 0 stale 0 \
                 rejected 0 duplicates 0 faults 0 fault ticks 0 clamped 0 dropped 0 lost batches 0",
                view.status_line()
            )
        );
        assert_eq!(view.header(t0 + Duration::from_secs(1)), view.status_line());
    }

    #[test]
    fn counters_show_three_a_line_in_display_order() {
        let mut view = View::new(2.0);
        let mut s = snapshot();
        s.counters.late = 3;
        view.status.push(&s, Instant::now());
        view.trace.push(&batch(1, 0, 1), 4);
        let text = view.counter_text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5);
        assert_eq!(lines[0], "ticks 0   on time 0   late 3");
        assert_eq!(lines[1], "overruns 0   skipped 0   io held 0");
        assert_eq!(lines[4], "clamped 0   dropped 0   lost batches 4");
    }
}
