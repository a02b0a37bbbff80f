//! `galfenol monitor`: watch a running daemon. A TUI (ratatui) with the tracking error now / max /
//! rms over a window, x_d and y and the error on charts, latency percentiles per histogram, the
//! counters and the real-time status; or `--plain`, one line per second for logs and scripts.
//!
//! Attaches and detaches at any time, as many at once as the daemon allows; never affects it.

use crate::cli::MonitorArgs;
use crate::exit::BadInput;
use crate::telemetry::{Client, decode, empty_histogram};
use galfenol_bus::telemetry::{StatusFlags, StatusSnapshot, unfixed};
use hdrhistogram::Histogram;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What the monitor shows, updated from the bus.
pub struct View {
    pub window_s: f64,
    /// (t_s, x_d µm, y µm, error µm) over the window.
    pub samples: VecDeque<(f64, f64, f64, f64)>,
    pub last: Option<StatusSnapshot>,
    pub last_status_at: Option<Instant>,
    /// Decoded interval histograms of the last snapshots (the window).
    pub intervals: VecDeque<[Option<Histogram<u64>>; 4]>,
    pub batches_lost: u64,
    pub trace_dropped_by_daemon: u64,
    pub run_id: Option<u32>,
}

impl View {
    pub fn new(window_s: f64) -> Self {
        Self {
            window_s,
            samples: VecDeque::new(),
            last: None,
            last_status_at: None,
            intervals: VecDeque::new(),
            batches_lost: 0,
            trace_dropped_by_daemon: 0,
            run_id: None,
        }
    }

    pub fn update(&mut self, client: &mut Client) -> anyhow::Result<()> {
        let window = self.window_s;
        let keep = ((window * 10.0).ceil() as usize).max(1);
        client.poll(
            |s, _lost| {
                self.intervals.push_back([
                    decode(&s.histograms[0]),
                    decode(&s.histograms[1]),
                    decode(&s.histograms[2]),
                    decode(&s.histograms[3]),
                ]);
                while self.intervals.len() > keep {
                    self.intervals.pop_front();
                }
                self.last = Some(*s);
                self.last_status_at = Some(Instant::now());
            },
            |b, lost| {
                self.batches_lost += lost;
                self.trace_dropped_by_daemon = b.records_dropped_total;
                if self.run_id != Some(b.run_id) {
                    self.samples.clear();
                    self.run_id = Some(b.run_id);
                }
                let period_s = b.period_ns as f64 * 1e-9;
                for s in &b.samples[..b.count as usize] {
                    self.samples.push_back((
                        s.sequence as f64 * period_s,
                        s.signals.reference_m * 1e6,
                        s.signals.measured_m * 1e6,
                        s.signals.error_m() * 1e6,
                    ));
                }
                if let Some(&(t_last, ..)) = self.samples.back() {
                    while self.samples.front().is_some_and(|&(t, ..)| t < t_last - window) {
                        self.samples.pop_front();
                    }
                }
            },
        )
    }

    /// (now, max, rms) of |error| over the window, µm.
    pub fn error_stats(&self) -> Option<(f64, f64, f64)> {
        let now = self.samples.back()?.3;
        let max = self.samples.iter().map(|s| s.3.abs()).fold(0.0, f64::max);
        let rms = (self.samples.iter().map(|s| s.3 * s.3).sum::<f64>() / self.samples.len() as f64).sqrt();
        Some((now, max, rms))
    }

    /// The merged histogram of slot `i` over the window.
    pub fn merged(&self, i: usize) -> Histogram<u64> {
        let mut h = empty_histogram();
        for slot in self.intervals.iter().filter_map(|s| s[i].as_ref()) {
            let _ = h.add(slot);
        }
        h
    }

    pub fn status_line(&self) -> String {
        let Some(s) = &self.last else { return "waiting for the daemon's first status snapshot…".into() };
        let f = s.flags;
        let fifo = if f & StatusFlags::SCHED_FIFO != 0 { format!("SCHED_FIFO {}", s.priority) } else { "normal scheduler".into() };
        let cpu = if s.cpu >= 0 { format!("CPU {}", s.cpu) } else { "any CPU".into() };
        format!(
            "{}/{} {} {} | {fifo} on {cpu}, memory {}, kernel {}{}",
            unfixed(&s.family),
            unfixed(&s.scenario),
            unfixed(&s.controller),
            if f & StatusFlags::RUNNING != 0 { "RUNNING" } else { "idle" },
            if f & StatusFlags::MEMORY_LOCKED != 0 { "locked" } else { "not locked" },
            if f & StatusFlags::PREEMPT_RT != 0 { "PREEMPT_RT" } else { "not PREEMPT_RT" },
            if f & StatusFlags::DEGRADED != 0 { " | DEGRADED" } else { "" }
        ) + &self.fault_text()
    }

    /// " | FAULT: <cause> (safe state 0 V)…", or "" when not in fault.
    pub fn fault_text(&self) -> String {
        let Some(s) = &self.last else { return String::new() };
        if s.flags & StatusFlags::FAULT == 0 {
            return String::new();
        }
        let cause = galfenol_bus::telemetry::FaultCause::from_code(s.fault_cause as u8).map_or("unknown cause", |c| c.name());
        let hold = if s.flags & StatusFlags::AWAITING_CLEAR != 0 { ", held: run `galfenol clear-fault`" } else { "" };
        format!(" | FAULT: {cause} (safe state 0 V{hold})")
    }

    pub fn stale_for(&self) -> Option<Duration> {
        self.last_status_at.map(|t| t.elapsed())
    }
}

/// The run's counters as (label, value) in display order, for the plain line and the TUI.
pub fn counter_fields(c: &galfenol_bus::telemetry::Counters, batches_lost: u64) -> [(&'static str, u64); 13] {
    [
        ("ticks", c.ticks),
        ("on time", c.on_time),
        ("late", c.late),
        ("overruns", c.overruns),
        ("skipped", c.skipped),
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

pub fn run(args: MonitorArgs) -> anyhow::Result<()> {
    let Some(mut client) = Client::attach(&args.instance, "galfenol-monitor")? else {
        return Err(BadInput(format!(
            "no daemon is running for instance \"{}\" (it has no telemetry services); start one with scripts/run or galfenold --instance {}",
            args.instance, args.instance
        ))
        .into());
    };
    if !(args.window_s.is_finite() && args.window_s > 0.0) {
        return Err(BadInput(format!("--window-s must be a positive number of seconds, got {}", args.window_s)).into());
    }
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))?;
    }
    let mut view = View::new(args.window_s);
    if args.plain { plain(&mut client, &mut view, &stop, args.lines) } else { crate::tui::run(&mut client, &mut view, &stop) }
}

fn plain(client: &mut Client, view: &mut View, stop: &AtomicBool, lines: Option<u64>) -> anyhow::Result<()> {
    use std::io::Write;
    let mut printed = 0u64;
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed) && lines.is_none_or(|n| printed < n) {
        let until = Instant::now() + Duration::from_secs(1);
        while Instant::now() < until && !stop.load(Ordering::Relaxed) {
            view.update(client)?;
            std::thread::sleep(Duration::from_millis(20));
        }
        let line = match view.last.as_ref().zip(view.stale_for()) {
            None if started.elapsed() > Duration::from_secs(2) => {
                "no status from the daemon: it is not publishing (stopped, or starting)".to_owned()
            }
            None => "waiting for the daemon's first status snapshot…".to_owned(),
            Some((_, age)) if age > Duration::from_secs(2) => {
                format!("no status from the daemon for {:.0} s: it has stopped", age.as_secs_f64())
            }
            Some((s, _)) => {
                let err = view.error_stats().map_or("error —".into(), |(now, max, rms)| {
                    format!("error now {now:+.4} µm, max {max:.4} µm, rms {rms:.4} µm ({} s)", view.window_s)
                });
                let counts = counter_fields(&s.counters, view.batches_lost).map(|(label, v)| format!("{label} {v}")).join(" ");
                format!(
                    "{} | {err} | lateness {} | e2e {} | {counts}",
                    view.status_line(),
                    percentiles(&view.merged(0)),
                    percentiles(&view.merged(2)),
                )
            }
        };
        println!("{line}");
        let _ = std::io::stdout().flush();
        printed += 1;
    }
    Ok(())
}
