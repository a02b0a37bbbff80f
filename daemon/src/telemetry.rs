//! The non-real-time telemetry thread: drains the loop's record queue, builds HdrHistograms of wake
//! lateness, compute time and end-to-end tick time, the tracking-error figures of each run, and
//! (if asked) writes each run's trace in the experiment's CSV format.
//!
//! It may allocate, block and write files; the loop never waits for it (in real-time mode).

use crate::record::{Record, RunCounters, RunEnd, TickFlags};
use galfenol_experiment::TraceRow;
use galfenol_experiment::metrics::metrics;
use galfenol_experiment::output::{trace_file_name, write_trace};
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// What the telemetry thread needs to know about the runs.
#[derive(Debug, Clone)]
pub struct TelemetrySetup {
    pub family: String,
    pub controller: String,
    /// (name, error window in s) of every scenario of the configuration, by run id.
    pub scenarios: Vec<(String, [f64; 2])>,
    /// Write `<family>-<scenario>-<controller>.csv` here at the end of each run.
    pub trace_dir: Option<PathBuf>,
    /// Real-time mode (lateness is meaningful).
    pub realtime: bool,
}

/// Percentiles of one histogram, in ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Percentiles {
    pub p50: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
    pub count: u64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        Self {
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            max: h.max(),
            count: h.len(),
        }
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |ns: u64| ns as f64 / 1000.0;
        write!(f, "p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs", us(self.p50), us(self.p99), us(self.p999), us(self.max))
    }
}

/// One finished run as the telemetry thread saw it.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub run_id: u32,
    pub scenario: String,
    pub end: RunEnd,
    pub counters: RunCounters,
    /// Records received for this run's ticks (equals `counters.ticks` unless dropped).
    pub records: u64,
    pub wake_lateness: Percentiles,
    pub compute: Percentiles,
    pub end_to_end: Percentiles,
    /// Full histograms (for benchmarks and logs).
    pub wake_lateness_hist: Histogram<u64>,
    pub end_to_end_hist: Histogram<u64>,
    /// max |x_d − y_meas| and max |x_d − y_true| over the window, µm (NaN if no true position).
    pub max_error_um: f64,
    pub max_error_true_um: f64,
    pub trace_file: Option<PathBuf>,
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

struct Current {
    run_id: u32,
    lateness: Histogram<u64>,
    compute: Histogram<u64>,
    end_to_end: Histogram<u64>,
    rows: Vec<TraceRow>,
    period_s: f64,
    records: u64,
}

/// Run the telemetry thread's loop until `done` is set and the queue is empty. `on_report` gets
/// each finished run.
pub fn run(setup: TelemetrySetup, mut queue: rtrb::Consumer<Record>, done: Arc<AtomicBool>, mut on_report: impl FnMut(RunReport)) {
    let mut current: Option<Current> = None;
    loop {
        let record = match queue.pop() {
            Ok(r) => r,
            Err(_) if done.load(Ordering::Acquire) && queue.is_empty() => return,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        match record {
            Record::RunStarted { run_id, ticks, period_ns } => {
                current = Some(Current {
                    run_id,
                    lateness: histogram(),
                    compute: histogram(),
                    end_to_end: histogram(),
                    rows: Vec::with_capacity(ticks as usize),
                    period_s: period_ns as f64 * 1e-9,
                    records: 0,
                });
            }
            Record::Tick(t) => {
                let Some(cur) = current.as_mut() else { continue };
                cur.records += 1;
                if setup.realtime {
                    let _ = cur.lateness.record(t.wake_ns.saturating_sub(t.release_ns).max(1));
                    let _ = cur.end_to_end.record(t.sent_ns.saturating_sub(t.release_ns).max(1));
                }
                let _ = cur.compute.record(t.sent_ns.saturating_sub(t.wake_ns).max(1));
                cur.rows.push(TraceRow {
                    t_s: t.sequence as f64 * cur.period_s,
                    reference_m: t.reference_m,
                    measured_m: t.measured_m,
                    true_m: t.true_m,
                    command_v: t.command_v,
                    disturbance_estimate_n: t.disturbance_estimate_n,
                    hysteresis_state_a: t.hysteresis_state_a,
                    current_estimate_a: t.current_estimate_a,
                    clamped: t.flags & TickFlags::CLAMPED != 0,
                });
            }
            Record::RunEnded { run_id, end, counters } => {
                let Some(cur) = current.take().filter(|c| c.run_id == run_id) else { continue };
                let (name, window) =
                    setup.scenarios.get(run_id as usize).cloned().unwrap_or_else(|| (format!("run-{run_id}"), [0.0, f64::MAX]));
                let m = metrics(&cur.rows, None, window);
                // Stale ticks carry no true position (NaN); the true error is over the others.
                let has_true = cur.rows.iter().any(|r| !r.true_m.is_nan());
                let trace_file = setup.trace_dir.as_ref().map(|dir| dir.join(trace_file_name(&setup.family, &name, &setup.controller)));
                if let Some(path) = &trace_file
                    && let Err(e) = write_trace(path, &cur.rows)
                {
                    tracing::error!("{e}");
                }
                on_report(RunReport {
                    run_id,
                    scenario: name,
                    end,
                    counters,
                    records: cur.records,
                    wake_lateness: Percentiles::of(&cur.lateness),
                    compute: Percentiles::of(&cur.compute),
                    end_to_end: Percentiles::of(&cur.end_to_end),
                    wake_lateness_hist: cur.lateness,
                    end_to_end_hist: cur.end_to_end,
                    max_error_um: m.max_error_um,
                    max_error_true_um: if has_true { m.max_error_true_um } else { f64::NAN },
                    trace_file,
                });
            }
        }
    }
}
