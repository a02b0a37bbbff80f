//! The non-real-time telemetry thread: drains the loop's record and counter queues; publishes
//! trace batches and status snapshots to any number of clients without ever waiting for them
//! ([`live`](crate::live)); builds each run's report (histograms and metrics accumulated tick
//! by tick, nothing of the run kept in memory); streams each run's trace to CSV if asked; logs
//! faults with their explanation ([`fault_log`](crate::fault_log)). Operator requests do not
//! pass here: they come in on the tuning thread ([`tuning`](crate::tuning)).
//!
//! It may allocate, block and write files; the loop never waits for it (in real-time mode).

use crate::fault_log::FaultLog;
use crate::feed::FeedReceiver;
use crate::live::{Live, Publishers, RunIdentity};
use crate::record::{Record, TickRecord, TraceFlags};
use crate::report::{Percentiles, RunReport};
pub use crate::shared::{RtShared, TelemetrySetup};
use galfenol_bus::ServiceNames;
use galfenol_bus::histogram::latency_histogram;
use galfenol_bus::ports::{BusError, Ipc, TelemetryServices, port_error};
use galfenol_bus::telemetry::StatusFlags;
use galfenol_rt::clock::monotonic_ns;
use galfenol_trace::{MetricsAccumulator, TraceRow, TraceWriter, trace_file_name};
use hdrhistogram::Histogram;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Ports of the telemetry thread.
struct Bus {
    _node: iceoryx2::prelude::Node<Ipc>,
    publishers: Publishers,
}

fn open_bus(names: &ServiceNames) -> Result<Bus, BusError> {
    let node = galfenol_bus::ports::node("galfenold-telemetry")?;
    let services = TelemetryServices::open_or_create(&node, names)?;
    let trace = services.trace.publisher_builder().create().map_err(|e| port_error(&names.trace(), e))?;
    let status = services.status.publisher_builder().create().map_err(|e| port_error(&names.status(), e))?;
    Ok(Bus { _node: node, publishers: Publishers { trace, status } })
}

/// One run in progress: what its report accumulates tick by tick (which run it is, and its
/// counters, it reads from [`Live`]).
struct RunInProgress {
    lateness: Histogram<u64>,
    compute: Histogram<u64>,
    end_to_end: Histogram<u64>,
    metrics: MetricsAccumulator,
    trace: Option<TraceWriter>,
    records: u64,
    learning: crate::report::LearningReport,
    /// max |x_d − y_true| of the period in progress, m.
    period_true_max_m: f64,
}

impl RunInProgress {
    fn start(setup: &TelemetrySetup, run: RunIdentity) -> Self {
        let (name, window) = setup.scenario(run.run_id);
        let trace = setup.trace_dir.as_ref().and_then(|dir| {
            let path = dir.join(trace_file_name(&setup.family, &name, run.controller.map_or(setup.controller.as_str(), |k| k.name())));
            TraceWriter::create(&path).map_err(|e| tracing::error!("{e}")).ok()
        });
        Self {
            lateness: latency_histogram(),
            compute: latency_histogram(),
            end_to_end: latency_histogram(),
            metrics: MetricsAccumulator::new(window),
            trace,
            records: 0,
            learning: crate::report::LearningReport { last_period_true_max_m: f64::NAN, ..Default::default() },
            period_true_max_m: f64::NAN,
        }
    }

    fn tick(
        &mut self,
        t: &TickRecord,
        times: &crate::record::TickTimes,
        period_ns: u64,
        realtime: bool,
        learning: &galfenol_bus::telemetry::LearningSummary,
    ) {
        self.records += 1;
        if realtime {
            let _ = self.lateness.record(times.lateness_ns.max(1));
            let _ = self.end_to_end.record(times.end_to_end_ns.max(1));
        }
        let _ = self.compute.record(times.compute_ns.max(1));
        // t_k = k·T with T in s computed first (the experiment's rounding: identical files).
        let period_s = period_ns as f64 * 1e-9;
        let row = TraceRow { t_s: t.sequence as f64 * period_s, signals: t.signals, clamped: t.flags & TraceFlags::CLAMPED != 0 };
        self.metrics.add(&row, None);
        self.learn(t, learning);
        if let Some(w) = &mut self.trace
            && let Err(e) = w.push(&row)
        {
            tracing::error!("{e}; the rest of this run's trace is not written");
            self.trace = None;
        }
    }

    /// Learning control's figures and events: a period's true max, and a log line for a freeze
    /// or a reset.
    fn learn(&mut self, t: &TickRecord, learning: &galfenol_bus::telemetry::LearningSummary) {
        if learning.phase == 0 {
            return;
        }
        self.learning.last = *learning;
        let true_error = t.signals.true_error_m().abs();
        if true_error.is_finite() {
            // NaN.max(x) is x: a period without a true position stays NaN.
            self.period_true_max_m = self.period_true_max_m.max(true_error);
        }
        if t.flags & TraceFlags::LEARNING_PERIOD_END != 0 {
            self.learning.last_period_true_max_m = self.period_true_max_m;
            self.period_true_max_m = f64::NAN;
        }
        if t.flags & TraceFlags::LEARNING_FROZEN != 0 {
            self.learning.frozen_at_tick.get_or_insert(t.sequence);
            let phase = galfenol_control::learning::LearningPhase::from_code(learning.phase).map_or("frozen", |p| p.name());
            tracing::warn!(
                tick = t.sequence,
                iteration = learning.iteration,
                last_rms_error_um = learning.last_rms_error_m * 1e6,
                "learning control {phase}: the correction is withdrawn over one period and not learned further until the next run or recovery"
            );
        }
        if t.flags & TraceFlags::LEARNING_RESET != 0 && t.sequence > 0 {
            tracing::info!(
                tick = t.sequence,
                resets = learning.resets,
                "learning control reset: the learned correction starts again from zero"
            );
        }
    }

    fn finish(self, setup: &TelemetrySetup, rt: &RtShared, end: crate::record::RunEnd, live: &Live) -> RunReport {
        let run = live.run;
        let (name, window) = setup.scenario(run.run_id);
        let trace_file = self.trace.and_then(|w| w.finish().map_err(|e| tracing::error!("{e}")).ok());
        let m = self.metrics.finish();
        RunReport {
            run_id: run.run_id,
            family: setup.family.clone(),
            scenario: name.into_owned(),
            controller: run.controller.map_or(setup.controller.as_str(), |k| k.name()).to_owned(),
            error_window_s: window,
            period_ns: run.period_ns,
            realtime: setup.realtime,
            degraded: rt.flags.load(Ordering::Relaxed) & StatusFlags::DEGRADED != 0,
            end,
            counters: live.counters,
            records: self.records,
            wake_lateness: Percentiles::of(&self.lateness),
            compute: Percentiles::of(&self.compute),
            end_to_end: Percentiles::of(&self.end_to_end),
            wake_lateness_hist: self.lateness,
            end_to_end_hist: self.end_to_end,
            max_error_um: m.max_error_um,
            // Stale ticks carry no true position (NaN); the true error is over the others.
            max_error_true_um: m.max_error_true_um,
            trace_file,
            learning: self.learning,
        }
    }
}

/// Run the telemetry thread's loop until `done` is set and the queues are empty. `on_report`
/// gets each finished run.
pub fn run(setup: TelemetrySetup, rt: Arc<RtShared>, mut feed: FeedReceiver, done: Arc<AtomicBool>, mut on_report: impl FnMut(RunReport)) {
    let bus = setup.publish_on.as_ref().and_then(|names| match open_bus(names) {
        Ok(b) => Some(b),
        Err(e) => {
            tracing::error!("telemetry will not be published: {e}");
            None
        }
    });
    let mut live = Live::default();
    let mut current: Option<RunInProgress> = None;
    let mut fault_log = FaultLog::default();
    // Learning control's state as of the last record handled.
    let mut learning = galfenol_bus::telemetry::LearningSummary::default();
    loop {
        while let Ok(c) = feed.counters.pop() {
            live.counters = c;
        }
        if let Some(bus) = &bus {
            let now = monotonic_ns();
            if live.batch_full() || now - live.last_batch_ns >= 10_000_000 {
                live.flush_batch(&bus.publishers);
            }
            if now - live.interval_start_ns >= setup.snapshot_period_ns {
                live.snapshot(&bus.publishers, &setup, &rt);
            }
        }
        let record = match feed.records.pop() {
            Ok(r) => r,
            Err(_) if done.load(Ordering::Acquire) && feed.records.is_empty() => {
                if let Some(bus) = &bus {
                    live.flush_batch(&bus.publishers);
                    live.running = false;
                    live.snapshot(&bus.publishers, &setup, &rt);
                }
                return;
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        match record {
            Record::RunStarted { run_id, period_ns, controller, .. } => {
                if let Some(bus) = &bus {
                    live.flush_batch(&bus.publishers);
                }
                live.start_run(run_id, period_ns, controller);
                learning = Default::default();
                fault_log = FaultLog::default();
                current = Some(RunInProgress::start(&setup, live.run));
            }
            Record::Tick(t) => {
                // The learning states the loop pushed up to this tick (it pushes before the record).
                while let Ok(&(tick, s)) = feed.learning_status.peek() {
                    if tick > t.sequence {
                        break;
                    }
                    learning = s;
                    let _ = feed.learning_status.pop();
                }
                live.set_learning(learning);
                let times = t.times(setup.realtime);
                if setup.realtime {
                    fault_log.tick(&t, &times, &setup.scenario(live.run.run_id).0, live.run.period_ns, galfenol_rt::system::steal_ns);
                }
                if let Some(bus) = &bus {
                    live.tick(&t, &times, setup.realtime);
                    if live.batch_full() {
                        live.flush_batch(&bus.publishers);
                    }
                }
                if let Some(run) = current.as_mut() {
                    run.tick(&t, &times, live.run.period_ns, setup.realtime, &learning);
                }
            }
            Record::RunEnded { run_id, end } => {
                // The loop pushed its final counters before this record.
                while let Ok(c) = feed.counters.pop() {
                    live.counters = c;
                }
                if let Some(bus) = &bus {
                    live.flush_batch(&bus.publishers);
                    live.running = false;
                    live.snapshot(&bus.publishers, &setup, &rt);
                }
                if setup.realtime {
                    fault_log.end_of_run(live.counters.ticks, &setup.scenario(run_id).0, live.run.period_ns, galfenol_rt::system::steal_ns);
                }
                let Some(run) = current.take().filter(|_| live.run.run_id == run_id) else { continue };
                on_report(run.finish(&setup, &rt, end, &live));
            }
        }
    }
}
